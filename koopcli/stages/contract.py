"""The params contract: a stage declares the params keys it reads and is handed only those.

Each stage module states, beside its ``run``, the dotted params keys it reads::

    PARAMS_KEYS = ("seed", "train.{entry}.stride", "train.{entry}.{model}")
    UPSTREAM_KEYS = ("systems.{entry}", "simulate.{entry}")

``{entry}``, ``{model}``, ``{base}`` (the model a refinement starts from, else the model)
and ``{control}`` (a control block's name; its ``{entry}`` is the entry the block names) are
filled per stage instance. ``PARAMS_KEYS`` are the keys the stage's result depends on:
``koop digest-params`` writes their values to ``data/params/<stage>.json``, the file the
stage's DVC entry depends on (``koopcli.stages.params_digest`` reads the declarations from
the modules' source, so the table DVC acts on is this one). ``UPSTREAM_KEYS`` are read only
to refuse a stale upstream artefact (``koopcli.stages.freshness``): not in the slice, since
that artefact, a DVC dependency of the stage, changes with them.

The CLI validates just the blocks a stage's keys reach and hands the stage a
:class:`~koopcli.params.ScopedParams` (:func:`load`); a ``run`` decorated with
:func:`takes_params` scopes whatever params it is given, so a test that calls it directly
holds it to its declaration too. Reading any other key raises
:class:`~koopcli.params.UndeclaredParamsError` naming the key and the declaration to extend.
"""

from __future__ import annotations

import ast
import importlib.util
import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import wraps
from pathlib import Path
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

STAGE_MODULES: dict[str, str] = {
    kind: f"{__package__}.{name}" for kind, name in {
        "simulate": "simulate", "cluster-rbf": "cluster_rbf", "train": "train",
        "evaluate": "evaluate", "control": "control", "report": "report", "export": "export",
        "params": "params_digest", "code": "code_digest"}.items()}
"""Stage kind (the family of dvc.yaml stages, or a command) -> the module that runs it.
(Named from this package, not spelled out: the modules are read here, never imported, so
they are no reference of the code digest's.)"""

DVC_KINDS = ("simulate", "cluster-rbf", "train", "evaluate", "control", "report")
"""The kinds whose DVC stages depend on a params slice (``data/params/<stage>.json``)."""

EVERY_KEY = "*"
"""A declaration of ``*`` reads the whole params file (the ``params`` stage validates it)."""


@dataclass(frozen=True)
class Declaration:
    """The params keys a stage reads (``keys``) and those it reads only to check upstream
    artefacts (``upstream``), as templates or filled for one stage instance."""

    keys: tuple[str, ...]
    upstream: tuple[str, ...] = ()
    where: str = ""
    """Where the declaration lives (a module, or this module's fallback table)."""

    def filled(self, fields: Mapping[str, str]) -> Declaration:
        return Declaration(tuple(k.format(**fields) for k in self.keys),
                           tuple(k.format(**fields) for k in self.upstream), self.where)


# TEMPORARY fallback, until these modules declare their own keys (their owners move the
# lines below into each module, beside its ``run``; :func:`declaration` then reads them
# there and ignores this table).
FALLBACK: dict[str, Declaration] = {
    "control": Declaration(
        ("seed", "systems.{entry}", "models", "rbf_models", "multistep", "bilinear",
         "simulate.{entry}", "train.{entry}", "control.{control}"), (),
        "FALLBACK['control'] in koopcli.stages.contract (or PARAMS_KEYS in "
        "koopcli.stages.control)"),
}


def module_file(module: str) -> Path:
    """The source file of ``module`` (found without running it)."""
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None:
        raise ModuleNotFoundError(f"no module {module!r}")
    return Path(spec.origin)


def read_declaration(path: Path) -> Declaration | None:
    """``PARAMS_KEYS`` and ``UPSTREAM_KEYS`` of the module at ``path``, read from its source
    (module-level tuples of string literals), or ``None`` if it declares none."""
    found: dict[str, tuple[str, ...]] = {}
    for node in ast.parse(path.read_text(encoding="utf-8")).body:
        target = node.targets[0] if isinstance(node, ast.Assign) and len(node.targets) == 1 \
            else node.target if isinstance(node, ast.AnnAssign) else None
        if isinstance(target, ast.Name) and target.id in ("PARAMS_KEYS", "UPSTREAM_KEYS"):
            value = ast.literal_eval(node.value)  # type: ignore[arg-type]
            if not (isinstance(value, tuple) and all(isinstance(v, str) for v in value)):
                raise TypeError(f"{path}: {target.id} must be a tuple of strings")
            found[target.id] = value
    if "PARAMS_KEYS" not in found:
        return None
    return Declaration(found["PARAMS_KEYS"], found.get("UPSTREAM_KEYS", ()), str(path))


