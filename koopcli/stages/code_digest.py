"""Stage ``code``: what each stage family runs, one digest file per family for DVC.

DVC tracks code as it tracks data: a stage that listed its nine code paths in dvc.yaml kept
nine entries in dvc.lock, and DVC re-reads and rewrites the whole lock for every stage it
runs (2-3 s a stage at 89 stages; benchmarks/README.md). So one stage depends on the whole
package and writes ``data/code/<family>.json``, the sha256 of every file the family runs;
each stage depends on its family's file instead. A change of code reruns the ``code`` stage
(a second), and then exactly the stages whose family file changed.

What a family runs is measured from the source, not listed (``koopcli.stages.imports``):
the modules its stage module imports, transitively and inside functions too, plus the
registry entries it looks up. A lookup is keyed by params (a model name under
``train.<entry>``, a system module under ``systems.<entry>``), so the stage's own params
declaration (``PARAMS_KEYS`` and ``UPSTREAM_KEYS``, ``koopcli.stages.contract``) says
which registries it looks up (:data:`LOOKUPS`), and an entry's families take only its own
system's entries: the block's stages do not rerun when the peg's code changes. Families are
per study entry (``simulate-<entry>``, ``cluster-rbf-<entry>``, ``train-<entry>``,
``evaluate-<entry>``), per control block (``control-<name>``, with the system of the entry
it names) and for the study (``params``, ``report``), so this stage reads ``systems`` and
``control`` (dvc.yaml: ``params: [systems, control]``; only each block's name and ``entry``
count).

The files digested are those of the ``koopcli/`` folder of the repository the stage runs
in (DVC's root, the working directory), the folder dvc.yaml's ``code`` stage watches; the
stage refuses to run when the ``koopcli`` package Python imports is another copy.
``tests/test_code_digest.py`` runs stages and holds that every module they load is in
their family's digest.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from koopcli.stages.contract import EVERY_KEY, STAGE_MODULES, declaration, module_file
from koopcli.stages.imports import Package, closure

PARAMS_KEYS = ("systems", "control")
"""This stage reads the study's entries and their system modules, and the control blocks'
names and entries (its families' names)."""

ENTRY_KINDS = ("simulate", "cluster-rbf", "train", "evaluate")
"""Stage kinds with one family per study entry (the entry's system is part of its code)."""

CONTROL_KIND = "control"
"""The stage kind with one family per control block (its entry's system is its code)."""

STUDY_KINDS = ("params", "report")
"""Stage kinds with one family for the whole study."""

LOOKUPS: dict[str, tuple[str, ...]] = {
    # a system module names the entry's class and schema (simulate.<entry>)
    "systems": ("koopcli.systems:SYSTEMS", "koopcli.systems:RECORDED"),
    "simulate": ("koopcli.systems:SYSTEMS", "koopcli.systems:RECORDED"),
    # a model name names its estimator and schema; a model artefact its fitted type
    "train": ("koopcli.models:FAMILIES", "koopcli.models:VARIANTS", "koopcli.models:FITTED"),
    # an entry's control task is its system's; the controllers the task runs
    "control": ("koopcli.systems:TASKS", "koopcli.control.controllers:CONTROLLERS"),
}
"""Params section -> the registries a stage that reads the section looks up. Registries
of :data:`BY_SYSTEM` are keyed by system module: a key of one entry takes that entry's."""

BY_SYSTEM = "koopcli.systems"

TASK_REGISTRY = "koopcli.systems:TASKS"
"""Keyed by task name: an entry takes the tasks of its system (``TASK_SYSTEMS``)."""

CONTRACT = "koopcli.stages.contract"
"""Every stage's params are built and scoped by it (the CLI's ``contract.load``): a root of
every family beside the stage's module."""

PLUMBING = ("koopcli/errors.py", "koopcli/progress.py")
"""Imported by every stage, but no artefact byte depends on them (messages, progress
lines): editing an error message must not rerun the study."""


@dataclass(frozen=True)
class Family:
    """One digest file: the roots it is measured from and the registry entries it takes."""

    name: str
    roots: tuple[str, ...]
    lookups: tuple[str, ...]
    extra: tuple[str, ...] = ()
    """Modules whose source the family reads as data (not run): the declarations the
    ``params`` stage reads."""


def package_root(cwd: Path | None = None, check: bool = True) -> Path:
    """The ``koopcli/`` folder of the repository in ``cwd`` (default: the working
    directory, DVC's root), the files dvc.yaml's ``code`` stage watches; ``check``: refuse
    when the ``koopcli`` package Python imports lives elsewhere (a non-editable install)."""
    import koopcli
    from koopcli.errors import KoopError

    root = (Path.cwd() if cwd is None else Path(cwd)) / "koopcli"
    running = Path(koopcli.__file__).resolve().parent
    if not root.is_dir():
        raise KoopError(f"{root}: no koopcli/ folder here; run the code stage in the "
                        "repository root (where dvc.yaml is)")
    if check and running != root.resolve():
        raise KoopError(f"the koopcli package that runs is {running}, not {root.resolve()}, "
                        "the folder DVC watches: install this repository in editable mode "
                        "(`pip install -e .`) or run from the repository the package is in")
    return root


def _registry(package: Package, ref: str) -> dict[str, set[str]]:
    from koopcli.errors import KoopError

    module, _, name = ref.partition(":")
    found = package.modules.get(module)
    if found is None or name not in found.registries:
        raise KoopError(f"koopcli/stages/code_digest.py: LOOKUPS names the registry {ref}, "
                        f"which the package does not define; correct the table")
    return found.registries[name]


def _system_of(ref: str, key: str) -> str:
    """The system module a :data:`BY_SYSTEM` registry's entry ``key`` belongs to: the key
    itself for the systems, the task's system for the control tasks."""
    if ref == TASK_REGISTRY:
        from koopcli.systems import TASK_SYSTEMS

        return TASK_SYSTEMS.get(key, key)
    return key


def lookups(package: Package, keys: Iterable[str], module: str | None = None) -> set[str]:
    """The registry references a stage reading params ``keys`` takes; ``module``: the
    system module of the entry the keys name (``systems.<entry>``)."""
    taken: set[str] = set()
    for key in keys:
        parts = key.split(".")
        sections = list(LOOKUPS) if key == EVERY_KEY else [parts[0]]
        for section in sections:
            for ref in LOOKUPS.get(section, ()):
                keyed = _registry(package, ref)
                one_entry = len(parts) > 1 and module is not None
                for entry_key, refs in keyed.items():
                    if ref.startswith(BY_SYSTEM + ":") and one_entry \
                            and _system_of(ref, entry_key) != module:
                        continue
                    taken.update(refs)
    return taken


def families(package: Package, systems: Mapping[str, str],
             controls: Mapping[str, str] | None = None) -> list[Family]:
    """Every digest file of a study whose entries are ``systems`` (entry -> module) and
    whose control blocks are ``controls`` (name -> the entry it names)."""
    from koopcli.stages.contract import fields
    from koopcli.stages.params_digest import DECLARING

    out = []
    for kind in ENTRY_KINDS:
        declared = declaration(kind)
        for entry, module in systems.items():
            filled = declared.filled(fields(entry, None) | {"model": "*", "base": "*"})
            keys = (*filled.keys, *filled.upstream)
            out.append(Family(f"{kind}-{entry}", (STAGE_MODULES[kind], CONTRACT),
                              tuple(sorted(lookups(package, keys, module)))))
    declared = declaration(CONTROL_KIND)
    for name, entry in (controls or {}).items():
        filled = declared.filled(fields(entry, None, name) | {"model": "*", "base": "*"})
        keys = (*filled.keys, *filled.upstream)
        out.append(Family(f"{CONTROL_KIND}-{name}", (STAGE_MODULES[CONTROL_KIND], CONTRACT),
                          tuple(sorted(lookups(package, keys, systems[entry])))))
    report = declaration("report")
    out.append(Family("params", (STAGE_MODULES["params"], CONTRACT),
                      tuple(sorted(lookups(package, [EVERY_KEY]))), DECLARING))
    out.append(Family("report", (STAGE_MODULES["report"], CONTRACT),
                      tuple(sorted(lookups(package, (*report.keys, *report.upstream))))))
    return out


def files_of(package: Package, family: Family) -> list[Path]:
    """The files ``family`` runs (and reads), sorted, plumbing left out."""
    picked = {ref for refs in LOOKUPS.values() for ref in refs}
    modules = closure(package, family.roots, family.lookups, picked)
    paths = {package.modules[m].path for m in modules}
    paths |= {module_file(m) if m not in package.modules else package.modules[m].path
              for m in family.extra}
    skip = {package.root.parent / p for p in PLUMBING}
    return sorted(p for p in paths if p not in skip)


def digest(root: Path, files: Iterable[Path]) -> dict[str, str]:
    """``koopcli/<file>`` -> ``sha256:<hex>`` of each of ``files`` (under ``root``)."""
    return {
        f"{root.name}/{Path(f).relative_to(root).as_posix()}":
            "sha256:" + hashlib.sha256(Path(f).read_bytes()).hexdigest()
        for f in files
    }


def family_text(family: Family, files: dict[str, str]) -> str:
    """The text of ``data/code/<name>.json``: what the family was measured from and its
    files' digests, byte-stable (sorted keys, fixed layout)."""
    body = {"family": family.name, "roots": list(family.roots),
            "lookups": list(family.lookups), "files": files}
    return json.dumps(body, indent=1, sort_keys=True) + "\n"


def study_systems(params_path: Path) -> dict[str, str]:
    """The ``systems`` mapping of the params file (entry -> system module), checked."""
    from koopcli.errors import ParamsError, did_you_mean
    from koopcli.params import load_raw
    from koopcli.systems import MODULES

    raw = load_raw(params_path)
    systems = raw.get("systems") if isinstance(raw, dict) else None
    if not isinstance(systems, dict) or not all(
            isinstance(k, str) and isinstance(v, str) for k, v in systems.items()):
        raise ParamsError(f"{params_path}: systems: needs a mapping of study entry -> system "
                          "module")
    for entry, module in systems.items():
        if module not in MODULES:
            raise ParamsError(f"{params_path}: systems.{entry}: unknown system {module!r}; "
                              f"choose from {sorted(MODULES)}{did_you_mean(module, MODULES)}")
    return dict(systems)


def study_controls(params_path: Path) -> dict[str, str]:
    """The control blocks of the params file: name -> the study entry it names (blocks
    without a valid entry left out: the ``params`` stage refuses them)."""
    from koopcli.params import load_raw

    raw = load_raw(params_path)
    systems = raw.get("systems") if isinstance(raw, dict) else None
    blocks = raw.get("control") if isinstance(raw, dict) else None
    if not isinstance(blocks, dict) or not isinstance(systems, dict):
        return {}
    return {name: block["entry"] for name, block in blocks.items()
            if isinstance(block, dict) and isinstance(block.get("entry"), str)
            and block["entry"] in systems}


def texts(root: Path, systems: Mapping[str, str],
          controls: Mapping[str, str] | None = None) -> dict[str, str]:
    """Each digest file's name (``train-peg.json``) -> its text, for the package at
    ``root`` and a study of entries ``systems`` and control blocks ``controls`` (name ->
    entry)."""
    package = Package(root)
    out = {}
    for family in families(package, systems, controls):
        out[f"{family.name}.json"] = family_text(family, digest(root, files_of(package, family)))
    return out


def run(out: Path, params_path: Path, root: Path | None = None) -> dict[str, int]:
    """Write one digest file per family into folder ``out`` (replacing it atomically), for
    the study entries of ``params_path``; ``root``: the package folder (default: this
    repository's, checked to be the one that runs). Returns each file -> its file count."""
    from koopcli.io.store import write_folder_atomic

    root = package_root() if root is None else root
    written = texts(root, study_systems(params_path), study_controls(params_path))
    write_folder_atomic(out, written)
    return {name.removesuffix(".json"): len(json.loads(text)["files"])
            for name, text in written.items()}
