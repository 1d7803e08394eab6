"""EDMD on fixed dictionaries, and the linear yardsticks.

- ``EdmdRbf``: ``z = [x, 1, RBF(x)]`` with the model's RBF set from ``cluster-rbf``.
- ``Dmd``: ``z = [x, 1]``, DMD with an affine term (exact for free flight alone).
- ``Freeze``: ``K = I`` on ``z = x``, the prediction "nothing moves".
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import Field, field_validator

from koopcli.models.base import (
    Estimator,
    FitContext,
    FitResult,
    LinearKoopman,
    ModelConfig,
)
from koopcli.models.linear_fit import MIN_RIDGE, TrainingData, check_ridge, fit_edmd
from koopcli.models.spectral import clip_spectral_radius
from koopcli.observables import state_lift
from koopcli.observables.identity import IdentityLift


class EdmdConfig(ModelConfig):
    """Hyperparameters of an EDMD fit (``train.<system>.<model>``)."""

    ridge: float = Field(
        1e-10,
        ge=0,
        description=f"Tikhonov weight relative to the unit-scaled Gram diagonal; 0 (exact "
        f"least squares) or at least {MIN_RIDGE}",
    )
    spectral_radius_max: float | None = Field(
        1.0,
        gt=0,
        description="eigenvalues of K beyond this modulus are pulled onto it (as for the deep "
        "models), so long rollouts stay bounded; null: K as fitted",
    )

    @field_validator("ridge")
    @classmethod
    def _useful_ridge(cls, value: float) -> float:
        return check_ridge(value)


def bounded(model: LinearKoopman, rho_max: float | None) -> LinearKoopman:
    """``model`` with its spectral radius bounded by ``rho_max`` (``None``: unchanged)."""
    if rho_max is None:
        return model
    K = clip_spectral_radius(model.K, rho_max)
    return LinearKoopman(K, model.C, model.lift, model.B)


class EdmdRbf(Estimator):
    """EDMD over all consecutive pairs of the training windows, lifted by ``[x, 1, RBF]``."""

    Config: ClassVar[type[ModelConfig]] = EdmdConfig
    chunked: ClassVar[bool] = True
    config: EdmdConfig

    def fit(self, data: TrainingData, context: FitContext) -> FitResult:
        if context.rbf is None:
            raise ValueError("EDMD-RBF needs its RBF set from cluster-rbf")
        model = fit_edmd(state_lift(data.n_state, context.rbf), data, self.config.ridge)
        return FitResult(model=bounded(model, self.config.spectral_radius_max))


class Dmd(Estimator):
    """DMD with a constant: ``z = [x, 1]`` (linear on the state plus an offset)."""

    Config: ClassVar[type[ModelConfig]] = EdmdConfig
    chunked: ClassVar[bool] = True
    config: EdmdConfig

    def fit(self, data: TrainingData, context: FitContext) -> FitResult:
        model = fit_edmd(state_lift(data.n_state), data, self.config.ridge)
        return FitResult(model=bounded(model, self.config.spectral_radius_max))


class FreezeConfig(ModelConfig):
    """No hyperparameters."""


class Freeze(Estimator):
    """``x_t = x_0`` for every step: the yardstick a model must beat to say anything."""

    Config: ClassVar[type[ModelConfig]] = FreezeConfig
    chunked: ClassVar[bool] = True

    def fit(self, data: TrainingData, context: FitContext) -> FitResult:
        n = data.n_state
        # no B: the state is held whatever the input (the yardstick ignores it)
        return FitResult(model=LinearKoopman(np.eye(n), np.eye(n), IdentityLift(n)))
