"""Deep Koopman network (DKN): ``z = [x, g_theta(x)]``, ``K`` a learned linear layer.

The encoder MLP ``g_theta`` and the bias-free ``K`` are trained together on the
multi-step loss of eq. (4) (``deep_train``); the states are the first observables, so
``C = [I 0]``. torch is imported inside :meth:`Dkn.fit` only: the fitted
:class:`DknModel` is numpy arrays and lifts with a numpy forward pass.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from koopcli.models.base import Estimator, FitContext, FitResult, ModelConfig
from koopcli.models.deep_config import DeepKoopmanConfig
from koopcli.models.deep_net import DeepKoopmanModel


class DknConfig(DeepKoopmanConfig):
    """Hyperparameters of the DKN (``train.<system>.dkn``); defaults from Table I."""


class DknModel(DeepKoopmanModel):
    """Fitted DKN: ``K``, ``C``, encoder weights/biases and the state normalisation."""

    family: ClassVar[str] = "dkn"
    uses_rbf: ClassVar[bool] = False


class Dkn(Estimator):
    """Learn ``g_theta`` and ``K`` on windows of the training trajectories (eq. 4)."""

    Config: ClassVar[type[ModelConfig]] = DknConfig
    needs_rbf: ClassVar[bool] = False
    config: DknConfig

    def fit(self, trajectories: np.ndarray, context: FitContext) -> FitResult:
        from koopcli.models.deep_train import fit_deep_koopman

        return fit_deep_koopman(trajectories, context, self.config, DknModel)
