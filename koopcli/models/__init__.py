"""Koopman model families, looked up by name in ``MODELS``.

Each entry says which estimator fits it, which fitted class reads it back, and which
centre set from ``cluster-rbf`` (if any) it lifts with.
"""

from __future__ import annotations

from dataclasses import dataclass

from koopcli.models.base import Estimator, FitContext, FitResult, KoopmanModel, ModelConfig
from koopcli.models.combined import Combined, CombinedModel
from koopcli.models.dkn import Dkn, DknModel
from koopcli.models.edmd import EdmdRbf, EdmdRbfModel

RbfSet = str
"""``"kmeans"`` (the EDMD set), ``"combined"`` (the smaller combined-model set), ``"uniform"``."""


@dataclass(frozen=True)
class ModelSpec:
    """How to fit and read one model family."""

    estimator: type[Estimator]
    fitted: type[KoopmanModel]
    rbf_set: RbfSet | None
    description: str
    uses_torch: bool = False


MODELS: dict[str, ModelSpec] = {
    "rbf": ModelSpec(EdmdRbf, EdmdRbfModel, "kmeans", "EDMD on k-means-placed Gaussian RBFs"),
    "rbf_uniform": ModelSpec(
        EdmdRbf, EdmdRbfModel, "uniform", "EDMD on RBFs drawn uniformly in the data box"
    ),
    "dkn": ModelSpec(Dkn, DknModel, None, "Deep Koopman Network, eq. (4)", uses_torch=True),
    "combined": ModelSpec(
        Combined,
        CombinedModel,
        "combined",
        "DKN with the fixed k-means RBFs in the lift, eq. (4) with gamma_RBF",
        uses_torch=True,
    ),
}


def get_model(name: str) -> ModelSpec:
    """The model family registered as ``name``; the error lists the valid names."""
    try:
        return MODELS[name]
    except KeyError:
        raise KeyError(f"unknown model {name!r}; choose one of {sorted(MODELS)}") from None


__all__ = [
    "MODELS",
    "Estimator",
    "FitContext",
    "FitResult",
    "KoopmanModel",
    "ModelConfig",
    "ModelSpec",
    "get_model",
]
