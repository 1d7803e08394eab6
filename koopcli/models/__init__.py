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
Yardstick = Literal["lookup_initial", "lookup_state", "linear", "hold", "constant_velocity"]
"""What a yardstick family measures against, for the consumers that need a particular one:
``lookup_initial`` the nearest training drops by initial state (reads outcomes off real
drops), ``lookup_state`` the nearest training samples' futures, ``linear`` a linear model on
the state itself (DMD: what a lift must beat), ``hold`` the initial state held,
``constant_velocity`` the velocity held."""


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
    """A deep Koopman model: its lift is a trained encoder (torch, imported lazily)."""
    base_colour: str = "tab:green"
    """The family's colour in the report's figures (a variant shades its base's)."""
    refines: str | None = None
    """The model whose fitted artefact this one starts from (``<base>_ms``: list the base
    under ``multistep``; ``<base>_bl``: under ``bilinear.bases``)."""
    needs_inputs: bool = False
    """Only for entries with recorded inputs (``bilinear.entries``)."""
    refinable: bool = False
    """Fits a linear Koopman model with a lift: it has a multi-step (``<name>_ms``) and a
    bilinear (``<name>_bl``) variant, derived here from the family's entry."""
    variant: str | None = None
    """``"ms"`` or ``"bl"`` for a derived variant, ``None`` for a family."""
    yardstick: Yardstick | None = None
    """A yardstick family's kind (:data:`Yardstick`), one family per kind, looked up by
    :func:`yardstick`; ``None`` for a Koopman model and for the derived variants."""

    @property
    def estimator(self) -> type[Estimator]:
        """The estimator class (its module is imported on first use)."""
        return resolve(self.estimator_ref)  # type: ignore[no-any-return]

    @property
    def uses_torch(self) -> bool:
        """Fits with torch (a deep model, or a multi-step fit): its params carry ``device``."""
        return self.deep or self.variant == "ms"

    @property
    def colour(self) -> str:
        """The colour of the report's figures: the family's, or its base's shaded (darker for
        a multi-step fit, lighter for a bilinear form)."""
        if self.variant is None or self.refines not in MODELS:
            return self.base_colour
        from matplotlib.colors import to_hex, to_rgb  # the report's import, not the registry's

        rgb = to_rgb(MODELS[self.refines].colour)
        if self.variant == "ms":
            return to_hex(tuple(0.55 * c for c in rgb))
        return to_hex(tuple(c + 0.45 * (1.0 - c) for c in rgb))


_M = "koopcli.models."
_EDMD_RBF = _M + "edmd:EdmdRbf"

FAMILIES: dict[str, ModelSpec] = {
    "rbf": ModelSpec(_EDMD_RBF, "EDMD on k-means-placed Gaussian RBFs", uses_rbf=True,
                     base_colour="tab:blue", refinable=True),
    "rbf_large": ModelSpec(_EDMD_RBF, "EDMD-RBF at the best size found by the sweep",
                           uses_rbf=True, base_colour="tab:cyan", refinable=True),
    "rbf_uniform": ModelSpec(_EDMD_RBF, "EDMD on RBFs drawn uniformly in the data box "
                             "(placement baseline)", uses_rbf=True, base_colour="tab:gray",
                             refinable=True),
    "poly": ModelSpec(_M + "poly:Poly", "EDMD on monomials of the standardised state",
                      base_colour="tab:olive", refinable=True),
    "dkn": ModelSpec(_M + "dkn:Dkn", "Deep Koopman Network, eq. (4)", deep=True,
                     base_colour="tab:orange", refinable=True),
    "combined": ModelSpec(_M + "combined:Combined", "DKN with the fixed RBFs in the lift, "
                          "eq. (4) with gamma_RBF", uses_rbf=True, deep=True,
                          base_colour="tab:red", refinable=True),
    "dmd": ModelSpec(_M + "edmd:Dmd", "DMD with a constant: linear on [x, 1]", role="yardstick",
                     base_colour="tab:purple", refinable=True, yardstick="linear"),
    "knn": ModelSpec(_M + "knn:Knn", "mean of the k nearest training trajectories by initial "
                     "state", role="yardstick", base_colour="tab:brown",
                     yardstick="lookup_initial"),
    "freeze": ModelSpec(_M + "edmd:Freeze", "the initial state held: x_t = x_0",
                        role="yardstick", base_colour="black", yardstick="hold"),
    "knn_state": ModelSpec(_M + "knn_state:KnnState", "mean future of the k nearest training "
                           "samples, shifted to start at the state", role="yardstick",
                           base_colour="sienna", yardstick="lookup_state"),
    "cv": ModelSpec(_M + "constant_velocity:ConstantVelocity", "constant velocity: q += dt "
                    "qdot, qdot held", role="yardstick", base_colour="goldenrod",
                    yardstick="constant_velocity"),
}
"""The model families, each fitted from the data (or a yardstick)."""

VARIANTS: dict[str, tuple[str, str, bool]] = {
    "ms": (_M + "multistep:MultiStep", "refitted on multi-step rollouts in modal form (same "
           "lift)", False),
    "bl": (_M + "bilinear:Bilinear", "with a bilinear input term (same lift)", True),
}
"""Variant suffix -> (estimator, what it does to its base, needs recorded inputs)."""


def _variants(families: dict[str, ModelSpec]) -> dict[str, ModelSpec]:
    out = {}
    for base, spec in families.items():
        if not spec.refinable:
            continue
        for suffix, (ref, what, inputs) in VARIANTS.items():
            out[f"{base}_{suffix}"] = ModelSpec(
                ref, f"{base} {what}", role=spec.role, refines=base, needs_inputs=inputs,
                variant=suffix)
    return out


MODELS: dict[str, ModelSpec] = {**FAMILIES, **_variants(FAMILIES)}
"""Every model by name: the families and their derived variants."""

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


def variant_of(name: str) -> str | None:
    """``"ms"`` / ``"bl"`` when ``name`` is a derived variant, else None."""
    spec = MODELS.get(name)
    return None if spec is None else spec.variant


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


def yardstick(kind: Yardstick) -> str:
    """The name of the yardstick family of ``kind`` (``yardstick("hold") == "freeze"``): how
    a consumer names the reference it needs without naming a model."""
    names = [name for name, spec in MODELS.items() if spec.yardstick == kind]
    if len(names) != 1:
        raise KeyError(f"{len(names)} yardsticks of kind {kind!r} ({names}); the registry "
                       "needs one")
    return names[0]


def get_model(name: str) -> ModelSpec:
    """The model family registered as ``name``; the error lists the valid names."""
    try:
        return MODELS[name]
    except KeyError:
        raise KeyError(f"unknown model {name!r}; choose one of {sorted(MODELS)}") from None


__all__ = [
    "FAMILIES",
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
    "Yardstick",
    "bilinear_name",
    "get_model",
    "multistep_name",
    "variant_of",
    "yardstick",
]
