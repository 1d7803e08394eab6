"""params.yaml, validated once at the edge.

Top level: ``seed``, the study's entries ``systems`` (entry name -> system module, so one
module can appear as several variants, e.g. ``peg`` and ``peg_wide``), the model lists
``models`` (no RBF set) and ``rbf_models`` (each lifts with its own RBF set), and one
section per stage. ``simulate.<entry>`` is validated by the entry's system ``Config``,
``cluster_rbf.<entry>.<model>`` by the RBF dictionary's, ``train.<entry>.<model>`` by the
model's estimator ``Config`` (an absent block takes its code defaults): registering a system
or model adds its block here without editing this file. Every block forbids unknown keys, so
a typo is an error (with the closest valid key suggested).

A stage is handed only the keys it declares (:class:`ScopedParams`, built by
``koopcli.stages.contract``): :func:`parse_params` with ``keys`` validates the top level and
only the blocks those keys reach, and reading any other key is an error.
"""

from __future__ import annotations

import hashlib
import json
import re
import textwrap
import types
import typing
from collections.abc import Collection, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from pydantic_core import to_jsonable_python

from koopcli.errors import ParamsError, closest, did_you_mean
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
    measured: MeasuredConfig = Field(
        default_factory=MeasuredConfig,
        description="prediction from measured states (as an MPC uses a model)")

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
    bilinear: BilinearStudy = Field(default_factory=BilinearStudy,
                                    description="bilinear input terms: where and of which bases")
    simulate: dict[str, dict[str, Any]] = Field(
        description="per entry: the system's physics, initial box and sampling")
    cluster_rbf: dict[str, dict[str, dict[str, Any]]] = Field(
        default_factory=dict, description="per entry and model of rbf_models: its RBF set")
    train: dict[str, dict[str, Any]] = Field(
        description="per entry: the model step (stride) and each model's fit settings")
    evaluate: EvaluateConfig = Field(default_factory=EvaluateConfig,
                                     description="multi-step prediction error on validation")
    report: ReportConfig = Field(default_factory=ReportConfig, description="the study report")
    control: dict[str, dict[str, Any]] = Field(
        default_factory=dict,
        description="closed-loop control stages by name, each on the study entry its "
        "``entry`` names (an entry whose system takes an input; its ``task`` picks one of "
        "the control tasks that system provides; outputs under data/<name>/)",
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


STRIDE_DOC = ("model step = stride x simulate.<entry>.dt: every stride-th sample is kept "
              "(the stage's models step that far, s)")


@dataclass(frozen=True)
class Params:
    """Validated params: the top level plus each entry's typed blocks.

    Parsed with ``keys`` (a stage's declaration), only the blocks those keys reach are
    validated and present; a stage reads them through :class:`ScopedParams`."""

    top: TopLevel
    simulate: dict[str, Any]
    rbf_sets: dict[str, dict[str, RbfConfig]]
    train: dict[str, dict[str, Any]]
    strides: dict[str, int]
    controls: dict[str, Any] = field(default_factory=dict)
    """``control.<name>`` validated by its task's ``Config`` (where parsed), ``entry``
    popped."""
    raw: Any = field(default=None, compare=False, repr=False)
    """The params file as YAML loaded it (what the DVC slices are taken from)."""
    control_entries: dict[str, str] = field(default_factory=dict)
    """``control.<name>.entry``: the study entry each control block runs on (every block)."""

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
            raise ParamsError(f"train.{entry}.{model}: missing; {model!r} is not in the study"
                              f"{did_you_mean(model, configs)}")
        return configs[model]

    def stride(self, entry: str) -> int:
        return self.strides[_entry(self, entry)]

    def control(self, name: str) -> Any:
        """The task params of control block ``name`` (``control.<name>``, ``entry`` left
        out)."""
        return self.controls[_control(self, name)]

    def control_entry(self, name: str) -> str:
        """The study entry control block ``name`` runs on (``control.<name>.entry``)."""
        return self.control_entries[_control(self, name)]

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
            "simulate": {e: settings(c) for e, c in self.simulate.items()},
            "cluster_rbf": {e: {m: settings(c) for m, c in sets.items()}
                            for e, sets in self.rbf_sets.items()},
            "train": {e: {"stride": self.strides[e],
                          **{m: settings(c) for m, c in models.items()}}
                      for e, models in self.train.items()},
            "evaluate": settings(self.top.evaluate),
            "report": settings(self.top.report),
            "control": {n: {"entry": self.control_entries[n], **settings(c)}
                        for n, c in self.controls.items()},
        }

    def descriptions(self) -> Doc:
        """What each key of :meth:`resolved` means (the ``Field`` descriptions the code
        holds, units included), for ``koop params``."""
        return describe(self)


