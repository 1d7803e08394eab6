"""params.yaml, validated once at the edge.

Top level: ``seed``, the study's entries ``systems`` (entry name -> system module, so one
module can appear as several variants, e.g. ``peg`` and ``peg_wide``), the model lists
``models`` (no RBF set) and ``rbf_models`` (each lifts with its own RBF set), and one
section per stage. ``simulate.<entry>`` is validated by the entry's system ``Config``,
``cluster_rbf.<entry>.<model>`` by the RBF dictionary's, ``train.<entry>.<model>`` by the
model's estimator ``Config``: registering a system or model adds its block here without
editing this file. Every block forbids unknown keys, so a typo is an error.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from koopcli.control.config import (
    CONTROL_TASKS,
    AnyControlConfig,
    ControlConfig,
    PegControlConfig,
)
from koopcli.errors import ParamsError
from koopcli.models import MODELS, bilinear_name, multistep_name
from koopcli.observables.rbf import RbfConfig
from koopcli.systems import MODULES, SYSTEMS

STRICT = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class _Strict(BaseModel):
    model_config = STRICT


class MeasuredConfig(_Strict):
    """``evaluate.measured``: prediction h steps ahead from measured states (as an MPC uses
    a model); the starts are drawn from the stream ``(seed, "evaluate", entry, "starts")``."""

    starts_per_drop: int = Field(8, ge=1, description="start states drawn per validation drop")
    horizons: tuple[int, ...] = Field(
        (10, 20, 50), description="model steps h for the RMSE over steps 1..h after a start"
    )

    @model_validator(mode="after")
    def _increasing_horizons(self) -> MeasuredConfig:
        h = list(self.horizons)
        if not h or min(h) < 1 or any(b <= a for a, b in zip(h, h[1:], strict=False)):
            raise ValueError(f"horizons={h} must be increasing positive step counts")
        return self


class EvaluateConfig(_Strict):
    """``evaluate``: multi-step prediction error on the validation trajectories."""

    confidence: float = Field(0.95, gt=0, lt=1, description="two-sided confidence level")
    horizons: tuple[int, ...] = Field(
        (10, 50, 100, 300), description="model steps h for the RMSE over steps 1..h"
    )
    n_boot: int = Field(2000, ge=100, description="bootstrap resamples of the drops")
    measured: MeasuredConfig = Field(default_factory=MeasuredConfig)

    @model_validator(mode="after")
    def _positive_horizons(self) -> EvaluateConfig:
        if not self.horizons or min(self.horizons) < 1:
            raise ValueError(f"horizons={list(self.horizons)} must be positive step counts")
        return self


class ReportConfig(_Strict):
    """``report``: what the study report draws."""

    n_examples: int = Field(3, gt=0, description="validation trajectories drawn per figure")


class BilinearStudy(_Strict):
    """``bilinear``: which entries carry bilinear models and of which bases."""

    entries: tuple[str, ...] = Field(
        (), description="entries with recorded inputs whose models gain <base>_bl")
    bases: tuple[str, ...] = Field(
        (), description="models given a bilinear input term: each adds <base>_bl "
        "(train.<entry>.<base>_bl), fitted on <base>'s lift from its artefact")


class TopLevel(_Strict):
    """The shape of params.yaml; the per-entry blocks are checked by :func:`parse_params`."""

    seed: int = Field(0, ge=0, description="root seed; each stage derives its own stream")
    systems: dict[str, str] = Field(description="study entry -> system module")
    models: tuple[str, ...] = Field((), description="models that lift without an RBF set")
    rbf_models: tuple[str, ...] = Field(
        (), description="models that lift with their own RBF set (cluster_rbf.<entry>.<model>)"
    )
    multistep: tuple[str, ...] = Field(
        (), description="models whose fit is refined on multi-step rollouts: each adds "
        "<model>_ms (train.<entry>.<model>_ms), trained from <model>'s artefact"
    )
    bilinear: BilinearStudy = Field(default_factory=BilinearStudy)
    simulate: dict[str, dict[str, Any]]
    cluster_rbf: dict[str, dict[str, dict[str, Any]]] = Field(default_factory=dict)
    train: dict[str, dict[str, Any]]
    evaluate: EvaluateConfig = Field(default_factory=EvaluateConfig)
    report: ReportConfig = Field(default_factory=ReportConfig)
    control: dict[str, AnyControlConfig] = Field(
        default_factory=dict,
        description="closed-loop control stage per entry whose system takes an input "
        "(its ``task`` picks the block's tracking or the peg's insertion)",
    )


    def study_models(self) -> tuple[str, ...]:
        """Every model of the study: ``models``, ``rbf_models``, then ``<base>_ms`` for
        each base in ``multistep``."""
        return (*self.models, *self.rbf_models, *(multistep_name(b) for b in self.multistep))

    def entry_models(self, entry: str) -> tuple[str, ...]:
        """The models of ``entry``: :meth:`study_models`, then ``<base>_bl`` for each base
        in ``bilinear.bases`` when the entry is in ``bilinear.entries``."""
        extra = (tuple(bilinear_name(b) for b in self.bilinear.bases)
                 if entry in self.bilinear.entries else ())
        return (*self.study_models(), *extra)


@dataclass(frozen=True)
class Params:
    """Validated params: the top level plus each entry's typed blocks."""

    top: TopLevel
    simulate: dict[str, Any]
    rbf_sets: dict[str, dict[str, RbfConfig]]
    train: dict[str, dict[str, Any]]
    strides: dict[str, int]

    @property
    def seed(self) -> int:
        return self.top.seed

    @property
    def systems(self) -> dict[str, str]:
        return self.top.systems

    @property
    def all_models(self) -> tuple[str, ...]:
        """The models of every entry (an entry adds its own: :meth:`models_of`)."""
        return self.top.study_models()

    def models_of(self, entry: str) -> tuple[str, ...]:
        """The models trained and evaluated on ``entry``, in the study's order."""
        return self.top.entry_models(entry)

    @property
    def evaluate(self) -> EvaluateConfig:
        return self.top.evaluate

    @property
    def report(self) -> ReportConfig:
        return self.top.report

    def module(self, entry: str) -> str:
        return self.top.systems[_entry(self, entry)]

    def simulation(self, entry: str) -> Any:
        return self.simulate[_entry(self, entry)]

    def rbf_set(self, entry: str, model: str) -> RbfConfig:
        sets = self.rbf_sets[_entry(self, entry)]
        if model not in sets:
            raise ParamsError(
                f"cluster_rbf.{entry}.{model}: missing; {model!r} has no RBF set "
                f"(is it in rbf_models?)"
            )
        return sets[model]

    def model_config_for(self, entry: str, model: str) -> Any:
        configs = self.train[_entry(self, entry)]
        if model not in configs:
            raise ParamsError(f"train.{entry}.{model}: missing; {model!r} is not in the study")
        return configs[model]

    def stride(self, entry: str) -> int:
        return self.strides[_entry(self, entry)]

    def control(self, entry: str) -> ControlConfig | PegControlConfig:
        if _entry(self, entry) not in self.top.control:
            raise ParamsError(f"control.{entry}: missing; add `control: {{{entry}: {{}}}}` "
                              "to the params file to take the defaults")
        return self.top.control[entry]

    def dump(self) -> dict[str, Any]:
        return self.top.model_dump(mode="json")

    def resolved(self) -> dict[str, Any]:
        """Every key a stage reads, with the code default where params.yaml is silent."""
        top = self.dump()
        return {
            "seed": top["seed"],
            "systems": top["systems"],
            "models": top["models"],
            "rbf_models": top["rbf_models"],
            "multistep": top["multistep"],
            "bilinear": top["bilinear"],
            "simulate": {e: dump(c) for e, c in self.simulate.items()},
            "cluster_rbf": {e: {m: dump(c) for m, c in sets.items()}
                            for e, sets in self.rbf_sets.items()},
            "train": {e: {"stride": self.strides[e], **{m: dump(c) for m, c in models.items()}}
                      for e, models in self.train.items()},
            "evaluate": top["evaluate"],
            "report": top["report"],
            "control": {e: dump(c) for e, c in self.top.control.items()},
        }


