"""EDMD on Gaussian RBFs: ``z = [x, RBF_1(x) .. RBF_n(x)]``, ``K`` by least squares.

The states are the first observables, so the output map ``C = [I 0]`` is exact.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from pydantic import Field, field_validator

from koopcli.models.base import (
    Estimator,
    FitContext,
    FitResult,
    KoopmanModel,
    ModelConfig,
    state_output_map,
)
from koopcli.observables.rbf import RbfFeatures, StateScaling


class EdmdConfig(ModelConfig):
    """Hyperparameters of EDMD-RBF (``train.<system>.rbf``)."""

    ridge: float = Field(
        1e-12,
        ge=0,
        description="Tikhonov weight on K, relative to the mean diagonal of Z^T Z; "
        "0 (exact least squares) or at least 1e-12",
    )

    @field_validator("ridge")
    @classmethod
    def _useful_ridge(cls, value: float) -> float:
        if 0.0 < value < MIN_RIDGE:
            raise ValueError(f"must be 0 or at least {MIN_RIDGE}; smaller is round-off")
        return value


MIN_RIDGE = 1e-12
"""Smallest useful relative ridge: below it the Gram route loses double precision."""


def fit_linear_map(z_now: np.ndarray, z_next: np.ndarray, ridge: float = 0.0) -> np.ndarray:
    """Least-squares ``K`` with ``z_next ~= z_now @ K.T``; both (n_pairs, n_lift).

    ``ridge == 0``: the minimum-norm least-squares solution through the SVD of ``Z``
    (exact, slower). ``ridge >= MIN_RIDGE``: Tikhonov through the eigen-decomposition of
    the Gram matrix, ``K^T = V diag(1 / (w + lam)) V^T Z^T Z'`` with ``Z^T Z = V diag(w)
    V^T`` and ``lam = ridge * mean(w)`` (relative to the mean diagonal of ``Z^T Z``), about
    ten times faster for tall data; ``lam`` bounds the condition number it inverts.
    """
    if ridge == 0.0:
        kt, *_ = np.linalg.lstsq(z_now, z_next, rcond=None)
        return kt.T
    if ridge < MIN_RIDGE:
        raise ValueError(f"ridge={ridge} is below {MIN_RIDGE} (use 0 for exact least squares)")
    w, v = np.linalg.eigh(z_now.T @ z_now)
    lam = ridge * float(np.mean(w))
    kt = v @ ((v.T @ (z_now.T @ z_next)) / (np.maximum(w, 0.0) + lam)[:, None])
    return kt.T


def consecutive_pairs(trajectories: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All (x_t, x_{t+1}) pairs of (n_traj, n_steps, n_state): two (n_pairs, n_state)."""
    n_state = trajectories.shape[-1]
    return (
        trajectories[:, :-1].reshape(-1, n_state),
        trajectories[:, 1:].reshape(-1, n_state),
    )


def lift_states_and_rbf(x: np.ndarray, rbf: RbfFeatures) -> np.ndarray:
    """``[x, RBF(x)]`` for ``x`` (..., n_state): shape (..., n_state + n_rbf)."""
    return np.concatenate([x, rbf.transform(x)], axis=-1)


class EdmdRbfModel(KoopmanModel):
    """Fitted EDMD-RBF model: ``K``, ``C`` and the RBFs that lift a state."""

    family: ClassVar[str] = "rbf"

    def __init__(self, K: np.ndarray, C: np.ndarray, rbf: RbfFeatures) -> None:
        super().__init__(K, C)
        self.rbf = rbf

    def lift(self, x: np.ndarray) -> np.ndarray:
        return lift_states_and_rbf(x, self.rbf)

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {
            "K": self.K,
            "C": self.C,
            "centers": self.rbf.centers,
            "scale_mean": self.rbf.scaling.mean,
            "scale_std": self.rbf.scaling.std,
        }

    def attrs(self) -> dict[str, Any]:
        return {"eps": float(self.rbf.eps), "n_rbf": self.rbf.n_rbf}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], attrs: dict[str, Any]) -> EdmdRbfModel:
        centers, mean = arrays["centers"], arrays["scale_mean"]
        n_state = mean.shape[0]
        if (
            centers.ndim != 2
            or centers.shape[1] != n_state
            or arrays["scale_std"].shape != mean.shape
            or arrays["K"].shape[0] != n_state + centers.shape[0]
            or arrays["C"].shape[0] != n_state
        ):
            raise ValueError("K, C, centers and scaling have inconsistent shapes")
        rbf = RbfFeatures(
            centers=arrays["centers"],
            scaling=StateScaling(mean=arrays["scale_mean"], std=arrays["scale_std"]),
            eps=float(attrs["eps"]),
        )
        return cls(arrays["K"], arrays["C"], rbf)


class EdmdRbf(Estimator):
    """EDMD over all consecutive pairs of all training trajectories."""

    Config: ClassVar[type[ModelConfig]] = EdmdConfig
    needs_rbf: ClassVar[bool] = True
    config: EdmdConfig

    def fit(self, trajectories: np.ndarray, context: FitContext) -> FitResult:
        if context.rbf is None:
            raise ValueError("EDMD-RBF needs the RBF centres from cluster-rbf")
        x_now, x_next = consecutive_pairs(trajectories)
        z_now = lift_states_and_rbf(x_now, context.rbf)
        z_next = lift_states_and_rbf(x_next, context.rbf)
        K = fit_linear_map(z_now, z_next, self.config.ridge)
        C = state_output_map(trajectories.shape[-1], K.shape[0])
        return FitResult(model=EdmdRbfModel(K, C, context.rbf))
