"""Deep Koopman network (DKN): ``z = [x, 1, g_theta(x)]``, ``K`` a learned linear layer.

The encoder MLP ``g_theta`` and the bias-free ``K`` are trained together on the
multi-step loss of eq. (4) (``models.deep.fit``); the states are the first observables, so
``C = [I 0]``. torch is imported inside :meth:`Dkn.fit` only: the fitted model is a
:class:`~koopcli.models.base.LinearKoopman` whose encoder lift is numpy.
"""

from __future__ import annotations

from typing import ClassVar

from pydantic import Field

from koopcli.models.base import Estimator, FitContext, FitResult, ModelConfig
from koopcli.models.deep.config import DeepKoopmanConfig
from koopcli.models.linear_fit import TrainingData


class DknConfig(DeepKoopmanConfig):
    """Hyperparameters of the DKN (``train.<system>.dkn``); defaults from Table I."""

    replicates: int = Field(
        1, ge=1, description="independently seeded fits (initialisation and window draws)"
    )


class Dkn(Estimator):
    """Learn ``g_theta`` and ``K`` on windows of the training trajectories (eq. 4)."""

    Config: ClassVar[type[ModelConfig]] = DknConfig
    config: DknConfig

    def fit(self, data: TrainingData, context: FitContext) -> FitResult:
        from koopcli.models.deep.fit import fit_deep_koopman

        return fit_deep_koopman(data, context, self.config, "dkn", uses_rbf=False)