def _entry(params: Params, entry: str) -> str:
    if entry not in params.top.systems:
        raise ParamsError(
            f"--system: {entry!r} is not a study entry; choose one of {sorted(params.systems)}"
        )
    return entry


def _describe_input(value: Any) -> str:
    if isinstance(value, dict | list) or value is None:
        return ""
    return f" (got {value!r})"


def _lines(source: str, prefix: str, error: ValidationError) -> list[str]:
    lines = []
    for item in error.errors():
        loc = [prefix, *(str(part) for part in item["loc"])] if prefix else [
            str(part) for part in item["loc"]
        ]
        if loc[:1] == ["control"] and len(loc) > 3 and loc[2] in CONTROL_TASKS.values():
            del loc[2]  # the tag pydantic's tagged union adds: control.<entry>.<task>.key
        where = ".".join(p for p in loc if p) or "(top level)"
        message = item["msg"].removeprefix("Value error, ")
        lines.append(f"{source}: {where}: {message}{_describe_input(item.get('input'))}")
    return lines


def format_validation_error(source: str, error: ValidationError) -> str:
    """One line per bad field: ``<source>: a.b.c: message (got value)``."""
    return "\n".join(_lines(source, "", error))


def _check_lists(top: TopLevel) -> list[str]:
    errors = []
    for entry, module in top.systems.items():
        if module not in MODULES:
            errors.append(f"systems.{entry}: unknown system {module!r}; choose from "
                          f"{sorted(MODULES)}")
    seen: set[str] = set()
    for field, wants_rbf in (("models", False), ("rbf_models", True)):
        for name in getattr(top, field):
            if name not in MODELS:
                errors.append(f"{field}: unknown model {name!r}; choose from {sorted(MODELS)}")
                continue
            if name in seen:
                errors.append(f"{field}: {name!r} is listed twice")
            seen.add(name)
            if MODELS[name].uses_rbf != wants_rbf:
                other = "rbf_models" if MODELS[name].uses_rbf else "models"
                errors.append(
                    f"{field}: {name!r} {'lifts' if MODELS[name].uses_rbf else 'does not lift'} "
                    f"with an RBF set; list it under {other}"
                )
            if MODELS[name].refines is not None:
                errors.append(f"{field}: {name!r} refines {MODELS[name].refines!r}; list "
                              f"{MODELS[name].refines!r} under multistep instead")
    for base in top.multistep:
        name = multistep_name(base)
        if name not in MODELS or MODELS[name].refines != base:
            refinable = sorted(s.refines for k, s in MODELS.items()
                               if s.refines and k == multistep_name(s.refines))
            errors.append(f"multistep: {base!r} has no multi-step refinement; choose from "
                          f"{refinable}")
        elif base not in seen:
            errors.append(f"multistep: {base!r} is not in models or rbf_models (its "
                          f"one-step fit is where {name!r} starts)")
        elif name in seen:
            errors.append(f"multistep: {base!r} is listed twice")
        seen.add(name)
    for base in top.bilinear.bases:
        name = bilinear_name(base)
        if name not in MODELS or MODELS[name].refines != base:
            able = sorted(s.refines for k, s in MODELS.items()
                          if s.refines and k == bilinear_name(s.refines))
            errors.append(f"bilinear.bases: {base!r} has no bilinear form; choose from {able}")
        elif base not in seen:
            errors.append(f"bilinear.bases: {base!r} is not in models or rbf_models (its "
                          f"fit gives {name!r} its lift)")
        elif name in seen:
            errors.append(f"bilinear.bases: {base!r} is listed twice")
        seen.add(name)
    for entry in top.bilinear.entries:  # inputs are checked where they are read (train)
        if entry not in top.systems:
            errors.append(f"bilinear.entries: {entry!r} is not in systems")
    return errors


