"""Stage ``code``: what each stage family runs, one digest file per family for DVC.

DVC tracks code as it tracks data: a stage that listed its nine code paths in dvc.yaml kept
nine entries in dvc.lock, and DVC re-reads and rewrites the whole lock for every stage it
runs (2-3 s a stage at 89 stages; benchmarks/README.md). So one stage depends on the whole
package and writes ``data/code/<family>.json``, the sha256 of every file in the family's
paths below; each stage depends on its family's file instead. A change of code reruns the
``code`` stage (a second), and then exactly the stages whose family file changed: editing
the report reruns the report, not the fits.

``FAMILY_CODE`` is the one table of which code a stage runs (paths under the package, a
folder meaning every file in it); ``{system}`` expands to each system module, so the
simulate and evaluate stages of the block do not rerun when the peg's code changes.
Plumbing that cannot change an artefact (``cli``, ``errors``, ``progress``, ``registry``,
the packages' ``__init__``) is in no family, nor are the schemas that only validate other
stages' params (``params.py`` imports every model's and lift's ``Config``).
``tests/test_code_digest.py`` holds that every other module a stage imports is covered.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable
from pathlib import Path

SYSTEM = "{system}"

_CORE = ("stages/freshness.py", "io", "params.py", "seeding.py")

FAMILY_CODE: dict[str, tuple[str, ...]] = {
    # models/base.py and systems/base.py: the training-set and system classes io reads with
    "simulate": ("systems/base.py", "systems/excitation.py", f"systems/{SYSTEM}",
                 "stages/simulate.py", "simulation", "models/base.py", *_CORE),
    "cluster-rbf": ("observables/rbf.py", "observables/base.py", "stages/cluster_rbf.py",
                    "systems/base.py", "systems/excitation.py", "models/base.py", *_CORE),
    # train, train-rbf, train-ms and train-bl: every model, its lift, inputs on the model step
    "train": ("models", "observables", "systems/base.py", "systems/excitation.py",
              "stages/train.py", *_CORE),
    "evaluate": ("metrics.py", "stats.py", "models", "observables", "systems/base.py",
                 "systems/excitation.py", f"systems/{SYSTEM}", "stages/evaluate.py",
                 "stages/measured.py", "metrics_schema.py", *_CORE),
    # the MPC of either task needs both systems' code (the block's tracking, the peg's
    # insertion) and the metrics it scores them with
    "control": ("control", "models", "observables", "systems", "stages/control.py",
                "stages/control_peg.py", "metrics.py", *_CORE),
    # the slices of params.yaml each stage depends on (the params it reads)
    "params": ("stages/params_digest.py", "models/__init__.py", *_CORE),
    # the report draws the peg's geometry and outcomes, and reads each model's role
    "report": ("report", "stages/report.py", "sweep.py", "metrics_schema.py", "metrics.py",
               "stats.py", "models/__init__.py", "models/base.py", "systems", "io",
               "params.py"),
}
"""Stage family -> the package paths (files or folders) its stages run."""


def package_root() -> Path:
    """The folder of the ``koopcli`` package that runs (its parent holds ``koopcli/``)."""
    return Path(__file__).resolve().parents[1]


def family_names(system_modules: Iterable[str]) -> dict[str, tuple[str, ...]]:
    """Each digest file's name (``train``, ``simulate-peg``) -> its package paths, with
    ``{system}`` families expanded once per module in ``system_modules``."""
    names: dict[str, tuple[str, ...]] = {}
    for family, paths in FAMILY_CODE.items():
        if any(SYSTEM in p for p in paths):
            for module in sorted(system_modules):
                names[f"{family}-{module}"] = tuple(p.replace(SYSTEM, module) for p in paths)
        else:
            names[family] = paths
    return names


def _skipped(path: Path) -> bool:
    # as .dvcignore: bytecode appears beside the code when stages run
    return "__pycache__" in path.parts or path.suffix == ".pyc"


def files_of(root: Path, paths: Iterable[str]) -> list[Path]:
    """The files that ``paths`` (relative to package ``root``) name, sorted, each once.

    A path that does not exist is a ``KoopError``: the table names a module that was moved
    or renamed."""
    from koopcli.errors import KoopError

    found: set[Path] = set()
    for rel in paths:
        target = root / rel
        if target.is_dir():
            found.update(p for p in target.rglob("*") if p.is_file() and not _skipped(p))
        elif target.is_file():
            found.add(target)
        else:
            raise KoopError(f"koopcli/stages/code_digest.py: FAMILY_CODE names {rel!r}, "
                            f"which is not in {root}; correct the table")
    return sorted(found)


def digest(root: Path, paths: Iterable[str]) -> dict[str, str]:
    """``koopcli/<file>`` -> ``sha256:<hex>`` of every file ``paths`` name under ``root``."""
    return {
        f"{root.name}/{f.relative_to(root).as_posix()}":
            "sha256:" + hashlib.sha256(f.read_bytes()).hexdigest()
        for f in files_of(root, paths)
    }


def _family_text(name: str, paths: tuple[str, ...], files: dict[str, str]) -> str:
    body = {"family": name, "paths": list(paths), "files": files}
    return json.dumps(body, indent=1, sort_keys=True) + "\n"


def family_file(name: str, paths: tuple[str, ...], root: Path) -> str:
    """The text of ``data/code/<name>.json``: the family's paths and its files' digests,
    byte-stable (sorted keys, fixed layout)."""
    return _family_text(name, paths, digest(root, paths))


def run(out: Path, system_modules: Iterable[str], root: Path | None = None) -> dict[str, int]:
    """Write one digest file per family into folder ``out`` (replacing it atomically).

    Returns each file's name -> the number of code files it covers."""
    from koopcli.io.store import write_folder_atomic

    root = package_root() if root is None else root
    texts: dict[str, str] = {}
    counts: dict[str, int] = {}
    for name, paths in family_names(system_modules).items():
        files = digest(root, paths)
        texts[f"{name}.json"] = _family_text(name, paths, files)
        counts[name] = len(files)
    write_folder_atomic(out, texts)
    return counts
