"""Linear MPC on a lifted model ``z_{k+1} = K z_k + B u_k``, ``y_k = C z_k``, solved by OSQP.

Cost over the horizon ``N``::

    sum_{k=1..N} (y_k - r)^T Q (y_k - r) + sum_{k=0..N-1} u_k^T R u_k + du_k^T R_d du_k

with ``du_k = u_k - u_{k-1}`` (``u_{-1}`` the input applied last), subject to
``|u_k| <= u_max``. Two QP forms, both built once:

``condensed`` (default): the inputs are the only variables. ``Y = Phi z_0 + Gamma U``, so the
Hessian (N m x N m) is fixed and each step only rewrites ``q = F z_0 - G r - H u_{-1}``: one
(N m x n) product, then a warm-started OSQP solve whose size does not depend on the lifted
size ``n``.

``sparse``: states and inputs are variables with the dynamics as equality rows (the textbook
OSQP MPC); each step rewrites ``l``/``u`` (the initial lifted state) and ``q`` (the target).
With a dense ``K`` the equality block holds ``N n^2`` non-zeros, so it is only practical for
small lifts; it is here as the check on the condensed form and for the benchmark.

:class:`BilinearMPC` plans with a bilinear model (``+ sum_i u_i N_i z``) by linearised QPs
about the shifted last plan, condensed the same way. :class:`KoopmanMPCKind` and
:class:`BilinearMPCKind` are their lines in :data:`koopcli.control.controllers.CONTROLLERS`.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any, ClassVar, Literal

import numpy as np
import osqp
import scipy.sparse as sp
from numba import njit

from koopcli.control.controllers import ControllerKind, ControllerSpec, mpc_name, planner_for
from koopcli.control.cost import MPCSetup, MPCWeights
from koopcli.control.edmdc import controlled
from koopcli.models.base import LinearKoopman

__all__ = ["BilinearMPC", "BilinearMPCKind", "KoopmanMPC", "KoopmanMPCKind", "MPCSetup",
           "MPCWeights", "mpc_for"]


def _solver_settings(eps: float, max_iter: int) -> dict:
    return dict(
        verbose=False,
        warm_starting=True,
        polishing=False,
        eps_abs=eps,
        eps_rel=eps,
        max_iter=max_iter,
        check_termination=5,
    )


class KoopmanMPC:
    """Receding-horizon linear MPC on a :class:`LinearKoopman` with ``B`` (``K``, ``B``,
    ``C``, ``lift``); one OSQP problem for the run.

    ``control(x, target)`` lifts the measured state, updates the QP, solves it warm and
    returns the first input. ``last_solve_s`` is the wall time of that whole call (lift,
    update and solve); ``last_status`` the OSQP status string.
    """

    def __init__(
        self,
        model: LinearKoopman,
        horizon: int,
        weights: MPCWeights,
        u_max: float | np.ndarray,
        *,
        form: Literal["condensed", "sparse"] = "condensed",
        eps: float = 1e-4,
        max_iter: int = 4000,
        output_rows: np.ndarray | None = None,
    ) -> None:
        if horizon < 1:
            raise ValueError(f"horizon={horizon} must be at least 1 step")
        self.model = controlled(model)
        self.N = int(horizon)
        self.form = form
        self.C = model.C if output_rows is None else model.C[np.asarray(output_rows)]
        n_y = self.C.shape[0]
        if weights.Q.shape != (n_y, n_y):
            raise ValueError(f"Q has shape {weights.Q.shape}; the model has {n_y} outputs")
        self.weights = weights
        self.m = model.n_input
        self.u_max = np.broadcast_to(np.asarray(u_max, float), (self.m,)).copy()
        self._solver = osqp.OSQP()
        settings = _solver_settings(eps, max_iter)
        if form == "condensed":
            self._build_condensed(settings)
        elif form == "sparse":
            self._build_sparse(settings)
        else:
            raise ValueError(f"form={form!r}; choose 'condensed' or 'sparse'")
        self.reset()

    # -- construction -------------------------------------------------------------------

    def _rate_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """``D`` (N m, N m) with ``D U - E u_{-1}`` the input increments, and ``E``."""
        N, m = self.N, self.m
        D = np.eye(N * m) - np.eye(N * m, k=-m)
        E = np.zeros((N * m, m))
        E[:m] = np.eye(m)
        return D, E

    def _build_condensed(self, settings: dict) -> None:
        K, B, C, N, m = self.model.K, self.model.B, self.C, self.N, self.m
        n, n_y = K.shape[0], C.shape[0]
        Phi = np.empty((N * n_y, n))
        CKk = C.copy()  # C K^(k-1), (n_y, n)
        Gamma = np.zeros((N * n_y, N * m))
        blocks = []  # C K^j B for j = 0..N-1
        for k in range(N):
            blocks.append(CKk @ B)
            CKk = CKk @ K
            Phi[k * n_y : (k + 1) * n_y] = CKk
        for k in range(N):  # y_{k+1} = ... + sum_j C K^(k-j) B u_j
            for j in range(k + 1):
                Gamma[k * n_y : (k + 1) * n_y, j * m : (j + 1) * m] = blocks[k - j]
        Qbar = np.kron(np.eye(N), self.weights.Q)
        D, E = self._rate_matrices()
        Rd = np.kron(np.eye(N), self.weights.R_d)
        GtQ = Gamma.T @ Qbar
        P = 2.0 * (GtQ @ Gamma + np.kron(np.eye(N), self.weights.R) + D.T @ Rd @ D)
        P = 0.5 * (P + P.T)
        # q = F z0 - G r - H u_prev
        self._F = np.ascontiguousarray(2.0 * GtQ @ Phi)
        self._G = 2.0 * GtQ @ np.kron(np.ones((N, 1)), np.eye(n_y))
        self._H = 2.0 * D.T @ Rd @ E
        bound = np.tile(self.u_max, N)
        self._solver.setup(
            sp.triu(sp.csc_matrix(P), format="csc"),
            np.zeros(N * m),
            sp.identity(N * m, format="csc"),
            -bound,
            bound,
            **settings,
        )
        self._Phi, self._Gamma = Phi, Gamma

    def _build_sparse(self, settings: dict) -> None:
        K, B, C, N, m = self.model.K, self.model.B, self.C, self.N, self.m
        n = K.shape[0]
        nz = (N + 1) * n
        Qz = C.T @ self.weights.Q @ C
        D, E = self._rate_matrices()
        Rd = np.kron(np.eye(N), self.weights.R_d)
        Pz = sp.block_diag([sp.csc_matrix((n, n))] + [sp.csc_matrix(2.0 * Qz)] * N)
        Pu = sp.csc_matrix(2.0 * (np.kron(np.eye(N), self.weights.R) + D.T @ Rd @ D))
        P = sp.block_diag([Pz, Pu], format="csc")
        # Dynamics: -z_0 = -z_init; z_{k+1} - K z_k - B u_k = 0.
        Ax = sp.kron(sp.eye(N + 1), -sp.eye(n)) + sp.kron(sp.eye(N + 1, k=-1), sp.csc_matrix(K))
        Bu = sp.kron(sp.vstack([sp.csc_matrix((1, N)), sp.eye(N)]), sp.csc_matrix(B))
        Aeq = sp.hstack([Ax, Bu])
        Aineq = sp.hstack([sp.csc_matrix((N * m, nz)), sp.eye(N * m)])
        A = sp.vstack([Aeq, Aineq], format="csc")
        bound = np.tile(self.u_max, N)
        self._leq = np.zeros(nz)
        self._l = np.concatenate([self._leq, -bound])
        self._u = np.concatenate([self._leq, bound])
        self._qz = -2.0 * C.T @ self.weights.Q  # times r, per stage
        self._H = 2.0 * D.T @ Rd @ E
        self._nz, self._n = nz, n
        self._solver.setup(
            sp.triu(P, format="csc"), np.zeros(nz + N * m), A, self._l, self._u, **settings
        )

    # -- per step -----------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the last input (the rate penalty starts from 0) and the warm start."""
        self.u_prev = np.zeros(self.m)
        self.last_solve_s = float("nan")
        self.last_status = ""
        self.last_iter = 0
        self.last_plan: np.ndarray | None = None

    def reference(self, target: float | np.ndarray) -> np.ndarray:
        """Output reference (n_y,): a scalar target is a position at rest ``(r, 0, ...)``."""
        r = np.asarray(target, float)
        if r.ndim == 0:
            out = np.zeros(self.C.shape[0])
            out[0] = r
            return out
        return r

    def _update(self, z0: np.ndarray, r: np.ndarray) -> None:
        if self.form == "condensed":
            q = self._F @ z0 - self._G @ r - self._H @ self.u_prev
            self._solver.update(q=q)
        else:
            n, N = self._n, self.N
            self._l[:n] = -z0
            self._u[:n] = -z0
            qz = np.concatenate([np.zeros(n), np.tile(self._qz @ r, N)])
            q = np.concatenate([qz, -self._H @ self.u_prev])
            self._solver.update(q=q, l=self._l, u=self._u)

    def control(self, x: np.ndarray, target: float | np.ndarray) -> float | np.ndarray:
        """First input of the plan from the measured state ``x`` (n_state,)."""
        t0 = time.perf_counter()
        z0 = self.model.lift.transform(np.asarray(x, float)[None])[0]
        self._update(z0, self.reference(target))
        res = self._solver.solve(raise_error=False)
        sol = res.x
        if sol is None or not np.all(np.isfinite(sol)):
            plan = np.zeros(self.N * self.m)  # the solver gave up: coast, and say so
        else:
            plan = sol[-self.N * self.m :]
        u0 = np.clip(plan[: self.m], -self.u_max, self.u_max)
        self.last_solve_s = time.perf_counter() - t0
        self.last_status = str(res.info.status)
        self.last_iter = int(res.info.iter)
        self.last_plan = plan
        self.u_prev = u0
        return float(u0[0]) if self.m == 1 else u0

    def predicted_outputs(self, x: np.ndarray, plan: np.ndarray) -> np.ndarray:
        """Outputs (N, n_y) the model predicts from ``x`` under ``plan`` (N m,)."""
        z = self.model.lift.transform(np.asarray(x, float)[None])[0]
        out = np.empty((self.N, self.C.shape[0]))
        for k in range(self.N):
            z = self.model.K @ z + self.model.B @ plan[k * self.m : (k + 1) * self.m]
            out[k] = self.C @ z
        return out


