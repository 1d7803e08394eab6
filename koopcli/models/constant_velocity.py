"""Constant-velocity yardstick: positions advance by ``dt`` times the velocity, velocities
hold. On a state ``x = [q, qdot]`` (block: x, xdot; peg: x, y, theta, xdot, ydot,
thetadot) it is the linear model ``K = [[I, dt I], [0, I]]`` on ``z = x`` with ``C = I``:
a :class:`LinearKoopman`, so it shares the linear rollout, spectrum and storage. It knows
no force (no gravity, no contact) and ignores the inputs (no ``B``): what a model must beat
over a few steps from a measured state.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from koopcli.models.base import (
    Estimator,
    FitContext,
    FitResult,
    LinearKoopman,
    ModelConfig,
)
from koopcli.models.linear_fit import TrainingData
from koopcli.observables import Tree
from koopcli.observables.identity import IdentityLift


def constant_velocity_map(dt: float, n_pos: int) -> np.ndarray:
    """``K = [[I, dt I], [0, I]]`` of shape (2 n_pos, 2 n_pos)."""
    K = np.eye(2 * n_pos)
    K[:n_pos, n_pos:] = dt * np.eye(n_pos)
    return K


class ConstantVelocityModel(LinearKoopman):
    """``q_{t+1} = q_t + dt qdot_t``, ``qdot_{t+1} = qdot_t`` on the state ``[q, qdot]``;
    ``dt`` the model step (s), ``n_pos`` the number of positions ``q``."""

    kind: ClassVar[str] = "cv"

    def __init__(self, dt: float, n_pos: int) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt={dt} s must be a positive model step")
        if n_pos < 1:
            raise ValueError(f"n_pos={n_pos} must be positive")
        n = 2 * int(n_pos)
        super().__init__(constant_velocity_map(dt, n_pos), np.eye(n), IdentityLift(n))
        self.dt = float(dt)
        self.n_pos = int(n_pos)

    def attrs(self) -> dict[str, Any]:
        return {**super().attrs(), "dt": self.dt, "n_pos": self.n_pos}

    @classmethod
    def from_arrays(cls, arrays: Tree, attrs: dict[str, Any]) -> ConstantVelocityModel:
        model = cls(float(attrs["dt"]), int(attrs["n_pos"]))
        if not np.array_equal(np.asarray(arrays["K"]), model.K):
            raise ValueError(f"the stored K is not the constant-velocity map of "
                             f"dt={model.dt} s on {model.n_pos} positions")
        return model


class ConstantVelocityConfig(ModelConfig):
    """No hyperparameters: the model step comes from the training data."""


class ConstantVelocity(Estimator):
    """Builds :class:`ConstantVelocityModel` from the state layout and ``context.dt``."""

    Config: ClassVar[type[ModelConfig]] = ConstantVelocityConfig
    chunked: ClassVar[bool] = True

    def fit(self, data: TrainingData, context: FitContext) -> FitResult:
        n = int(data.n_state)
        if n % 2:
            raise ValueError(f"cv needs a state [q, qdot] of positions then velocities, an "
                             f"even number of components; this system has {n}")
        if context.dt is None:
            raise ValueError("cv needs the model step dt (FitContext.dt), which `koop train` "
                             "sets from the trajectories' dt and the stride")
        if not (math.isfinite(context.dt) and context.dt > 0):
            raise ValueError(f"cv needs a positive model step; got dt={context.dt} s")
        return FitResult(model=ConstantVelocityModel(context.dt, n // 2))
