"""Combined DKN + RBF model (section IV): ``z = [x, g_theta(x), RBF(x)]``.

The fixed k-means RBFs (``context.rbf``) are inputs of the same linear layer ``K`` during
training and targets of their own eq. (4) term (weight ``gamma_rbf``), so the learned
observables learn to add what the RBFs lack. The RBF values are constants of the
data: no gradient reaches them. torch is imported inside :meth:`Combined.fit` only.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import Field

from koopcli.models.base import Estimator, FitContext, FitResult, ModelConfig
from koopcli.models.deep_config import DeepKoopmanConfig
from koopcli.models.deep_net import DeepKoopmanModel


class CombinedConfig(DeepKoopmanConfig):
    """Hyperparameters of the combined model (``train.<system>.combined``); Table I."""

    gamma_rbf: float = Field(0.1, ge=0, description="weight of the RBF-observable error, eq. (4)")


class CombinedModel(DeepKoopmanModel):
    """Fitted combined model: the DKN arrays plus the RBF centres, scaling and ``eps``."""

    family: ClassVar[str] = "combined"
    uses_rbf: ClassVar[bool] = True


class Combined(Estimator):
    """Learn ``g_theta`` and ``K`` with the fixed RBFs in the lift (eq. 4 with gamma_RBF)."""

    Config: ClassVar[type[ModelConfig]] = CombinedConfig
    needs_rbf: ClassVar[bool] = True
    config: CombinedConfig

    def fit(self, trajectories: np.ndarray, context: FitContext) -> FitResult:
        if context.rbf is None:
            raise ValueError("the combined model needs the RBF centres from cluster-rbf")
        from koopcli.models.deep_train import fit_deep_koopman

        return fit_deep_koopman(
            trajectories, context, self.config, CombinedModel, gamma_rbf=self.config.gamma_rbf
        )