def _entry(params: Params, entry: str) -> str:
    if entry not in params.top.systems:
        raise ParamsError(
            f"--system: {entry!r} is not a study entry; choose one of "
            f"{sorted(params.systems)}{did_you_mean(entry, params.systems)}"
        )
    return entry


def _control(params: Params, name: str) -> str:
    if name not in params.top.control:
        blocks = sorted(params.top.control)
        entry = name if name in params.top.systems else None
        hint = (f"; add `control: {{{name}: {{entry: {entry}}}}}` to the params file to "
                "take the defaults" if entry is not None else "")
        raise ParamsError(f"control.{name}: missing; the control blocks are "
                          f"{blocks or 'none'}{did_you_mean(name, blocks)}{hint}")
    return name


def settings(model: BaseModel) -> dict[str, Any]:
    """Every field of a params block as it is set, plain JSON (nested blocks too).

    Unlike :func:`dump` (what an artefact records), no key is left out or replaced: a
    recorded entry's ``path`` is shown, as are keys a block's dump omits at their default."""
    out: dict[str, Any] = {}
    for name in type(model).model_fields:
        value = getattr(model, name)
        out[name] = settings(value) if isinstance(value, BaseModel) else to_jsonable_python(
            value)
    return out


# --- the scoped view a stage is handed ------------------------------------------------


class UndeclaredParamsError(RuntimeError):
    """A stage read a params key its module does not declare: a bug in koop, not bad
    input (the key would change the stage's result without rerunning it under DVC)."""


def covers(declared: str, key: str) -> bool:
    """Declared dotted key ``declared`` includes ``key`` (the same key, or one below it);
    ``*`` includes every key."""
    return declared in ("*", key) or key.startswith(declared + ".")


