"""The quadratic MPC cost a control task hands to its planners (numpy only: a task's module
imports this when ``params.yaml`` is validated, before any solver is loaded)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MPCWeights:
    """Output weight ``Q`` (n_y, n_y), input weight ``R`` and input-rate weight ``R_d``
    (n_u, n_u); ``y = C z`` (the state for models lifted with the state first)."""

    Q: np.ndarray
    R: np.ndarray
    R_d: np.ndarray

    @classmethod
    def diagonal(cls, q: list[float], r: float, r_d: float = 0.0, n_u: int = 1) -> MPCWeights:
        return cls(np.diag(np.asarray(q, float)), r * np.eye(n_u), r_d * np.eye(n_u))


@dataclass(frozen=True)
class MPCSetup:
    """Everything a Koopman MPC of a task needs besides its model: the cost, the horizon
    (control intervals), the input bound ``|u_i| <= u_max_i`` (a float, or (n_u,)) and the
    OSQP settings; ``sqp_iterations`` linearised QPs per step for a bilinear model."""

    weights: MPCWeights
    horizon: int
    u_max: float | np.ndarray
    eps: float
    max_iter: int
    sqp_iterations: int
