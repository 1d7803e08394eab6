"""Peg insertion through contact: the task, the batched true plant, the baselines (passive
drop, a compliant PD, a sampling MPC on the true simulator) and the lock-step closed loop.

The peg state is ``[x, y, theta, xdot, ydot, thetadot]`` (m, m, rad, m/s, m/s, rad/s), the
hole axis is ``x = 0`` and the top surface ``y = 0``; the input is ``(Fx, Fy)`` (N) at the
centre of mass, held over each control interval ``dt`` (the Koopman models' step). A force
at the centre of mass exerts no torque: the tilt moves only through contact.

Pure numpy/numba on arrays: no typer, zarr or params imports.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from koopcli.systems.peg.contact import gap_lower_bound, inserted_batch, rhs_batch
from koopcli.systems.peg.geometry import PegGeometry
from koopcli.systems.peg.integrate import integrate_fast
from koopcli.systems.peg.task import band_two_point, default_band, depth_below_c

OUTCOMES = ("inserted", "wedged", "late", "missed")
"""Closed-loop outcomes: ``inserted`` (the success), ``wedged`` (stalled on a two-point
contact), ``late`` (in the hole, still sliding, not deep enough at the time limit),
``missed`` (not in the hole at the time limit: on the top surface or the chamfer, toppled,
or the plant failed)."""


# --- the task ----------------------------------------------------------------------------


@dataclass(frozen=True)
class PegTask:
    """Success and failure rules of an insertion (SI units)."""

    geometry: PegGeometry
    insert_depth: float
    """success: the lower bottom corner this far below the level of C, the centre between
    the walls, m."""
    wedge_window: int
    """control intervals over which a stalled two-point contact is read at the end."""
    slide_max: float
    """moving down less than this over the wedge window on a two-point contact is wedged, m."""

    def reference(self) -> np.ndarray:
        """Output reference (6,): on the hole axis, upright, the centre of mass at the depth
        where the bottom reaches ``insert_depth`` below C, at rest."""
        geo = self.geometry
        y = -geo.chamfer_depth - self.insert_depth + 0.5 * geo.peg_length
        return np.array([0.0, y, 0.0, 0.0, 0.0, 0.0])

    def inserted(self, x: np.ndarray) -> np.ndarray:
        """Whether each state (n, 6) counts as inserted."""
        x = np.atleast_2d(np.asarray(x, float))
        safe = np.where(np.isfinite(x), x, 0.0)
        deep = depth_below_c(self.geometry, safe) >= self.insert_depth
        between = np.abs(safe[:, 0]) < self.geometry.half_hole
        return deep & between & np.all(np.isfinite(x), axis=1)

    def outcome(self, x: np.ndarray, failed: bool) -> str:
        """Outcome of one run's states (n + 1, 6), NaN after a plant failure."""
        finite = x[np.all(np.isfinite(x), axis=1)]
        if failed or finite.shape[0] == 0:
            return "missed"
        if self.inserted(finite[-1:])[0]:
            return "inserted"
        geo = self.geometry
        end = finite[-1:]
        in_hole = np.empty(1, dtype=np.bool_)
        inserted_batch(geo.as_array(), np.ascontiguousarray(end), in_hole)
        if not in_hole[0]:
            return "missed"
        window = finite[-(self.wedge_window + 1):]
        flag, _ = band_two_point(geo, window, default_band(geo))
        slide = window[0, 1] - window[:, 1].min()
        if flag.any() and not slide > self.slide_max:
            return "wedged"
        return "late"