class ScopedParams:
    """The params a stage declared, and nothing else.

    Every accessor of :class:`Params` maps to the dotted key it reads (``stride(e)`` is
    ``train.<e>.stride``, ``models_of(e)`` reads ``models``, ``rbf_models``, ``multistep``
    and ``bilinear``); one outside ``keys`` raises :class:`UndeclaredParamsError` naming the
    key and ``owner``, where the declaration lives. ``upstream_keys`` are read only to refuse
    a stale upstream artefact (``koopcli.stages.freshness``, through :meth:`upstream`).
    """

    def __init__(self, params: Params | ScopedParams, keys: Iterable[str],
                 owner: str, upstream_keys: Iterable[str] = ()) -> None:
        self._params = params
        self.keys = tuple(keys)
        self.upstream_keys = tuple(upstream_keys)
        self.owner = owner

    def _need(self, *keys: str) -> None:
        for key in keys:
            if not any(covers(d, key) for d in self.keys):
                raise UndeclaredParamsError(
                    f"the stage read params key {key!r}, which it does not declare "
                    f"(declared: {list(self.keys)}); add it to {self.owner}, so that DVC "
                    "reruns the stage when it changes")

    def upstream(self) -> ScopedParams:
        """This view with the keys read to check upstream artefacts added."""
        inner = self._params.upstream() if isinstance(self._params, ScopedParams) else (
            self._params)
        return ScopedParams(inner, (*self.keys, *self.upstream_keys), self.owner)

    @property
    def seed(self) -> int:
        self._need("seed")
        return self._params.seed

    @property
    def systems(self) -> dict[str, str]:
        self._need("systems")
        return self._params.systems

    @property
    def all_models(self) -> tuple[str, ...]:
        self._need("models", "rbf_models", "multistep")
        return self._params.all_models

    def models_of(self, entry: str) -> tuple[str, ...]:
        self._need("models", "rbf_models", "multistep", "bilinear")
        return self._params.models_of(entry)

    @property
    def evaluate(self) -> EvaluateConfig:
        self._need("evaluate")
        return self._params.evaluate

    @property
    def report(self) -> ReportConfig:
        self._need("report")
        return self._params.report

    def module(self, entry: str) -> str:
        self._need(f"systems.{entry}")
        return self._params.module(entry)

    def simulation(self, entry: str) -> Any:
        self._need(f"simulate.{entry}")
        return self._params.simulation(entry)

    def rbf_set(self, entry: str, model: str) -> RbfConfig:
        self._need(f"cluster_rbf.{entry}.{model}")
        return self._params.rbf_set(entry, model)

    def model_config_for(self, entry: str, model: str) -> Any:
        self._need(f"train.{entry}.{model}")
        return self._params.model_config_for(entry, model)

    def stride(self, entry: str) -> int:
        self._need(f"train.{entry}.stride")
        return self._params.stride(entry)

    def control(self, name: str) -> Any:
        self._need(f"control.{name}")
        return self._params.control(name)

    def control_entry(self, name: str) -> str:
        self._need(f"control.{name}.entry")
        return self._params.control_entry(name)

    @property
    def top(self) -> _ScopedTop:
        return _ScopedTop(self)

    def dump(self) -> dict[str, Any]:
        """The declared part of the params' dump (a nested mapping of the keys declared)."""
        return _restrict(self._params.dump(), self.keys)

    def __getattr__(self, name: str) -> Any:
        if name in ("simulate", "rbf_sets", "train", "strides", "resolved", "raw"):
            self._need(name)
            return getattr(self._params, name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")


class _ScopedTop:
    """``params.top`` of a :class:`ScopedParams`: each field read is a key read."""

    def __init__(self, scoped: ScopedParams) -> None:
        self._scoped = scoped

    def study_models(self) -> tuple[str, ...]:
        return self._scoped.all_models

    def entry_models(self, entry: str) -> tuple[str, ...]:
        return self._scoped.models_of(entry)

    def __getattr__(self, name: str) -> Any:
        self._scoped._need(name)
        return getattr(self._scoped._params.top, name)


def _restrict(tree: Any, keys: Sequence[str]) -> Any:
    if any(k in ("*", "") for k in keys):
        return tree
    out: dict[str, Any] = {}
    for key in keys:
        node, parts = tree, key.split(".")
        for part in parts:
            if not isinstance(node, dict) or part not in node:
                break
            node = node[part]
        else:
            target = out
            for part in parts[:-1]:
                target = target.setdefault(part, {})
            target[parts[-1]] = node
    return out


# --- validation -------------------------------------------------------------------------


def _describe_input(value: Any) -> str:
    if isinstance(value, dict | list) or value is None:
        return ""
    return f" (got {value!r})"


def _model_of(annotation: Any) -> type[BaseModel] | None:
    """The one pydantic model an annotation names (``X``, ``X | None``, ``Annotated[X]``)."""
    while typing.get_origin(annotation) is typing.Annotated:
        annotation = typing.get_args(annotation)[0]
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    members = [m for m in (_model_of(a) for a in typing.get_args(annotation)) if m]
    union = typing.get_origin(annotation) in (typing.Union, types.UnionType)
    return members[0] if union and len(members) == 1 else None


def _tagged(annotation: Any, tag: str) -> Any:
    """The member of a tagged union whose pydantic ``Tag`` is ``tag`` (else ``None``)."""
    while typing.get_origin(annotation) is typing.Annotated:
        annotation = typing.get_args(annotation)[0]
    for member in typing.get_args(annotation):
        if typing.get_origin(member) is typing.Annotated and any(
                getattr(meta, "tag", None) == tag for meta in member.__metadata__):
            return typing.get_args(member)[0]
    return None


def keys_at(model: type[BaseModel], loc: Sequence[Any]) -> list[str] | None:
    """The valid keys of the mapping at ``loc`` (pydantic's error location) inside
    ``model``, or ``None`` where the location is not a block of known keys."""
    node: Any = model
    for part in loc:
        cls = _model_of(node)
        if cls is not None:
            info = cls.model_fields.get(str(part))
            if info is None:
                return None
            node = info.annotation
            continue
        tagged = _tagged(node, str(part))
        if tagged is not None:
            node = tagged
            continue
        origin = typing.get_origin(node)
        args = typing.get_args(node)
        if origin is dict and len(args) == 2:
            node = args[1]
        elif origin in (tuple, list) and args:
            node = args[0]
        else:
            return None
    cls = _model_of(node)
    return list(cls.model_fields) if cls is not None else None


def _lines(source: str, prefix: str, error: ValidationError,
           model: type[BaseModel] | None = None) -> list[str]:
    lines = []
    for item in error.errors():
        raw_loc = list(item["loc"])
        loc = [prefix, *(str(part) for part in raw_loc)] if prefix else [
            str(part) for part in raw_loc
        ]
        where = ".".join(p for p in loc if p) or "(top level)"
        message = item["msg"].removeprefix("Value error, ")
        got = _describe_input(item.get("input"))
        if item["type"] == "extra_forbidden":
            valid = keys_at(model, raw_loc[:-1]) if model is not None else None
            parent = ".".join(loc[:-1])
            listing = f"`koop params{' ' + parent if parent else ''}` lists the keys"
            hint = did_you_mean(loc[-1], valid or ())
            lines.append(f"{source}: {where}: unknown key{got}"
                         + (f"{hint} ({listing})" if hint else f"; {listing}"))
            continue
        lines.append(f"{source}: {where}: {message}{got}")
    return lines


def format_validation_error(source: str, error: ValidationError,
                            model: type[BaseModel] | None = None) -> str:
    """One line per bad field: ``<source>: a.b.c: message (got value)``; an unknown key
    names the closest valid one of ``model`` (the class that was validated)."""
    return "\n".join(_lines(source, "", error, model))


def _check_lists(top: TopLevel) -> list[str]:
    errors = []
    for entry, module in top.systems.items():
        if module not in MODULES:
            errors.append(f"systems.{entry}: unknown system {module!r}; choose from "
                          f"{sorted(MODULES)}{did_you_mean(module, MODULES)}")
    seen: set[str] = set()
    for field_name, wants_rbf in (("models", False), ("rbf_models", True)):
        for name in getattr(top, field_name):
            if name not in MODELS:
                errors.append(f"{field_name}: unknown model {name!r}; choose from "
                              f"{sorted(MODELS)}{did_you_mean(name, MODELS)}")
                continue
            if name in seen:
                errors.append(f"{field_name}: {name!r} is listed twice")
            seen.add(name)
            if MODELS[name].uses_rbf != wants_rbf:
                other = "rbf_models" if MODELS[name].uses_rbf else "models"
                errors.append(
                    f"{field_name}: {name!r} "
                    f"{'lifts' if MODELS[name].uses_rbf else 'does not lift'} "
                    f"with an RBF set; list it under {other}"
                )
            if MODELS[name].refines is not None:
                errors.append(f"{field_name}: {name!r} refines {MODELS[name].refines!r}; "
                              f"list {MODELS[name].refines!r} under multistep instead")
    for base in top.multistep:
        name = multistep_name(base)
        if name not in MODELS or MODELS[name].refines != base:
            refinable = sorted(s.refines for k, s in MODELS.items()
                               if s.refines and k == multistep_name(s.refines))
            errors.append(f"multistep: {base!r} has no multi-step refinement; choose from "
                          f"{refinable}{did_you_mean(base, refinable)}")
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
            errors.append(f"bilinear.bases: {base!r} has no bilinear form; choose from "
                          f"{able}{did_you_mean(base, able)}")
        elif base not in seen:
            errors.append(f"bilinear.bases: {base!r} is not in models or rbf_models (its "
                          f"fit gives {name!r} its lift)")
        elif name in seen:
            errors.append(f"bilinear.bases: {base!r} is listed twice")
        seen.add(name)
    for entry in top.bilinear.entries:  # inputs are checked where they are read (train)
        if entry not in top.systems:
            errors.append(f"bilinear.entries: {entry!r} is not in systems"
                          f"{did_you_mean(entry, top.systems)}")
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
                      f"input ({', '.join(map(str, names))}), got {len(exc.u_max)}")
    if exc.step_multiple % stride:
        errors.append(f"{source}: simulate.{entry}.excitation.step_multiple: "
                      f"{exc.step_multiple} is not a multiple of train.{entry}.stride="
                      f"{stride}; each model step must hold one input")
    return errors


