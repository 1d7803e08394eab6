"""params.yaml, validated once at the edge.

One section per stage, each keyed by system (and, for ``train``, by model), plus a
shared ``seed``. The per-system and per-model blocks are the ``Config`` classes that the
system and model modules define, so registering a new system or model adds its block
here without editing this file. Every model forbids unknown keys, so a typo is an error.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model, model_validator

from koopcli.errors import ParamsError
from koopcli.models import MODELS
from koopcli.systems import SYSTEMS

STRICT = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class _Strict(BaseModel):
    model_config = STRICT


class ClusterRbfConfig(_Strict):
    """``cluster_rbf.<system>``: k-means RBF centres and their dilation."""

    n_centers: int = Field(225, gt=0, description="centres of the EDMD-RBF model (paper: 225)")
    n_centers_combined: int = Field(
        50, gt=0, description="centres of the combined DKN+RBF model (Table I: 50)"
    )
    eps: float | Literal["nearest", "median"] = Field(
        "nearest",
        description="RBF dilation in standardised units, or a data-driven rule: 'nearest' = "
        "mean squared nearest-centre distance, 'median' = median squared pair distance",
    )
    eps_combined: float | Literal["nearest", "median"] = Field(
        "nearest", description="dilation of the combined model's RBFs (number or rule)"
    )
    kmeans_n_init: int = Field(4, gt=0, description="k-means restarts")
    max_samples: int = Field(
        50_000, gt=0, description="training states subsampled for k-means (speed)"
    )

    @model_validator(mode="after")
    def _positive_eps(self) -> ClusterRbfConfig:
        for name in ("eps", "eps_combined"):
            value = getattr(self, name)
            if isinstance(value, float) and value <= 0:
                raise ValueError(f"{name}={value} must be > 0")
        return self


class EvaluateConfig(_Strict):
    """``evaluate``: multi-step prediction error on the validation trajectories."""

    confidence: float = Field(0.95, gt=0, lt=1, description="two-sided confidence level")
    horizons: tuple[int, ...] = Field(
        (10, 50, 100, 300), description="model steps h for the RMSE over steps 1..h"
    )
    timing_repeats: int = Field(3, gt=0, description="repeats when timing the rollout")

    @model_validator(mode="after")
    def _positive_horizons(self) -> EvaluateConfig:
        if not self.horizons or min(self.horizons) < 1:
            raise ValueError(f"horizons={list(self.horizons)} must be positive step counts")
        return self


class ReportConfig(_Strict):
    """``report``: what the study report draws."""

    n_examples: int = Field(3, gt=0, description="validation trajectories drawn per figure")


def _section_per_system(
    name: str, config_of: dict[str, type[BaseModel]], doc: str
) -> type[BaseModel]:
    fields: dict[str, Any] = {key: (cfg | None, None) for key, cfg in config_of.items()}
    model = create_model(name, __config__=STRICT, **fields)
    model.__doc__ = doc
    return model


def _train_system_section() -> type[BaseModel]:
    fields: dict[str, Any] = {
        "stride": (
            int,
            Field(1, ge=1, description="model step in simulation samples, shared by its models"),
        )
    }
    for key, spec in MODELS.items():
        fields[key] = (spec.estimator.Config, spec.estimator.Config())
    return create_model("TrainSystemParams", __config__=STRICT, **fields)


SimulateParams = _section_per_system(
    "SimulateParams",
    {key: cls.Config for key, cls in SYSTEMS.items()},
    "``simulate.<system>``: physics, initial-condition box and sampling.",
)
ClusterRbfParams = _section_per_system(
    "ClusterRbfParams",
    {key: ClusterRbfConfig for key in SYSTEMS},
    "``cluster_rbf.<system>``.",
)
TrainSystemParams = _train_system_section()


def _train_section() -> type[BaseModel]:
    fields: dict[str, Any] = {
        "device": (
            Literal["auto", "cpu", "cuda"],
            Field("auto", description="torch device for deep models; auto = cuda if available"),
        )
    }
    fields.update({key: (TrainSystemParams | None, None) for key in SYSTEMS})
    model = create_model("TrainParams", __config__=STRICT, **fields)
    model.__doc__ = "``train``: torch device plus one block per system."
    return model


TrainParams = _train_section()


class Params(_Strict):
    """The whole of params.yaml."""

    seed: int = Field(0, ge=0, description="root seed; each stage derives its own stream")
    systems: tuple[str, ...] = Field(("block",), description="systems the study runs")
    models: tuple[str, ...] = Field(("rbf",), description="model families the study trains")
    simulate: SimulateParams  # type: ignore[valid-type]
    cluster_rbf: ClusterRbfParams  # type: ignore[valid-type]
    train: TrainParams  # type: ignore[valid-type]
    evaluate: EvaluateConfig = Field(default_factory=EvaluateConfig)
    report: ReportConfig = Field(default_factory=ReportConfig)

    @model_validator(mode="after")
    def _sections_cover_study(self) -> Params:
        for key in self.systems:
            if key not in SYSTEMS:
                raise ValueError(f"systems: unknown system {key!r}; choose from {sorted(SYSTEMS)}")
        for key in self.models:
            if key not in MODELS:
                raise ValueError(f"models: unknown model {key!r}; choose from {sorted(MODELS)}")
        for key in self.systems:
            for section in ("simulate", "cluster_rbf"):
                if getattr(getattr(self, section), key) is None:
                    raise ValueError(f"{section}.{key}: missing (system {key!r} is in `systems`)")
            if getattr(self.train, key) is None:
                raise ValueError(f"train.{key}: missing (system {key!r} is in `systems`)")
        return self

    # Typed accessors, so stages never walk the raw structure.
    def simulation(self, system: str) -> Any:
        return _require(self.simulate, system, "simulate")

    def clustering(self, system: str) -> ClusterRbfConfig:
        return _require(self.cluster_rbf, system, "cluster_rbf")

    def training(self, system: str) -> Any:
        return _require(self.train, system, "train")

    def model_config_for(self, system: str, model: str) -> Any:
        return getattr(self.training(system), model)


def _require(section: BaseModel, system: str, where: str) -> Any:
    if system not in SYSTEMS:
        raise ParamsError(f"unknown system {system!r}; choose one of {sorted(SYSTEMS)}")
    value = getattr(section, system, None)
    if value is None:
        raise ParamsError(f"params.yaml: {where}.{system}: missing; add a block for {system!r}")
    return value


def _describe_input(value: Any) -> str:
    if isinstance(value, dict | list) or value is None:
        return ""
    return f" (got {value!r})"


def format_validation_error(source: str, error: ValidationError) -> str:
    """One line per bad field: ``<source>: a.b.c: message (got value)``."""
    lines = []
    for item in error.errors():
        loc = [str(part) for part in item["loc"]]
        where = ".".join(loc) if loc else "(top level)"
        message = item["msg"].removeprefix("Value error, ")
        lines.append(f"{source}: {where}: {message}{_describe_input(item.get('input'))}")
    return "\n".join(lines)


def parse_params(raw: Any, source: str = "params.yaml") -> Params:
    """Validate an already-loaded YAML document."""
    if not isinstance(raw, dict):
        raise ParamsError(f"{source}: expected a mapping of sections at the top level")
    try:
        return Params.model_validate(raw)
    except ValidationError as exc:
        raise ParamsError(format_validation_error(source, exc)) from None


def load_params(path: str | Path = "params.yaml") -> Params:
    """Read and validate params.yaml; ``ParamsError`` names the file and each bad field."""
    p = Path(path)
    if not p.is_file():
        raise ParamsError(f"{p}: params file not found")
    try:
        raw = yaml.safe_load(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise ParamsError(f"{p}: cannot be read ({exc})") from None
    except yaml.YAMLError as exc:
        raise ParamsError(f"{p}: not valid YAML: {exc}".replace("\n", " ")) from None
    return parse_params(raw, str(p))


def fingerprint(*parts: Any) -> str:
    """Short stable hash of JSON-plain parts (params blocks, upstream fingerprints)."""
    blob = json.dumps(parts, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def dump(model: BaseModel) -> dict[str, Any]:
    """Plain-JSON form of a params block, for artefact attributes."""
    return model.model_dump(mode="json")
