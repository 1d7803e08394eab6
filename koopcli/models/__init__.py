"""Model families, looked up by name in ``MODELS``.

Each entry names its estimator, its role in the study (a Koopman model, or a yardstick
that tells the reader what "good" means), whether it lifts with an RBF set fitted by
``cluster-rbf`` (``data/<system>/rbf/<model>.zarr``, params ``cluster_rbf.<system>.<model>``)
and whether it trains with torch. A new family is one module and one line here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

from koopcli.registry import Registry, resolve

if TYPE_CHECKING:
    from koopcli.models.base import Estimator, FittedModel

Role = Literal["koopman", "yardstick"]


@dataclass(frozen=True)
class ModelSpec:
    """How to fit one model family and how the report presents it."""

    estimator_ref: str
    """Where the estimator class lives, ``"module:Class"``: imported by :attr:`estimator`,
    so the registry itself loads no model code (nor torch, nor scipy)."""
    description: str
    role: Role = "koopman"
    uses_rbf: bool = False
    """Lifts with its own RBF set from cluster-rbf (list it under ``rbf_models``)."""
    deep: bool = False
    """Trains with torch: its params carry ``device``; imported lazily."""
    colour: str = "tab:green"
    refines: str | None = None
    """The model whose fitted artefact this one starts from (``<base>_ms``: list the base
    under ``multistep``; ``<base>_bl``: under ``bilinear.bases``)."""
    needs_inputs: bool = False
    """Only for entries with recorded inputs (``bilinear.entries``)."""

    @property
    def estimator(self) -> type[Estimator]:
        """The estimator class (its module is imported on first use)."""
        return resolve(self.estimator_ref)  # type: ignore[no-any-return]


_M = "koopcli.models."
_EDMD_RBF = _M + "edmd:EdmdRbf"
_MS = _M + "multistep:MultiStep"
_BL = _M + "bilinear:Bilinear"

MODELS: dict[str, ModelSpec] = {
    "rbf": ModelSpec(_EDMD_RBF, "EDMD on k-means-placed Gaussian RBFs", uses_rbf=True,
                     colour="tab:blue"),
    "rbf_large": ModelSpec(_EDMD_RBF, "EDMD-RBF at the best size found by the sweep",
                           uses_rbf=True, colour="tab:cyan"),
    "rbf_uniform": ModelSpec(_EDMD_RBF, "EDMD on RBFs drawn uniformly in the data box "
                             "(placement baseline)", uses_rbf=True, colour="tab:gray"),
    "rbf_ms": ModelSpec(_MS, "rbf refined on multi-step rollouts (same lift)",
                        colour="navy", refines="rbf"),
    "rbf_large_ms": ModelSpec(_MS, "rbf_large refined on multi-step rollouts",
                              colour="teal", refines="rbf_large"),
    "rbf_uniform_ms": ModelSpec(_MS, "rbf_uniform refined on multi-step rollouts",
                                colour="dimgray", refines="rbf_uniform"),
    "poly_ms": ModelSpec(_MS, "poly refined on multi-step rollouts (same monomials)",
                         colour="darkolivegreen", refines="poly"),
    "dmd_ms": ModelSpec(_MS, "DMD on [x, 1] refined on multi-step rollouts",
                        role="yardstick", colour="indigo", refines="dmd"),
    "rbf_bl": ModelSpec(_BL, "rbf with a bilinear input term (same lift)",
                        colour="royalblue", refines="rbf", needs_inputs=True),
    "rbf_large_bl": ModelSpec(_BL, "rbf_large with a bilinear input term",
                              colour="darkcyan", refines="rbf_large", needs_inputs=True),
    "rbf_uniform_bl": ModelSpec(_BL, "rbf_uniform with a bilinear input term",
                                colour="slategray", refines="rbf_uniform", needs_inputs=True),
    "poly_bl": ModelSpec(_BL, "poly with a bilinear input term (same monomials)",
                         colour="yellowgreen", refines="poly", needs_inputs=True),
    "dkn_bl": ModelSpec(_BL, "dkn's learned lift, K and B with a bilinear input term",
                        colour="darkorange", refines="dkn", needs_inputs=True),
    "combined_bl": ModelSpec(_BL, "combined's lift, K and B with a bilinear input term",
                             colour="firebrick", refines="combined", needs_inputs=True),
    "dmd_bl": ModelSpec(_BL, "DMD on [x, 1] with a bilinear input term",
                        role="yardstick", colour="plum", refines="dmd", needs_inputs=True),
    "poly": ModelSpec(_M + "poly:Poly", "EDMD on monomials of the standardised state",
                      colour="tab:olive"),
    "dkn": ModelSpec(_M + "dkn:Dkn", "Deep Koopman Network, eq. (4)", deep=True,
                     colour="tab:orange"),
    "combined": ModelSpec(_M + "combined:Combined", "DKN with the fixed RBFs in the lift, "
                          "eq. (4) with gamma_RBF", uses_rbf=True, deep=True, colour="tab:red"),
    "dmd": ModelSpec(_M + "edmd:Dmd", "DMD with a constant: linear on [x, 1]", role="yardstick",
                     colour="tab:purple"),
    "knn": ModelSpec(_M + "knn:Knn", "mean of the k nearest training trajectories by initial "
                     "state", role="yardstick", colour="tab:brown"),
    "freeze": ModelSpec(_M + "edmd:Freeze", "the initial state held: x_t = x_0",
                        role="yardstick", colour="black"),
    "knn_state": ModelSpec(_M + "knn_state:KnnState", "mean future of the k nearest training "
                           "samples, shifted to start at the state", role="yardstick",
                           colour="sienna"),
    "cv": ModelSpec(_M + "constant_velocity:ConstantVelocity", "constant velocity: q += dt "
                    "qdot, qdot held", role="yardstick", colour="goldenrod"),
}

FITTED: Registry[type[FittedModel]] = Registry({
    "linear": _M + "base:LinearKoopman",
    "bilinear": _M + "bilinear:BilinearKoopman",
    "knn": _M + "knn:NearestTrajectories",
    "knn_state": _M + "knn_state:NearestSamples",
    "cv": _M + "constant_velocity:ConstantVelocityModel",
})
"""Fitted-model types by the ``kind`` stored with their arrays."""


def multistep_name(base: str) -> str:
    """The registry name of the multi-step refinement of ``base``."""
    return f"{base}_ms"


def bilinear_name(base: str) -> str:
    """The registry name of ``base`` with a bilinear input term."""
    return f"{base}_bl"


_BASE = ("Estimator", "FitContext", "FitResult", "FittedModel", "LinearKoopman", "ModelConfig",
         "TrainingSet")


def __getattr__(name: str) -> Any:
    # the shared types, imported on first use so that ``MODELS`` alone stays light
    if name in _BASE:
        from koopcli.models import base

        return getattr(base, name)
    if name == "BilinearKoopman":
        from koopcli.models.bilinear import BilinearKoopman

        return BilinearKoopman
    raise AttributeError(f"module 'koopcli.models' has no attribute {name!r}")


def get_model(name: str) -> ModelSpec:
    """The model family registered as ``name``; the error lists the valid names."""
    try:
        return MODELS[name]
    except KeyError:
        raise KeyError(f"unknown model {name!r}; choose one of {sorted(MODELS)}") from None


__all__ = [
    "FITTED",
    "BilinearKoopman",
    "MODELS",
    "Estimator",
    "FitContext",
    "FitResult",
    "FittedModel",
    "LinearKoopman",
    "ModelConfig",
    "ModelSpec",
    "TrainingSet",
    "bilinear_name",
    "get_model",
    "multistep_name",
]