def draw_starts(
    geometry: PegGeometry,
    n: int,
    rng: np.random.Generator,
    offset: tuple[float, float],
    height: tuple[float, float],
    tilt_max: float,
    xdot: tuple[float, float],
    ydot: tuple[float, float],
) -> np.ndarray:
    """``n`` start states (n, 6) above the hole.

    The lateral offset ``|x|`` is stratified over ``offset`` (m; one draw per equal slice,
    slices shuffled, signs alternating), the lower bottom corner ``height`` (m) above the
    top surface, the tilt uniform in +-``tilt_max`` (rad), the velocities uniform in their
    ranges (m/s); the tilt rate is 0. Every start is out of contact.
    """
    strata = rng.permutation((np.arange(n) + rng.uniform(size=n)) / max(n, 1))
    sign = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    x = sign * (offset[0] + (offset[1] - offset[0]) * strata)
    theta = rng.uniform(-tilt_max, tilt_max, n)
    h = rng.uniform(*height, n)
    lowest_rel = -0.5 * geometry.peg_length * np.cos(theta) - 0.5 * geometry.peg_width * np.abs(
        np.sin(theta))
    out = np.zeros((n, 6))
    out[:, 0] = x
    out[:, 1] = h - lowest_rel
    out[:, 2] = theta
    out[:, 3] = rng.uniform(*xdot, n)
    out[:, 4] = rng.uniform(*ydot, n)
    g = geometry.as_array()
    for i in range(n):
        if gap_lower_bound(g, out[i]) <= 0.0:
            raise ValueError(f"start {i} {out[i].tolist()} touches the hole; raise the "
                             "start height")
    return out


# --- the true plant ----------------------------------------------------------------------