def _check_inputs(source: str, entry: str, module: str, config: Any, stride: int
                  ) -> list[str]:
    """``simulate.<entry>.excitation`` fits the system's inputs, and each model step holds
    one input."""
    exc = getattr(config, "excitation", None)
    if exc is None or module not in SYSTEMS:
        return []
    # a scene's inputs are its params' (mujoco: the actuators), else the system's
    names = getattr(config, "input_names", SYSTEMS[module].input_names)
    if not names:
        return [f"{source}: simulate.{entry}.excitation: system {module!r} takes no input; "
                "remove it"]
    errors = []
    if len(exc.u_max) != len(names):
        errors.append(f"{source}: simulate.{entry}.excitation.u_max: needs one bound per "
                      f"input ({', '.join(names)}), got {len(exc.u_max)}")
    if exc.step_multiple % stride:
        errors.append(f"{source}: simulate.{entry}.excitation.step_multiple: "
                      f"{exc.step_multiple} is not a multiple of train.{entry}.stride="
                      f"{stride}; each model step must hold one input")
    return errors


def parse_params(raw: Any, source: str = "params.yaml") -> Params:
    """Validate an already-loaded YAML document; ``ParamsError`` lists every bad field."""
    if not isinstance(raw, dict):
        raise ParamsError(f"{source}: expected a mapping of sections at the top level")
    try:
        top = TopLevel.model_validate(raw)
    except ValidationError as exc:
        raise ParamsError(format_validation_error(source, exc)) from None
    errors = [f"{source}: {e}" for e in _check_lists(top)]
    if errors:
        raise ParamsError("\n".join(errors))
    simulate: dict[str, Any] = {}
    rbf_sets: dict[str, dict[str, RbfConfig]] = {}
    train: dict[str, dict[str, Any]] = {}
    strides: dict[str, int] = {}
    for entry, module in top.systems.items():
        block = top.simulate.get(entry)
        if block is None:
            errors.append(f"{source}: simulate.{entry}: missing (entry {entry!r} is in systems)")
        else:
            try:
                simulate[entry] = MODULES[module].Config.model_validate(block)
            except ValidationError as exc:
                errors += _lines(source, f"simulate.{entry}", exc)
        sets = top.cluster_rbf.get(entry, {})
        rbf_sets[entry] = {}
        for model in top.rbf_models:
            if model not in sets:
                errors.append(f"{source}: cluster_rbf.{entry}.{model}: missing (model "
                              f"{model!r} is in rbf_models)")
                continue
            try:
                rbf_sets[entry][model] = RbfConfig.model_validate(sets[model])
            except ValidationError as exc:
                errors += _lines(source, f"cluster_rbf.{entry}.{model}", exc)
        for model in sets:
            if model not in top.rbf_models:
                errors.append(f"{source}: cluster_rbf.{entry}.{model}: {model!r} is not in "
                              f"rbf_models")
        section = dict(top.train.get(entry) or {})
        if entry not in top.train:
            errors.append(f"{source}: train.{entry}: missing (entry {entry!r} is in systems)")
        stride = section.pop("stride", 1)
        if not isinstance(stride, int) or isinstance(stride, bool) or stride < 1:
            errors.append(f"{source}: train.{entry}.stride: must be an integer >= 1"
                          f"{_describe_input(stride)}")
            stride = 1
        strides[entry] = stride
        errors += _check_inputs(source, entry, module, simulate.get(entry), stride)
        train[entry] = {}
        for model in top.entry_models(entry):
            if model not in section:
                errors.append(f"{source}: train.{entry}.{model}: missing (model {model!r} is in "
                              f"the study; an empty block {{}} takes the defaults)")
                continue
            try:
                train[entry][model] = MODELS[model].estimator.Config.model_validate(
                    section.pop(model) or {}
                )
            except ValidationError as exc:
                errors += _lines(source, f"train.{entry}.{model}", exc)
        for key in section:
            errors.append(f"{source}: train.{entry}.{key}: not a model of the study for this "
                          f"entry ({', '.join(top.entry_models(entry))}) nor 'stride'")
    for entry in top.control:
        module = top.systems.get(entry)
        if module is None:
            errors.append(f"{source}: control.{entry}: {entry!r} is not in systems")
        elif CONTROL_TASKS.get(module) != top.control[entry].task:
            errors.append(f"{source}: control.{entry}: task {top.control[entry].task!r} does "
                          f"not run on system {module!r}; set control.{entry}.task to "
                          f"{CONTROL_TASKS.get(module)!r}" if module in CONTROL_TASKS else
                          f"{source}: control.{entry}: system {module!r} has no control task "
                          f"(tasks: {', '.join(sorted(CONTROL_TASKS.values()))})")
        elif getattr(simulate.get(entry), "excitation", None) is None and entry in simulate:
            errors.append(f"{source}: control.{entry}: simulate.{entry} records no inputs; "
                          f"add simulate.{entry}.excitation so its models learn a B")
    for section_name in ("simulate", "train", "cluster_rbf"):
        for entry in getattr(top, section_name):
            if entry not in top.systems:
                errors.append(f"{source}: {section_name}.{entry}: {entry!r} is not in systems")
    if errors:
        raise ParamsError("\n".join(errors))
    return Params(top, simulate, rbf_sets, train, strides)