def _reaches(keys: Collection[str] | None, block: str) -> bool:
    """Does a stage that declares ``keys`` read (part of) params block ``block``?
    (``None``: every block, the whole file is validated.)"""
    if keys is None:
        return True
    return any(covers(k, block) or covers(block, k) for k in keys)


def parse_params(raw: Any, source: str = "params.yaml", keys: Collection[str] | None = None
                 ) -> Params:
    """Validate an already-loaded YAML document; ``ParamsError`` lists every bad field.

    ``keys`` (dotted params keys, a stage's declaration filled for one stage instance):
    validate the top level and only the per-entry blocks those keys reach (the rest is the
    ``params`` stage's to validate), so a stage loads the schemas of its own blocks only."""
    if not isinstance(raw, dict):
        raise ParamsError(f"{source}: expected a mapping of sections at the top level")
    try:
        top = TopLevel.model_validate(raw)
    except ValidationError as exc:
        raise ParamsError(format_validation_error(source, exc, TopLevel)) from None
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
        elif _reaches(keys, f"simulate.{entry}"):
            config_cls = MODULES[module].Config
            try:
                simulate[entry] = config_cls.model_validate(block)
            except ValidationError as exc:
                errors += _lines(source, f"simulate.{entry}", exc, config_cls)
        sets = top.cluster_rbf.get(entry, {})
        rbf_sets[entry] = {}
        for model in top.rbf_models:
            if model not in sets:
                errors.append(f"{source}: cluster_rbf.{entry}.{model}: missing (model "
                              f"{model!r} is in rbf_models)")
                continue
            if not _reaches(keys, f"cluster_rbf.{entry}.{model}"):
                continue
            try:
                rbf_sets[entry][model] = RbfConfig.model_validate(sets[model])
            except ValidationError as exc:
                errors += _lines(source, f"cluster_rbf.{entry}.{model}", exc, RbfConfig)
        for model in sets:
            if model not in top.rbf_models:
                errors.append(f"{source}: cluster_rbf.{entry}.{model}: {model!r} is not in "
                              f"rbf_models{did_you_mean(model, top.rbf_models)}")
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
            block = section.pop(model, None) or {}  # absent or empty: the code defaults
            if not _reaches(keys, f"train.{entry}.{model}"):
                continue
            config_cls = MODELS[model].estimator.Config
            try:
                train[entry][model] = config_cls.model_validate(block)
            except ValidationError as exc:
                errors += _lines(source, f"train.{entry}.{model}", exc, config_cls)
        for key in section:
            errors.append(f"{source}: train.{entry}.{key}: not a model of the study for this "
                          f"entry ({', '.join(top.entry_models(entry))}) nor 'stride'"
                          f"{did_you_mean(key, (*top.entry_models(entry), 'stride'))}")
    controls: dict[str, Any] = {}
    control_entries: dict[str, str] = {}
    for name, block in top.control.items():
        entry = _control_entry(source, name, block, top, errors)
        if entry is None:
            continue
        control_entries[name] = entry
        if not _reaches(keys, f"control.{name}"):
            continue
        from koopcli.control.config import task_name  # only the block's task is imported
        from koopcli.systems import TASKS

        rest = {k: v for k, v in block.items() if k != "entry"}
        try:
            task = task_name(rest, top.systems[entry])
        except ValueError as exc:
            errors.append(f"{source}: control.{name}: {exc}")
            continue
        config_cls = TASKS[task].Config
        try:
            controls[name] = config_cls.model_validate({**rest, "task": task})
        except ValidationError as exc:
            errors += _lines(source, f"control.{name}", exc, config_cls)
            continue
        if getattr(simulate.get(entry), "excitation", None) is None and entry in simulate:
            errors.append(f"{source}: control.{name}: simulate.{entry} records no inputs; "
                          f"add simulate.{entry}.excitation so its models learn a B")
    for section_name in ("simulate", "train", "cluster_rbf"):
        for entry in getattr(top, section_name):
            if entry not in top.systems:
                errors.append(f"{source}: {section_name}.{entry}: {entry!r} is not in systems"
                              f"{did_you_mean(entry, top.systems)}")
    if errors:
        raise ParamsError("\n".join(errors))
    return Params(top, simulate, rbf_sets, train, strides, controls, raw, control_entries)


