"""Combined DKN + RBF model (section IV): ``z = [x, 1, g_theta(x), RBF(x)]``.

The fixed RBFs (the model's set from ``cluster-rbf``, ``context.rbf``) are inputs of the
same linear layer ``K`` during training and targets of their own eq. (4) term (weight
``gamma_rbf``), so the learned observables learn to add what the RBFs lack. The RBF values
are constants of the data: no gradient reaches them. torch is imported inside
:meth:`Combined.fit` only.
"""

from __future__ import annotations

from typing import ClassVar

from pydantic import Field

from koopcli.models.base import Estimator, FitContext, FitResult, ModelConfig
from koopcli.models.deep.config import DeepKoopmanConfig
from koopcli.models.linear_fit import TrainingData


class CombinedConfig(DeepKoopmanConfig):
    """Hyperparameters of the combined model (``train.<system>.combined``); Table I."""

    gamma_rbf: float = Field(0.1, ge=0, description="weight of the RBF-observable error, eq. (4)")


class Combined(Estimator):
    """Learn ``g_theta`` and ``K`` with the fixed RBFs in the lift (eq. 4 with gamma_RBF)."""

    Config: ClassVar[type[ModelConfig]] = CombinedConfig
    config: CombinedConfig

    def fit(self, data: TrainingData, context: FitContext) -> FitResult:
        if context.rbf is None:
            raise ValueError("the combined model needs its RBF set from cluster-rbf")
        from koopcli.models.deep.fit import fit_deep_koopman

        return fit_deep_koopman(
            data, context, self.config, "combined", uses_rbf=True, gamma_rbf=self.config.gamma_rbf
        )
