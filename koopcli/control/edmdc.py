"""EDMD with control (EDMDc): ``z_{t+1} = K z_t + B u_t``, ``x_t = C z_t``, ``z = lift(x)``.

``[K B]`` minimises ``sum ||z_{t+1} - K z_t - B u_t||^2`` plus the relative ridge of
:func:`koopcli.models.linear_fit.solve_koopman`, which solves it on the stacked regressor
``[z_t; u_t]`` (the Jacobi scaling makes ``ridge`` independent of the units of ``u``): the
train stage's EDMD with inputs. The lift is any fitted :class:`~koopcli.observables.Lift`
that starts with the state (as :func:`koopcli.observables.state_lift` builds), so
``C = [I 0]`` is exact.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from koopcli.models.base import LinearKoopman, TrainingSet
from koopcli.models.linear_fit import fit_edmd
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


def from_linear(model: LinearKoopman) -> ControlledKoopman:
    """The controlled model of a fitted :class:`LinearKoopman` with ``B`` (EDMDc in the
    train stage, or a deep model's learned ``B``)."""
    if model.B is None:
        raise ValueError("the model has no input matrix B (it was fitted without inputs)")
    return ControlledKoopman(np.ascontiguousarray(model.K), np.ascontiguousarray(model.B),
                             model.C, model.lift)


def fit_edmdc(lift: Lift, x: np.ndarray, u: np.ndarray, ridge: float) -> ControlledKoopman:
    """EDMDc on ``lift`` over the pairs of trajectories ``x`` (n_traj, n_steps, n_state)
    driven by ``u`` (n_traj, n_steps - 1) or (n_traj, n_steps - 1, n_input): the study's
    own fit (:func:`koopcli.models.linear_fit.fit_edmd` with inputs).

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
    return from_linear(fit_edmd(lift, TrainingSet.full(x, u), ridge))
