"""Stage ``params``: the params.yaml keys each stage reads, one small file per stage for DVC.

A stage that declared its params keys in dvc.yaml made DVC parse the whole params.yaml once
per stage and walk it once per declared key: 1.2-1.7 s of a cached ``dvc repro`` at 90
stages (benchmarks/README.md). So one stage tracks the whole file and writes
``data/params/<stage>.json``, the values of the keys that stage reads; each stage depends on
its own file instead. A change of params reruns ``params`` (a second), and then exactly the
stages whose file changed: ``-S train.peg.dkn.max_epochs=10`` reruns ``train@peg-dkn`` and
what reads its artefact, nothing else.

Which keys a stage reads is its module's own declaration, ``PARAMS_KEYS`` beside its ``run``
(``koopcli.stages.contract``; read here from the modules' source, so this stage imports no
stage), the same keys the stage is handed and may read: :data:`STAGE_KEYS` is derived from
them. ``{entry}``, ``{model}``, ``{base}`` and ``{control}`` are filled per stage instance.
Values are those of the file with its YAML merge keys resolved, as DVC reads them, so a variant
(``peg_u: <<: *peg``) reruns when its base changes. A key the file leaves out (its code
default applies) is absent from the slice, except a model block: an absent
``train.<entry>.<model>`` is its defaults, as ``{}`` is, and slices as ``{}``.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from koopcli.models import MODELS
from koopcli.params import TopLevel
from koopcli.stages.contract import DVC_KINDS, STAGE_MODULES, declaration

PARAMS_KEYS = ("*",)
"""This stage reads (validates) the whole params file: dvc.yaml tracks ``params.yaml:``."""

STAGE_KEYS: dict[str, tuple[str, ...]] = {kind: declaration(kind).keys for kind in DVC_KINDS}
"""Stage kind -> the dotted params keys its stages read (each module's ``PARAMS_KEYS``)."""

DECLARING: tuple[str, ...] = tuple(STAGE_MODULES[kind] for kind in DVC_KINDS)
"""The modules whose declarations this stage reads (their source is part of its code)."""


def slice_name(kind: str, entry: str | None = None, model: str | None = None) -> str:
    """The file stem of one stage instance's slice: ``report``, ``simulate-peg``,
    ``train-peg-rbf_ms``, ``control-peg_u_contact`` (a control block's name in place of the
    entry; dvc.yaml names the same file for that stage)."""
    return "-".join(part for part in (kind, entry, model) if part is not None)


def stage_instances(top: TopLevel) -> dict[str, tuple[str, dict[str, str]]]:
    """Every stage instance of the study: its slice name -> (kind, the fields of its keys)."""
    out: dict[str, tuple[str, dict[str, str]]] = {}

    def add(kind: str, entry: str | None = None, model: str | None = None,
            control: str | None = None) -> None:
        base = (MODELS[model].refines or model) if model is not None else ""
        fields = {"entry": entry or "", "model": model or "", "base": base,
                  "control": control or ""}
        out[slice_name(kind, control or entry, model)] = (kind, fields)

    for entry in top.systems:
        add("simulate", entry)
        for model in top.rbf_models:
            add("cluster-rbf", entry, model)
        for model in top.entry_models(entry):
            add("train", entry, model)
        add("evaluate", entry)
    for name, block in top.control.items():  # one per control block, on the entry it names
        add("control", block.get("entry"), control=name)
    add("report")
    return out


_ABSENT = object()


def _lookup(tree: Any, dotted: str) -> Any:
    node = tree
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return _ABSENT
        node = node[part]
    return node


def slice_of(raw: Mapping[str, Any], kind: str, fields: Mapping[str, str]) -> dict[str, Any]:
    """The dotted keys of ``kind`` filled with ``fields`` -> their values in ``raw`` (the
    params file as loaded), keys the file leaves out skipped."""
    values: dict[str, Any] = {}
    for template in STAGE_KEYS[kind]:
        key = template.format(**fields)
        value = _lookup(raw, key)
        if value is not _ABSENT:
            values[key] = value
    return values


def slice_text(name: str, values: Mapping[str, Any]) -> str:
    """The text of ``data/params/<name>.json``, byte-stable (sorted keys, fixed layout)."""
    body = {"stage": name, "params": dict(values)}
    return json.dumps(body, indent=1, sort_keys=True, default=str) + "\n"


def normalised(raw: Mapping[str, Any], top: TopLevel) -> dict[str, Any]:
    """``raw`` with each absent (or null) model block of an entry as ``{}``: the three mean
    the same, the code defaults, and must slice alike."""
    out = copy.deepcopy(dict(raw))
    train = out.get("train")
    if isinstance(train, dict):
        for entry in top.systems:
            section = train.get(entry)
            if isinstance(section, dict):
                for model in top.entry_models(entry):
                    if section.get(model) is None:
                        section[model] = {}
    return out


def slices(raw: Mapping[str, Any], top: TopLevel) -> dict[str, str]:
    """Each stage instance's file name (``train-peg-rbf.json``) -> its text."""
    raw = normalised(raw, top)
    return {f"{name}.json": slice_text(name, slice_of(raw, kind, fields))
            for name, (kind, fields) in stage_instances(top).items()}


def run(params_path: Path, out: Path) -> int:
    """Validate the params file, then write one slice per stage instance into folder ``out``
    (replacing it atomically). Returns the number of files written."""
    from koopcli.io.store import write_folder_atomic
    from koopcli.params import load_raw, parse_params

    raw = load_raw(params_path)
    top = parse_params(raw, str(params_path)).top
    texts = slices(raw, top)
    write_folder_atomic(out, texts)
    return len(texts)