def _control_entry(source: str, name: str, block: Any, top: TopLevel, errors: list[str]
                   ) -> str | None:
    """The study entry of ``control.<name>`` (its ``entry`` key), or ``None`` with the
    reason appended to ``errors``: the key is required and names an entry of ``systems``;
    a block named after a study entry runs on that entry (its outputs share the entry's
    folder, data/<name>/)."""
    where = f"{source}: control.{name}"
    if not isinstance(block, dict):
        errors.append(f"{where}: expected a mapping with at least `entry: <study entry>`")
        return None
    entry = block.get("entry")
    if entry is None:
        guess = name if name in top.systems else "<study entry>"
        errors.append(f"{where}.entry: missing; name the study entry the control runs on "
                      f"(`entry: {guess}`; one of {sorted(top.systems)})")
        return None
    if not isinstance(entry, str) or entry not in top.systems:
        errors.append(f"{where}.entry: {entry!r} is not in systems"
                      f"{did_you_mean(str(entry), top.systems)}")
        return None
    if name in top.systems and name != entry:
        errors.append(f"{where}.entry: {entry!r}, but {name!r} is itself a study entry: a "
                      f"control block named after an entry runs on that entry (its outputs "
                      f"go to data/{name}/); rename the block")
        return None
    return entry


def load_params(path: str | Path = "params.yaml", keys: Collection[str] | None = None
                ) -> Params:
    """Read and validate params.yaml; ``ParamsError`` names the file and each bad field.
    ``keys``: only the blocks a stage's declared keys reach (:func:`parse_params`)."""
    return parse_params(load_raw(path), str(Path(path)), keys)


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


