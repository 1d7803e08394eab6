"""Nonlinear MPC on the true block model: the tracking task's ceiling, the accuracy reference
for Koopman MPC.

Single shooting over ``N`` control intervals of ``dt``: the true ODE (spring, eq. (6)
Stribeck friction, force ``u``) is integrated by ``n_sub`` classical RK4 sub-steps per
interval (the friction is stiff near ``v = 0``, slope ~ F_c / v_c: ``n_sub`` must keep
``dt / n_sub`` under ~2.8 / that slope for RK4 to be stable), the Jacobians of each interval
are carried along in forward mode (three directions: x, xdot, u), and the cost gradient comes
from a backward (adjoint) sweep. L-BFGS-B handles the input bounds. Each step warm-starts
from the last plan shifted by one block; ``move_block`` holds each decision over that many
intervals (fewer variables, fewer iterations). Same cost as :class:`~koopcli.control.mpc.
KoopmanMPC`: ``sum (y - r)^T Q (y - r) + R u^2 + R_d du^2`` with ``Q`` diagonal on
``(x, xdot)``.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import minimize

from koopcli.systems.block import SlidingBlock


class BlockNMPC:
    """Nonlinear MPC of the sliding block; ``control(x, target)`` returns the first input."""

    def __init__(
        self,
        block: SlidingBlock,
        dt: float,
        horizon: int,
        q: tuple[float, float],
        r: float,
        r_d: float,
        u_max: float,
        n_sub: int = 4,
        move_block: int = 1,
        maxiter: int = 50,
        ftol: float = 1e-8,
    ) -> None:
        slope0 = float(block.friction.slope(0.0)) / block.config.mass
        if dt / n_sub * slope0 > 2.5:
            raise ValueError(
                f"dt/n_sub={dt / n_sub:.4g} s is too long for RK4 on the friction slope "
                f"{slope0:.0f} 1/s at v=0; raise n_sub to at least "
                f"{int(np.ceil(dt * slope0 / 2.5))}"
            )
        self.block, self.dt, self.N, self.n_sub = block, float(dt), int(horizon), int(n_sub)
        self.q, self.r, self.r_d, self.u_max = (float(q[0]), float(q[1])), r, r_d, float(u_max)
        if move_block < 1 or horizon % move_block:
            raise ValueError(f"move_block={move_block} must divide horizon={horizon}")
        self.move_block = int(move_block)
        self.maxiter, self.ftol = maxiter, ftol
        self.reset()

    def reset(self) -> None:
        self.plan = np.zeros(self.N // self.move_block)
        self.u_prev = 0.0
        self.last_solve_s = float("nan")
        self.last_nfev = 0

    def interval(self, x: float, v: float, u: float) -> tuple[float, float, tuple]:
        """One control interval from ``(x, v)`` under ``u``: the next state and the
        Jacobian ``(dx'/dx, dx'/dv, dv'/dx, dv'/dv, dx'/du, dv'/du)``.

        Scalar Python, unrolled: the state has two components, where numpy's per-call cost
        would dominate."""
        k = self.block.config.stiffness
        im = 1.0 / self.block.config.mass
        fs = self.block.friction.force_and_slope
        h = self.dt / self.n_sub
        h2, h6 = 0.5 * h, h / 6.0
        # (d/dx0, d/dv0, d/du) of the current x and v
        xa, xb, xc = 1.0, 0.0, 0.0
        va, vb, vc = 0.0, 1.0, 0.0
        for _ in range(self.n_sub):
            # stage 1
            f, df = fs(v)
            k1x, k1v = v, (u - k * x - f) * im
            d1xa, d1xb, d1xc = va, vb, vc
            d1va = -(k * xa + df * va) * im
            d1vb = -(k * xb + df * vb) * im
            d1vc = -(k * xc + df * vc) * im + im
            # stage 2
            sx, sv = x + h2 * k1x, v + h2 * k1v
            sxa, sxb, sxc = xa + h2 * d1xa, xb + h2 * d1xb, xc + h2 * d1xc
            sva, svb, svc = va + h2 * d1va, vb + h2 * d1vb, vc + h2 * d1vc
            f, df = fs(sv)
            k2x, k2v = sv, (u - k * sx - f) * im
            d2xa, d2xb, d2xc = sva, svb, svc
            d2va = -(k * sxa + df * sva) * im
            d2vb = -(k * sxb + df * svb) * im
            d2vc = -(k * sxc + df * svc) * im + im
            # stage 3
            sx, sv = x + h2 * k2x, v + h2 * k2v
            sxa, sxb, sxc = xa + h2 * d2xa, xb + h2 * d2xb, xc + h2 * d2xc
            sva, svb, svc = va + h2 * d2va, vb + h2 * d2vb, vc + h2 * d2vc
            f, df = fs(sv)
            k3x, k3v = sv, (u - k * sx - f) * im
            d3xa, d3xb, d3xc = sva, svb, svc
            d3va = -(k * sxa + df * sva) * im
            d3vb = -(k * sxb + df * svb) * im
            d3vc = -(k * sxc + df * svc) * im + im
            # stage 4
            sx, sv = x + h * k3x, v + h * k3v
            sxa, sxb, sxc = xa + h * d3xa, xb + h * d3xb, xc + h * d3xc
            sva, svb, svc = va + h * d3va, vb + h * d3vb, vc + h * d3vc
            f, df = fs(sv)
            k4x, k4v = sv, (u - k * sx - f) * im
            d4va = -(k * sxa + df * sva) * im
            d4vb = -(k * sxb + df * svb) * im
            d4vc = -(k * sxc + df * svc) * im + im
            x += h6 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
            v += h6 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
            xa += h6 * (d1xa + 2.0 * d2xa + 2.0 * d3xa + sva)
            xb += h6 * (d1xb + 2.0 * d2xb + 2.0 * d3xb + svb)
            xc += h6 * (d1xc + 2.0 * d2xc + 2.0 * d3xc + svc)
            va += h6 * (d1va + 2.0 * d2va + 2.0 * d3va + d4va)
            vb += h6 * (d1vb + 2.0 * d2vb + 2.0 * d3vb + d4vb)
            vc += h6 * (d1vc + 2.0 * d2vc + 2.0 * d3vc + d4vc)
        return x, v, (xa, xb, va, vb, xc, vc)

    def rollout(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """States (N + 1, 2) of the internal model from ``x0`` under ``u`` (N,)."""
        out = np.empty((u.size + 1, 2))
        x, v = float(x0[0]), float(x0[1])
        out[0] = x, v
        for j, uj in enumerate(u):
            x, v, _ = self.interval(x, v, float(uj))
            out[j + 1] = x, v
        return out

    def cost_and_grad(
        self, u: np.ndarray, x0: np.ndarray, target: float
    ) -> tuple[float, np.ndarray]:
        qx, qv = self.q
        x, v = float(x0[0]), float(x0[1])
        jacs, cost = [], 0.0
        states = []
        for uj in u:
            x, v, jac = self.interval(x, v, float(uj))
            jacs.append(jac)
            states.append((x, v))
            cost += qx * (x - target) ** 2 + qv * v * v
        du = np.diff(np.concatenate([[self.u_prev], u]))
        cost += self.r * float(u @ u) + self.r_d * float(du @ du)
        grad = 2.0 * self.r * u + 2.0 * self.r_d * (du - np.concatenate([du[1:], [0.0]]))
        lx = lv = 0.0  # adjoint of the state after interval j
        for j in range(u.size - 1, -1, -1):
            sx, sv = states[j]
            lx += 2.0 * qx * (sx - target)
            lv += 2.0 * qv * sv
            a11, a12, a21, a22, b1, b2 = jacs[j]
            grad[j] += b1 * lx + b2 * lv
            lx, lv = a11 * lx + a21 * lv, a12 * lx + a22 * lv
        return cost, grad

    def _blocked(self, p: np.ndarray, x0: np.ndarray, target: float) -> tuple[float, np.ndarray]:
        """Cost and gradient in the blocked inputs ``p`` (N / move_block,)."""
        c, g = self.cost_and_grad(np.repeat(p, self.move_block), x0, target)
        return c, g.reshape(-1, self.move_block).sum(axis=1)

    def control(self, x: np.ndarray, target: float) -> float:
        t0 = time.perf_counter()
        guess = np.concatenate([self.plan[1:], self.plan[-1:]])
        res = minimize(
            self._blocked,
            guess,
            args=(np.asarray(x, float), float(target)),
            jac=True,
            method="L-BFGS-B",
            bounds=[(-self.u_max, self.u_max)] * guess.size,
            options={"maxiter": self.maxiter, "ftol": self.ftol},
        )
        self.plan = np.clip(res.x, -self.u_max, self.u_max)
        self.u_prev = float(self.plan[0])
        self.last_nfev = int(res.nfev)
        self.last_solve_s = time.perf_counter() - t0
        return self.u_prev