def declaration(kind: str) -> Declaration:
    """The declaration of stage kind ``kind``: its module's, else the fallback table's."""
    module = STAGE_MODULES[kind]
    own = read_declaration(module_file(module))
    if own is not None:
        return Declaration(own.keys, own.upstream, f"PARAMS_KEYS in {module}")
    if kind in FALLBACK:
        return FALLBACK[kind]
    raise LookupError(f"{module} declares no PARAMS_KEYS; add them beside its run")


def fields(entry: str | None = None, model: str | None = None, control: str | None = None
           ) -> dict[str, str]:
    """The template fields of one stage instance: ``{entry}``, ``{model}``, ``{base}``,
    ``{control}``."""
    base = ""
    if model is not None:
        from koopcli.models import MODELS

        spec = MODELS.get(model)
        base = (spec.refines if spec is not None and spec.refines else model)
    return {"entry": entry or "", "model": model or "", "base": base,
            "control": control or ""}


def control_entry(raw: Any, control: str) -> str | None:
    """The study entry control block ``control`` names in the params file as loaded
    (``raw``), or ``None`` where it names none (validation says why)."""
    blocks = raw.get("control") if isinstance(raw, dict) else None
    block = blocks.get(control) if isinstance(blocks, dict) else None
    entry = block.get("entry") if isinstance(block, dict) else None
    return entry if isinstance(entry, str) else None


def scope(params: Any, declared: Declaration, owner: str, entry: str | None = None,
          model: str | None = None, control: str | None = None) -> Any:
    """``params`` restricted to ``declared`` filled for ``entry``, ``model`` and
    ``control``."""
    from koopcli.params import ScopedParams

    filled = declared.filled(fields(entry, model, control))
    return ScopedParams(params, filled.keys, owner, filled.upstream)


def validate(declared: Declaration, params_path: Path, entry: str | None = None,
             model: str | None = None, control: str | None = None) -> Any:
    """``params_path`` validated as far as ``declared`` (filled for ``entry``, ``model`` and
    ``control``) reaches: the top level and those blocks
    (:func:`koopcli.params.parse_params`)."""
    from koopcli.params import load_params

    filled = declared.filled(fields(entry, model, control))
    return load_params(params_path, keys=(*filled.keys, *filled.upstream))


def load(kind: str, params_path: Path, entry: str | None = None, model: str | None = None,
         control: str | None = None) -> Any:
    """Validate ``params_path`` as far as stage kind ``kind`` reads it and hand back the
    scoped view (what the CLI passes to a stage's ``run``)."""
    declared = declaration(kind)
    return scope(validate(declared, params_path, entry, model, control), declared,
                 declared.where, entry, model, control)


def takes_params(keys: tuple[str, ...], upstream: tuple[str, ...] = ()) -> Callable[[F], F]:
    """Decorate a stage's ``run(params, entry, model, ...)`` (or ``run(params, control,
    ...)``): the first argument becomes the view of ``keys`` (filled from the call's
    ``entry``, ``model`` and ``control`` arguments; a control block's entry is the one it
    names), whoever calls it, so a read outside the declaration fails in every test that
    runs the stage."""

    def decorate(run: F) -> F:
        signature = inspect.signature(run)
        where = f"PARAMS_KEYS in {run.__module__}"
        declared = Declaration(tuple(keys), tuple(upstream), where)

        @wraps(run)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            bound = signature.bind(*args, **kwargs)
            first = next(iter(signature.parameters))
            values = bound.arguments
            entry, control = values.get("entry"), values.get("control")
            if entry is None and control is not None:
                entry = values[first].control_entry(control)
            values[first] = scope(values[first], declared, where, entry,
                                  values.get("model"), control)
            return run(*bound.args, **bound.kwargs)

        return wrapper  # type: ignore[return-value]

    return decorate