# --- what each key means: `koop params` ---------------------------------------------


@dataclass
class Doc:
    """The description of one key of the resolved params and of the keys below it;
    ``labels`` names each entry of a vector value (the state or input it is for)."""

    description: str = ""
    children: dict[str, Doc] = field(default_factory=dict)
    labels: tuple[str, ...] = ()


def _first_paragraph(text: str | None) -> str:
    return " ".join((text or "").strip().split("\n\n")[0].split())


def plain_doc(text: str | None) -> str:
    """A docstring's first paragraph without reST markup (``:class:`X```, ````x````)."""
    line = _first_paragraph(text)
    line = re.sub(r";?\s*see :\w+:`[^`]+`", "", line)
    line = re.sub(r":\w+:`~?([^`]+)`", lambda m: m.group(1).rsplit(".", 1)[-1], line)
    return re.sub(r"``([^`]+)``", r"\1", line).strip()


def _vector_labels(description: str, n: int, states: Sequence[str], inputs: Sequence[str]
                   ) -> tuple[str, ...]:
    """What each of the ``n`` entries of a vector weight or bound is for: the list the
    description gives in parentheses, else the states or inputs when it counts as many."""
    for group in re.findall(r"\(([^()]*)\)", description):
        items = [g.strip() for g in group.split(",")]
        if len(items) == n and all(items):
            return tuple(items)
    if not any(w in description for w in ("weight", "bound")):
        return ()
    if len(states) == n and len(inputs) != n:
        return tuple(states)
    if len(inputs) == n and len(states) != n:
        return tuple(inputs)
    return ()


def _model_doc(model: BaseModel, states: Sequence[str] = (), inputs: Sequence[str] = ()
               ) -> Doc:
    doc = Doc(plain_doc(type(model).__doc__))
    for name, info in type(model).model_fields.items():
        value = getattr(model, name)
        text = info.description or ""
        if isinstance(value, BaseModel):
            child = _model_doc(value, states, inputs)
            child.description = text or child.description
        else:
            labels = (_vector_labels(text, len(value), states, inputs)
                      if isinstance(value, tuple | list) and len(value) > 1 else ())
            child = Doc(text, labels=labels)
        doc.children[name] = child
    return doc


def _field_doc(name: str) -> str:
    return TopLevel.model_fields[name].description or ""


def _names_of(module: str, config: Any) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """State and input names of an entry's system (its params' own, where the system
    takes them from its params, as a MuJoCo scene or a recorded entry does)."""
    try:
        sim = MODULES[module](config)
        return tuple(map(str, sim.state_names)), tuple(map(str, sim.input_names))
    except Exception:  # noqa: BLE001 - names are a nicety of the listing, never a failure
        cls = MODULES[module]
        return tuple(cls.state_names), tuple(cls.input_names)