@njit(cache=True)
def _linearise(K, B, Nflat, Nrows, C, z0, plan):  # noqa: ANN001, ANN202
    """:meth:`BilinearMPC.linearise` compiled: the loop is 20 small products a step, so
    in Python its overhead, not the arithmetic, set the step time."""
    N, m = plan.shape
    n = K.shape[0]
    n_y = C.shape[0]
    S = np.zeros((n, N * m))
    Y = np.empty(N * n_y)
    Gamma = np.zeros((N * n_y, N * m))
    z = z0.copy()
    for k in range(N):
        u = plan[k]
        A = K + np.dot(u, Nflat).reshape(n, n)
        nz = np.dot(Nrows, z)
        for i in range(m):
            S[:, k * m + i] = B[:, i] + nz[i * n:(i + 1) * n]
        if k:
            S[:, : k * m] = np.dot(A, np.ascontiguousarray(S[:, : k * m]))
        z = np.dot(A, z) + np.dot(B, u)
        Y[k * n_y:(k + 1) * n_y] = np.dot(C, z)
        Gamma[k * n_y:(k + 1) * n_y, : (k + 1) * m] = np.dot(
            C, np.ascontiguousarray(S[:, : (k + 1) * m]))
    return Y, Gamma


class BilinearMPC(KoopmanMPC):
    """MPC on a bilinear lifted model ``z_{k+1} = K z_k + B u_k + sum_i u_{k,i} N_i z_k``
    by sequential QPs about the last plan.

    Each step shifts the last plan ``U`` by one interval, rolls the bilinear model out
    under it from the lifted measured state (``z``), and linearises about that rollout:
    ``dz_{k+1} = A_k dz_k + B_k du_k`` with ``A_k = K + sum_i u_{k,i} N_i`` and
    ``B_k = B + [N_1 z_k .. N_m z_k]``, ``dz_0 = 0``. The outputs are then affine in the
    inputs, ``Y = Y(U) + Gamma (U' - U)``, and the QP in ``U'`` is condensed as for the
    linear model: same cost, same bounds, one OSQP problem whose Hessian values (not its
    pattern) are rewritten each iteration, warm-started. ``sqp_iterations`` QPs per step,
    each about the previous one's plan.
    """

    def __init__(self, model: LinearKoopman, horizon: int, weights: MPCWeights,
                 u_max: float | np.ndarray, *, sqp_iterations: int = 2, eps: float = 1e-4,
                 max_iter: int = 4000) -> None:
        if getattr(model, "N", None) is None:
            raise ValueError("BilinearMPC needs a bilinear model (K, B, N)")
        if sqp_iterations < 1:
            raise ValueError(f"sqp_iterations={sqp_iterations} must be at least 1")
        self.sqp_iterations = int(sqp_iterations)
        super().__init__(model, horizon, weights, u_max, form="condensed", eps=eps,
                         max_iter=max_iter)

    def _build_condensed(self, settings: dict) -> None:
        N, m, n_y = self.N, self.m, self.C.shape[0]
        nU = N * m
        self._Qbar = np.kron(np.eye(N), self.weights.Q)
        D, E = self._rate_matrices()
        Rd = np.kron(np.eye(N), self.weights.R_d)
        self._P0 = 2.0 * (np.kron(np.eye(N), self.weights.R) + D.T @ Rd @ D)
        self._H = 2.0 * D.T @ Rd @ E
        self._Ir = np.kron(np.ones((N, 1)), np.eye(n_y))
        pattern = sp.triu(sp.csc_matrix(np.ones((nU, nU))), format="csc")
        self._rows = pattern.indices.copy()
        self._cols = np.repeat(np.arange(nU), np.diff(pattern.indptr))
        bound = np.tile(self.u_max, N)
        pattern.data[:] = self._P0[self._rows, self._cols] + np.where(
            self._rows == self._cols, 1.0, 0.0)  # any positive definite start
        self._solver.setup(pattern, np.zeros(nU), sp.identity(nU, format="csc"), -bound,
                           bound, **settings)

    def reset(self) -> None:
        super().reset()
        self._plan = np.zeros((self.N, self.m))

    def linearise(self, z0: np.ndarray, plan: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Outputs ``Y`` (N n_y,) of the bilinear rollout from ``z0`` under ``plan``
        (N, m) and their sensitivity ``Gamma`` (N n_y, N m) to the plan."""
        if not hasattr(self, "_Nflat"):
            n, m = self.model.K.shape[0], self.m
            self._Nflat = np.ascontiguousarray(self.model.N.reshape(m, n * n))
            self._Nrows = np.ascontiguousarray(self.model.N.reshape(m * n, n))
            self._K = np.ascontiguousarray(self.model.K)
            self._B = np.ascontiguousarray(self.model.B)
            self._Cc = np.ascontiguousarray(self.C)
        return _linearise(self._K, self._B, self._Nflat, self._Nrows, self._Cc,
                          np.ascontiguousarray(z0, dtype=np.float64),
                          np.ascontiguousarray(plan, dtype=np.float64))

    def control(self, x: np.ndarray, target: float | np.ndarray) -> float | np.ndarray:
        t0 = time.perf_counter()
        z0 = self.model.lift.transform(np.asarray(x, float)[None])[0]
        r = np.tile(self.reference(target), self.N)
        plan = np.vstack([self._plan[1:], self._plan[-1:]])
        status, iters = "solved", 0
        for _ in range(self.sqp_iterations):
            Y, G = self.linearise(z0, plan)
            if not (np.all(np.isfinite(Y)) and np.all(np.isfinite(G))):
                status = "diverged rollout"
                plan = np.zeros_like(plan)
                break
            U = plan.reshape(-1)
            GtQ = G.T @ self._Qbar
            P = self._P0 + 2.0 * GtQ @ G
            q = 2.0 * GtQ @ (Y - G @ U - r) - self._H @ self.u_prev
            self._solver.update(Px=P[self._rows, self._cols], q=q)
            res = self._solver.solve(raise_error=False)
            iters += int(res.info.iter)
            if res.x is None or not np.all(np.isfinite(res.x)):
                status = str(res.info.status)
                break
            status = str(res.info.status)
            plan = np.clip(res.x.reshape(self.N, self.m), -self.u_max, self.u_max)
        u0 = np.clip(plan[0], -self.u_max, self.u_max)
        self._plan = plan
        self.last_solve_s = time.perf_counter() - t0
        self.last_status = status
        self.last_iter = iters
        self.last_plan = plan.reshape(-1)
        self.u_prev = u0
        return float(u0[0]) if self.m == 1 else u0


class KoopmanMPCKind(ControllerKind):
    """One :class:`KoopmanMPC` per linear model of the task (``z+ = K z + B u``)."""

    kind: ClassVar[str] = "koopman_mpc"
    role: ClassVar[str] = "model"
    plans_with: ClassVar[str | None] = "linear"
    method: ClassVar[str] = "OSQP"
    """How the report names the solver: ``Koopman MPC (<model>, <method>)``."""

    @classmethod
    def build(cls, model: LinearKoopman, setup: MPCSetup) -> KoopmanMPC:
        return KoopmanMPC(model, setup.horizon, setup.weights, setup.u_max, eps=setup.eps,
                          max_iter=setup.max_iter)

    @classmethod
    def offers(cls, task: Any, models: Mapping[str, Any]) -> list[ControllerSpec]:
        from koopcli.models import MODELS

        mine = [n for n, m in models.items() if getattr(m, "kind", "linear") == cls.plans_with]
        if not mine:
            return []
        setup = task.mpc()

        def make(model: Any) -> Any:
            return lambda: cls.build(model, setup)

        return [ControllerSpec(mpc_name(n), cls.kind, cls.role,
                               f"Koopman MPC ({n}, {cls.method})",
                               MODELS[n].colour if n in MODELS else cls.colour,
                               make(models[n]), model=n) for n in mine]


class BilinearMPCKind(KoopmanMPCKind):
    """One :class:`BilinearMPC` per bilinear model of the task (``<base>_bl``)."""

    kind: ClassVar[str] = "bilinear_mpc"
    plans_with: ClassVar[str | None] = "bilinear"
    method: ClassVar[str] = "bilinear SQP, OSQP"

    @classmethod
    def build(cls, model: LinearKoopman, setup: MPCSetup) -> KoopmanMPC:
        return BilinearMPC(model, setup.horizon, setup.weights, setup.u_max,
                           sqp_iterations=setup.sqp_iterations, eps=setup.eps,
                           max_iter=setup.max_iter)


def mpc_for(model: LinearKoopman, horizon: int, weights: MPCWeights,
            u_max: float | np.ndarray, *, eps: float, max_iter: int,
            sqp_iterations: int) -> KoopmanMPC:
    """The MPC that plans with ``model``'s kind (the registry's planner for it): one condensed
    QP for a linear model, ``sqp_iterations`` linearised QPs per step for a bilinear one."""
    kind = planner_for(getattr(model, "kind", "linear"))
    return kind.build(model, MPCSetup(weights, horizon, u_max, eps, max_iter,  # type: ignore[attr-defined]
                                      sqp_iterations))