def load_params(path: str | Path = "params.yaml") -> Params:
    """Read and validate params.yaml; ``ParamsError`` names the file and each bad field."""
    return parse_params(load_raw(path), str(Path(path)))


def load_raw(path: str | Path = "params.yaml") -> Any:
    """The params file as YAML loads it (merge keys resolved), not yet validated;
    ``ParamsError`` names the file when it is missing, unreadable or not YAML."""
    p = Path(path)
    if p.is_dir():
        raise ParamsError(f"{p}: is a directory, not a params file")
    if not p.is_file():
        raise ParamsError(f"{p}: params file not found")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ParamsError(f"{p}: cannot be read ({exc})") from None
    try:
        raw = _safe_load(text)
    except yaml.YAMLError as exc:
        raise ParamsError(f"{p}: not valid YAML: {exc}".replace("\n", " ")) from None
    return raw


def _safe_load(text: str) -> Any:
    """``yaml.safe_load`` through libyaml where PyYAML has it (a tenth of the time, the same
    document); a document it refuses is parsed again in Python for PyYAML's own message."""
    loader = getattr(yaml, "CSafeLoader", None)
    if loader is not None:
        try:
            return yaml.load(text, Loader=loader)  # noqa: S506 - the C twin of SafeLoader
        except yaml.YAMLError:
            pass
    return yaml.safe_load(text)


def fingerprint(*parts: Any) -> str:
    """Short stable hash of JSON-plain parts (params blocks, upstream fingerprints)."""
    blob = json.dumps(parts, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def dump(model: BaseModel) -> dict[str, Any]:
    """Plain-JSON form of a params block, for artefact attributes."""
    return model.model_dump(mode="json")