def describe(params: Params) -> Doc:
    """The :class:`Doc` tree of :meth:`Params.resolved` (see :meth:`Params.descriptions`)."""
    top = params.top
    root = Doc("params.yaml")
    for name in ("seed", "systems", "models", "rbf_models", "multistep"):
        root.children[name] = Doc(_field_doc(name))
    root.children["bilinear"] = _model_doc(top.bilinear)
    root.children["bilinear"].description = _field_doc("bilinear")
    names = {e: _names_of(m, params.simulate.get(e)) for e, m in top.systems.items()
             if e in params.simulate}
    sim = root.children["simulate"] = Doc(_field_doc("simulate"))
    for entry, config in params.simulate.items():
        module = top.systems[entry]
        sim.children[entry] = _model_doc(config, *names.get(entry, ((), ())))
        sim.children[entry].description = (
            f"system {module}: {plain_doc(MODULES[module].__doc__)}")
    rbf = root.children["cluster_rbf"] = Doc(_field_doc("cluster_rbf"))
    for entry, sets in params.rbf_sets.items():
        rbf.children[entry] = Doc(f"the RBF sets of {entry}'s models")
        for model, config in sets.items():
            rbf.children[entry].children[model] = _model_doc(config)
            rbf.children[entry].children[model].description = f"the RBF set {model} lifts with"
    train = root.children["train"] = Doc(_field_doc("train"))
    for entry, configs in params.train.items():
        node = train.children[entry] = Doc(f"the models of {entry}")
        node.children["stride"] = Doc(STRIDE_DOC.replace("<entry>", entry))
        for model, config in configs.items():
            node.children[model] = _model_doc(config)
            node.children[model].description = f"{model}: {MODELS[model].description}"
    root.children["evaluate"] = _model_doc(top.evaluate)
    root.children["report"] = _model_doc(top.report)
    control = root.children["control"] = Doc(_field_doc("control"))
    for name, config in params.controls.items():
        entry = params.control_entries[name]
        node = _model_doc(config, *names.get(entry, ((), ())))
        node.children = {"entry": Doc("the study entry the control runs on (its system, "
                                      "trajectories and models)"), **node.children}
        node.description = f"task {config.task} on {entry}: " + node.description
        control.children[name] = node
    return root


WIDTH = 96
"""Lines of ``koop params``, comments wrapped to fit."""


def _scalar(value: Any) -> str:
    text = yaml.safe_dump(value, default_flow_style=True, width=10_000).strip()
    return text.removesuffix("...").strip()


def _comment(text: str, indent: str) -> list[str]:
    if not text:
        return []
    return [f"{indent}# {line}" for line in textwrap.wrap(text, max(40, WIDTH - len(indent) - 2))]


def render(value: Any, doc: Doc | None, indent: str = "") -> list[str]:
    """YAML lines of ``value`` with each key's description as a comment above it (and a
    label after each entry of a labelled vector); ``yaml.safe_load`` of the lines gives
    ``value`` back."""
    doc = doc or Doc()
    if not isinstance(value, dict):
        return _comment(doc.description, indent) + [indent + _scalar(value)]
    lines: list[str] = []
    for key, item in value.items():
        child = doc.children.get(key, Doc())
        lines += _comment(child.description, indent)
        name = _scalar(key)
        if isinstance(item, dict) and item:
            lines.append(f"{indent}{name}:")
            lines += render(item, child, indent + "  ")
        elif isinstance(item, list) and child.labels and len(child.labels) == len(item):
            lines.append(f"{indent}{name}:")
            cells = [f"{indent}  - {_scalar(v)}" for v in item]
            width = max(len(c) for c in cells) + 2
            lines += [f"{c:<{width}}# {label}" for c, label in zip(cells, child.labels,
                                                                  strict=True)]
        else:
            lines.append(f"{indent}{name}: {_scalar(item)}")
    return lines


def lookup(tree: Any, doc: Doc, section: str | None) -> tuple[Any, Doc]:
    """The node of the resolved params at dotted ``section`` and its :class:`Doc`;
    ``ParamsError`` (with the closest section suggested) for one that does not exist."""
    node: Any = tree
    where: list[str] = []
    for part in section.split(".") if section else []:
        if not isinstance(node, dict) or part not in node:
            keys = list(node) if isinstance(node, dict) else []
            at = ".".join(where) or "the top level"
            hint = did_you_mean(part, keys)
            match = closest(part, keys)
            if match is None and keys:
                hint = f"; it holds {', '.join(map(str, keys))}"
            raise ParamsError(f"{section}: no such section in the resolved params ({part!r} "
                              f"is not a key of {at}){hint}")
        node = node[part]
        doc = doc.children.get(part, Doc())
        where.append(part)
    return node, doc
