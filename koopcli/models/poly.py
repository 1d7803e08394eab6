"""EDMD on monomials: ``z = [x, 1, monomials of degree 2..d of the standardised state]``."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import Field

from koopcli.models.base import Estimator, FitContext, FitResult, ModelConfig, TrainingSet
from koopcli.models.edmd import EdmdConfig, bounded
from koopcli.models.linear_fit import fit_edmd
from koopcli.observables import state_lift
from koopcli.observables.polynomial import Polynomial, PolynomialConfig


class PolyConfig(EdmdConfig):
    """``train.<system>.poly``: the polynomial degree plus the EDMD settings."""

    degree: int = Field(3, ge=2, le=8, description="highest total degree of the monomials")


class Poly(Estimator):
    Config: ClassVar[type[ModelConfig]] = PolyConfig
    config: PolyConfig

    def fit(self, data: TrainingSet, context: FitContext) -> FitResult:
        dictionary = Polynomial(PolynomialConfig(degree=self.config.degree, min_degree=2))
        monomials = dictionary.fit(data.samples(), np.random.default_rng(context.seed))
        lift = state_lift(data.n_state, monomials)
        model = fit_edmd(lift, data, self.config.ridge)
        return FitResult(model=bounded(model, self.config.spectral_radius_max))