class PegPlant:
    """The true simulator stepped one control interval at a time for many runs at once.

    ``step(x, u)`` integrates each state ``x`` (n, 6) under its held force ``u`` (n, 2) for
    ``dt`` s with ``n_sub`` output samples per interval, and returns the states after it
    and the largest contact force magnitude (N) at those samples (contact force = mass x
    (acceleration without input and gravity), from the simulator's own right-hand side).
    """

    def __init__(self, g: np.ndarray, p: np.ndarray, mass: float, gravity: float,
                 rtol: float, atol: np.ndarray, dt: float, n_sub: int) -> None:
        self.g, self.p, self.mass, self.gravity = g, p, float(mass), float(gravity)
        self.rtol, self.atol = float(rtol), np.asarray(atol, float)
        self.dt, self.n_sub = float(dt), int(n_sub)
        self.t = np.linspace(0.0, self.dt, self.n_sub + 1)

    def rollout(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """States (n, H + 1, 6) at the control intervals under inputs ``u`` (n, H, 2)."""
        h = u.shape[1]
        t = np.arange(h + 1) * self.dt
        return integrate_fast(self.g, self.p, x0, t, self.rtol, self.atol, u=u)

    def contact_force(self, x: np.ndarray) -> np.ndarray:
        """Contact force magnitude (N) at states (n, 6)."""
        x = np.ascontiguousarray(np.reshape(x, (-1, 6)))
        a = np.empty_like(x)
        rhs_batch(self.g, self.p, x, a)
        return self.mass * np.hypot(a[:, 3], a[:, 4] + self.gravity)

    def step(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = x.shape[0]
        uu = np.repeat(np.asarray(u, float)[:, None, :], self.n_sub, axis=1)
        out = integrate_fast(self.g, self.p, x, self.t, self.rtol, self.atol, u=uu)
        force = self.contact_force(out[:, 1:]).reshape(n, self.n_sub).max(axis=1)
        return out[:, -1], force


# --- controllers -------------------------------------------------------------------------


class PegController(Protocol):
    def reset(self) -> None:
        """Forget the last run (warm starts, last input)."""

    def control(self, x: np.ndarray, target: np.ndarray) -> np.ndarray:
        """The force (2,) N to hold over the next interval from the measured state (6,)."""


class Passive:
    """No force: the unguided drop."""

    last_status = "solved"

    def reset(self) -> None:
        pass

    def control(self, x: np.ndarray, target: np.ndarray) -> np.ndarray:
        return np.zeros(2)


@dataclass(frozen=True)
class PDGains:
    kp: float
    """N/m on the lateral offset x - x_ref."""
    kd: float
    """N s/m on xdot."""
    k_theta: float
    """N/rad on the tilt: a tilted peg is pushed the way its bottom leans out (the corner
    that hangs low is moved away from the wall it would catch), theta > 0 -> Fx > 0."""
    fy: float
    """N, constant vertical force (negative pushes down)."""


class CompliantPD:
    """A hand-written compliant strategy: PD on the lateral offset and a tilt term towards
    the hole axis, a constant vertical force, clipped to the bounds."""

    last_status = "solved"

    def __init__(self, gains: PDGains, u_max: np.ndarray) -> None:
        self.gains = gains
        self.u_max = np.asarray(u_max, float)

    def reset(self) -> None:
        pass

    def control(self, x: np.ndarray, target: np.ndarray) -> np.ndarray:
        g = self.gains
        fx = -g.kp * (x[0] - target[0]) - g.kd * x[3] + g.k_theta * x[2]
        return np.clip(np.array([fx, g.fy]), -self.u_max, self.u_max)


class PegMPPI:
    """Sampling MPC (MPPI) on the true simulator: the accuracy reference.

    Every ``replan`` control intervals it rolls out ``n_samples`` perturbations of the
    shifted last plan (inputs held over blocks of ``replan`` intervals, ``horizon``
    intervals long) through the true simulator, weights them by
    ``exp(-(cost - min) / temperature)`` and keeps the weighted mean; between replans it
    plays the plan. The stage cost is Koopman MPC's: ``(y - r)^T Q (y - r) + u^T R u``.
    """

    def __init__(self, plant: PegPlant, horizon: int, replan: int, n_samples: int,
                 q: np.ndarray, r: np.ndarray, u_max: np.ndarray, sigma: np.ndarray,
                 temperature: float, iterations: int, seed: int) -> None:
        if horizon % replan:
            raise ValueError(f"replan={replan} must divide horizon={horizon}")
        self.plant, self.H, self.replan, self.S = plant, int(horizon), int(replan), int(n_samples)
        self.q, self.r = np.asarray(q, float), np.asarray(r, float)
        self.u_max, self.sigma = np.asarray(u_max, float), np.asarray(sigma, float)
        self.temperature, self.iterations, self.seed = float(temperature), int(iterations), seed
        self.n_blocks = self.H // self.replan
        self.reset()

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.seed)
        self.plan = np.zeros((self.n_blocks, 2))
        self.k = 0
        self.last_status = "solved"
        self.last_solve_s = float("nan")

    def _cost(self, xs: np.ndarray, u: np.ndarray, target: np.ndarray) -> np.ndarray:
        e = xs[:, 1:] - target
        c = np.einsum("shi,i,shi->s", e, self.q, e) + np.einsum("shi,i,shi->s", u, self.r, u)
        return np.where(np.isfinite(c), c, np.inf)

    def control(self, x: np.ndarray, target: np.ndarray) -> np.ndarray:
        if self.k % self.replan == 0:
            self.plan = np.vstack([self.plan[1:], self.plan[-1:]])
            for _ in range(self.iterations):
                noise = self.rng.normal(size=(self.S, self.n_blocks, 2)) * self.sigma
                noise[0] = 0.0  # keep the mean plan itself among the samples
                blocks = np.clip(self.plan[None] + noise, -self.u_max, self.u_max)
                u = np.repeat(blocks, self.replan, axis=1)
                try:
                    xs = self.plant.rollout(np.repeat(x[None], self.S, axis=0), u)
                    cost = self._cost(xs, u, target)
                except Exception:  # a failed rollout scores inf; the planner keeps going
                    cost = np.full(self.S, np.inf)
                if not np.isfinite(cost).any():
                    self.last_status = "no finite rollout"
                    break
                w = np.exp(-(cost - cost.min()) / (self.temperature * max(cost.min(), 1e-12)))
                w /= w.sum()
                self.plan = np.einsum("s,sbi->bi", w, blocks)
        u0 = self.plan[0]  # the block now playing
        self.k += 1
        return np.clip(u0, -self.u_max, self.u_max)


# --- the closed loop ---------------------------------------------------------------------


@dataclass(frozen=True)
class PegRun:
    """One closed-loop insertion: ``x`` (n + 1, 6) (NaN after the run stopped), ``u``
    (n, 2) N, ``force`` (n,) peak contact force per interval N, ``solve_s`` (n,) wall time
    of each ``control`` call, ``n_run`` intervals run (it stops once inserted), ``outcome``
    one of :data:`OUTCOMES`, ``not_solved`` steps whose solver did not report solved."""

    x: np.ndarray
    u: np.ndarray
    force: np.ndarray
    solve_s: np.ndarray
    n_run: int
    outcome: str
    not_solved: int
    failed: str = ""


def run_lockstep(
    plant: PegPlant,
    controllers: Sequence[Any],
    starts: np.ndarray,
    task: PegTask,
    n_steps: int,
    stop_inserted: bool = True,
) -> list[PegRun]:
    """One run per start (n, 6), controller ``controllers[i]`` on start ``i`` (each
    :class:`PegController`; they may be one object repeated when it keeps no state between
    calls), all stepped on the plant together. A run stops once inserted (``stop_inserted``)
    or at ``n_steps`` intervals; a plant failure ends its run as ``missed``."""
    n = starts.shape[0]
    ref = task.reference()
    x = np.full((n, n_steps + 1, 6), np.nan)
    u = np.full((n, n_steps, 2), np.nan)
    force = np.full((n, n_steps), np.nan)
    solve = np.full((n, n_steps), np.nan)
    x[:, 0] = starts
    active = np.ones(n, bool)
    n_run = np.zeros(n, int)
    not_solved = np.zeros(n, int)
    failed = [""] * n
    seen: set[int] = set()
    for c in controllers:
        if id(c) not in seen:
            c.reset()
            seen.add(id(c))
    for k in range(n_steps):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        for i in idx:
            t0 = time.perf_counter()
            u[i, k] = controllers[i].control(x[i, k], ref)
            solve[i, k] = time.perf_counter() - t0
            if getattr(controllers[i], "last_status", "solved") != "solved":
                not_solved[i] += 1
        xi = np.ascontiguousarray(x[idx, k])
        try:
            nxt, f = plant.step(xi, u[idx, k])
        except Exception:  # one failed drop: step the active runs one by one
            nxt, f = np.full((idx.size, 6), np.nan), np.full(idx.size, np.nan)
            for j, i in enumerate(idx):
                try:
                    a, b = plant.step(xi[j:j + 1], u[i:i + 1, k])
                    nxt[j], f[j] = a[0], b[0]
                except Exception as err:
                    failed[i] = f"step {k}: {err}"
        x[idx, k + 1] = nxt
        force[idx, k] = f
        n_run[idx] = k + 1
        for j, i in enumerate(idx):
            if failed[i] or (stop_inserted and task.inserted(nxt[j:j + 1])[0]):
                active[i] = False
    return [PegRun(x[i], u[i], force[i], solve[i], int(n_run[i]),
                   task.outcome(x[i, : n_run[i] + 1], bool(failed[i])), int(not_solved[i]),
                   failed[i]) for i in range(n)]


def tilt_limit_deg(x: np.ndarray) -> float:
    """Largest |tilt| of a run's finite states, deg."""
    th = x[np.isfinite(x[:, 2]), 2]
    return float(np.degrees(np.abs(th).max())) if th.size else float("nan")


def run_metrics(run: PegRun, dt: float, u_max: np.ndarray, tol: float = 1e-9
                ) -> dict[str, Any]:
    """Per-run metrics: outcome, time to insertion (s, None unless inserted), peak contact
    force (N), input bound violations (intervals with any ``|u_i| > u_max_i``), final
    lateral offset (m) and tilt (deg), steps run and steps not solved."""
    used = run.u[: run.n_run]
    viol = int(np.sum(np.any(~(np.abs(used) <= np.asarray(u_max) + tol), axis=1)))
    last = run.x[run.n_run]
    return {
        "outcome": run.outcome,
        "success": run.outcome == "inserted",
        "time_to_insert_s": run.n_run * dt if run.outcome == "inserted" else None,
        "peak_contact_force_n": float(np.nanmax(run.force[: run.n_run]))
        if run.n_run and np.isfinite(run.force[: run.n_run]).any() else None,
        "violations": viol,
        "final_offset_m": float(abs(last[0])) if np.isfinite(last[0]) else None,
        "final_tilt_deg": float(math.degrees(abs(last[2]))) if np.isfinite(last[2]) else None,
        "max_tilt_deg": tilt_limit_deg(run.x[: run.n_run + 1]),
        "steps": run.n_run,
        "steps_not_solved": run.not_solved,
        "failed": run.failed,
    }
