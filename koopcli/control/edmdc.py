"""EDMD with control (EDMDc): ``z_{t+1} = K z_t + B u_t``, ``x_t = C z_t``, ``z = lift(x)``.

``[K B]`` minimises ``sum ||z_{t+1} - K z_t - B u_t||^2`` plus the relative ridge of
:func:`koopcli.models.linear_fit.solve_koopman`, which solves it on the stacked regressor
``[z_t; u_t]`` (the Jacobi scaling makes ``ridge`` independent of the units of ``u``). The
lift is any fitted :class:`~koopcli.observables.Lift` that starts with the state (as
:func:`koopcli.observables.state_lift` builds), so ``C = [I 0]`` is exact. Not registered in
``MODELS``: the study's models are autonomous.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from koopcli.models.base import state_output_map
from koopcli.models.linear_fit import solve_koopman
from koopcli.observables import Lift, Tree, lift_from_arrays


@dataclass(frozen=True)
class ControlledKoopman:
    """A fitted lifted linear model with inputs; arrays plus the fitted lift.

    ``K`` (n_lift, n_lift), ``B`` (n_lift, n_input), ``C`` (n_state, n_lift).
    """

    K: np.ndarray
    B: np.ndarray
    C: np.ndarray
    lift: Lift

    @property
    def n_lift(self) -> int:
        return int(self.K.shape[0])

    @property
    def n_input(self) -> int:
        return int(self.B.shape[1])

    @property
    def n_state(self) -> int:
        return int(self.C.shape[0])

    def predict(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Predicted states from ``x0`` (n_traj, n_state) under ``u`` (n_traj, n_steps,
        n_input) (or (n_traj, n_steps) for one input): (n_traj, n_steps + 1, n_state).

        Linear in the lifted space from ``z_0 = lift(x_0)``, never re-lifted."""
        x0 = np.atleast_2d(np.asarray(x0, dtype=np.float64))
        u = np.asarray(u, dtype=np.float64)
        if u.ndim == 2:
            u = u[..., None]
        if u.shape[0] != x0.shape[0] or u.shape[2] != self.n_input:
            raise ValueError(
                f"u of shape {u.shape} does not match {x0.shape[0]} states and "
                f"{self.n_input} inputs; pass (n_traj, n_steps, n_input)"
            )
        z = self.lift.transform(x0)
        out = np.empty((x0.shape[0], u.shape[1] + 1, self.n_state))
        out[:, 0] = z @ self.C.T
        Kt, Bt, Ct = self.K.T, self.B.T, self.C.T
        for k in range(u.shape[1]):
            z = z @ Kt + u[:, k] @ Bt
            out[:, k + 1] = z @ Ct
        return out

    def to_arrays(self) -> Tree:
        return {"K": self.K, "B": self.B, "C": self.C, "lift": self.lift.to_arrays()}

    def attrs(self) -> dict[str, Any]:
        return {"kind": "edmdc", "lift": self.lift.describe()}

    @classmethod
    def from_arrays(cls, arrays: Tree, attrs: dict[str, Any]) -> ControlledKoopman:
        lift = lift_from_arrays(arrays["lift"], attrs["lift"])
        return cls(
            np.asarray(arrays["K"], np.float64),
            np.asarray(arrays["B"], np.float64),
            np.asarray(arrays["C"], np.float64),
            lift,
        )


def accumulate_gram_input(
    lift: Lift, x: np.ndarray, u: np.ndarray, max_pairs: int = 50_000
) -> tuple[np.ndarray, np.ndarray]:
    """``G = Psi^T Psi`` (n+m, n+m) and ``A = Psi^T Z'`` (n+m, n) over every pair, with
    ``Psi = [z_t, u_t]`` rows. ``x`` (n_traj, n_steps, n_state), ``u`` (n_traj, n_steps - 1,
    n_input); chunks of whole trajectories keep memory at about ``max_pairs`` lifted rows."""
    n, m = lift.n_out, u.shape[-1]
    G = np.zeros((n + m, n + m))
    A = np.zeros((n + m, n))
    per_traj = max(1, max_pairs // max(1, x.shape[1] - 1))
    for start in range(0, x.shape[0], per_traj):
        xs, us = x[start : start + per_traj], u[start : start + per_traj]
        z = lift.transform(xs)
        psi = np.concatenate([z[:, :-1], us], axis=-1).reshape(-1, n + m)
        nxt = z[:, 1:].reshape(-1, n)
        G += psi.T @ psi
        A += psi.T @ nxt
    return G, A


def fit_edmdc(lift: Lift, x: np.ndarray, u: np.ndarray, ridge: float) -> ControlledKoopman:
    """EDMDc on ``lift`` over the pairs of trajectories ``x`` (n_traj, n_steps, n_state)
    driven by ``u`` (n_traj, n_steps - 1) or (n_traj, n_steps - 1, n_input).

    ``ridge`` is relative (see :func:`solve_koopman`); 0 gives minimum-norm least squares.
    """
    x = np.asarray(x, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    if u.ndim == 2:
        u = u[..., None]
    if x.ndim != 3 or u.shape[:2] != (x.shape[0], x.shape[1] - 1):
        raise ValueError(
            f"x {x.shape} and u {u.shape} do not pair up: need x (n_traj, n_steps, n_state) "
            "and u (n_traj, n_steps - 1[, n_input]), one input per interval"
        )
    if x.shape[1] < 2:
        raise ValueError("the trajectories hold no consecutive pairs")
    G, A = accumulate_gram_input(lift, x, u)
    KB = solve_koopman(G, A, ridge)
    n = lift.n_out
    return ControlledKoopman(
        K=np.ascontiguousarray(KB[:, :n]),
        B=np.ascontiguousarray(KB[:, n:]),
        C=state_output_map(x.shape[-1], n),
        lift=lift,
    )
