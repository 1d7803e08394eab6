"""``koop status``: which stages the next ``dvc repro`` reruns, and why, before anything runs.

The stages depend on small files that two stages write, ``data/params/<stage>.json`` (the
params keys each stage declares, ``koopcli.stages.params_digest``) and
``data/code/<family>.json`` (the code each family runs, ``koopcli.stages.code_digest``), so
``dvc status`` after an edit names only those two. This module computes their new contents
in memory, compares them with the files the last ``dvc repro`` left, and follows dvc.yaml's
graph (DVC's own index, resolved with the params file as it is now): a stage reruns when its
slice changes (naming the keys), its family's digest changes (naming the files), a stage
whose output it reads reruns, or DVC itself reports it changed (a data file, a missing
output). That is the set ``dvc repro`` then runs, as long as a rerun stage rewrites its
outputs (DVC also reruns a stage whose upstream's output came out byte-identical, which is
what koop's stages write for the same inputs, so it does).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

CODE_STAGE = "code"
PARAMS_STAGE = "params"


@dataclass
class Rerun:
    """One stage ``dvc repro`` will run and the reasons, each one line."""

    stage: str
    reasons: list[str] = field(default_factory=list)


def leaves(tree: Any, prefix: str = "") -> dict[str, Any]:
    """A nested mapping as dotted key -> value (lists and scalars are leaves)."""
    if isinstance(tree, Mapping) and tree:
        out: dict[str, Any] = {}
        for key, value in tree.items():
            out.update(leaves(value, f"{prefix}.{key}" if prefix else str(key)))
        return out
    return {prefix: tree}


def changed_keys(old_text: str | None, new_text: str) -> list[str]:
    """The dotted params keys whose values differ between two slice files."""
    new = leaves(json.loads(new_text)["params"])
    if old_text is None:
        return sorted(new)
    try:
        old = leaves(json.loads(old_text)["params"])
    except (ValueError, KeyError, TypeError):
        return sorted(new)
    return sorted(k for k in set(old) | set(new) if old.get(k, _GONE) != new.get(k, _GONE))


def changed_files(old_text: str | None, new_text: str) -> list[str]:
    """The files whose digest differs between two family files (added, removed, edited)."""
    new = json.loads(new_text)["files"]
    try:
        old = json.loads(old_text)["files"] if old_text is not None else {}
    except (ValueError, KeyError, TypeError):
        old = {}
    return sorted(f for f in set(old) | set(new) if old.get(f) != new.get(f))


_GONE = object()


def _on_disk(folder: Path) -> dict[str, str]:
    if not folder.is_dir():
        return {}
    return {p.name: p.read_text(encoding="utf-8") for p in folder.glob("*.json")}


def _overlap(a: str, b: str) -> bool:
    return a == b or a.startswith(b.rstrip("/") + "/") or b.startswith(a.rstrip("/") + "/")


def _short(items: list[str], n: int = 4) -> str:
    return ", ".join(items[:n]) + (f" and {len(items) - n} more" if len(items) > n else "")


def _dvc_changes(changes: Iterable[Any]) -> list[str]:
    """``dvc status``'s entries of one stage, as ``path: what`` strings."""
    out = []
    for change in changes:
        if isinstance(change, dict):
            for kind, items in change.items():
                if isinstance(items, dict):
                    for path, what in items.items():
                        detail = what if isinstance(what, str) else ", ".join(
                            f"{k} {v}" for k, v in what.items())
                        out.append(f"{path}: {detail} ({kind})")
        else:
            out.append(str(change))
    return out


@dataclass(frozen=True)
class Pipeline:
    """The expanded stages of dvc.yaml in order: name -> (dep paths, out paths)."""

    stages: dict[str, tuple[tuple[str, ...], tuple[str, ...]]]
    dvc_status: dict[str, list[str]]


def dvc_pipeline(root: Path) -> Pipeline:
    """The stages DVC resolves from dvc.yaml and params.yaml in ``root``, and what
    ``dvc status`` reports changed (DVC's own API)."""
    from dvc.repo import Repo

    from koopcli.errors import KoopError

    try:
        repo = Repo(str(root))
    except Exception as exc:  # noqa: BLE001 - DVC raises its own error types
        raise KoopError(f"{root}: not a DVC repository ({type(exc).__name__}: {exc}); run "
                        "`koop status` where dvc.yaml is") from None
    try:
        stages = {}
        for stage in repo.index.stages:
            deps = tuple(d.def_path for d in stage.deps
                         if type(d).__name__ != "ParamsDependency")
            stages[stage.addressing] = (deps, tuple(o.def_path for o in stage.outs))
        status = {name: _dvc_changes(changes) for name, changes in repo.status().items()}
    except Exception as exc:  # noqa: BLE001
        raise KoopError(f"dvc cannot read the pipeline: {type(exc).__name__}: {exc}") from None
    finally:
        repo.close()
    return Pipeline(stages, status)


def _order(stages: Mapping[str, tuple[tuple[str, ...], tuple[str, ...]]]) -> list[str]:
    """The stages, every one after those whose outputs it reads (dvc.yaml order kept)."""
    upstream = {name: {other for other, (_, outs) in stages.items() if other != name
                       and any(_overlap(d, o) for d in deps for o in outs)}
                for name, (deps, _) in stages.items()}
    done: list[str] = []
    placed: set[str] = set()
    while len(done) < len(stages):
        ready = [n for n in stages if n not in placed and upstream[n] <= placed]
        if not ready:  # a cycle DVC would refuse; keep dvc.yaml's order for the rest
            ready = [n for n in stages if n not in placed]
        for name in ready:
            done.append(name)
            placed.add(name)
    return done


def plan(root: Path, params_path: Path, pipeline: Pipeline | None = None,
         slices: Mapping[str, str] | None = None, digests: Mapping[str, str] | None = None,
         data_dir: Path = Path("data")) -> list[Rerun]:
    """The stages the next ``dvc repro`` in ``root`` runs, in order, each with why.

    ``slices`` and ``digests`` (file name -> text): the params slices and code digests the
    ``params`` and ``code`` stages would write now (computed when not given)."""
    from koopcli.stages import code_digest, params_digest

    if slices is None:
        from koopcli.params import load_raw, parse_params

        raw = load_raw(params_path)
        slices = params_digest.slices(raw, parse_params(raw, str(params_path)).top)
    if digests is None:
        digests = code_digest.texts(code_digest.package_root(root),
                                    code_digest.study_systems(params_path),
                                    code_digest.study_controls(params_path))
    pipeline = pipeline or dvc_pipeline(root)
    params_dir, code_dir = (root / data_dir / "params"), (root / data_dir / "code")
    old_slices, old_digests = _on_disk(params_dir), _on_disk(code_dir)
    params_out = (data_dir / "params").as_posix()
    code_out = (data_dir / "code").as_posix()

    def content(folder: str, new: Mapping[str, str], old: Mapping[str, str]
                ) -> dict[str, str | None]:
        """Files of ``folder`` whose text changes -> their old text (``None``: new)."""
        return {f"{folder}/{n}": old.get(n) for n in set(new) | set(old)
                if new.get(n) != old.get(n)}

    changing = {**content(params_out, slices, old_slices),
                **content(code_out, digests, old_digests)}
    reruns: dict[str, Rerun] = {}
    for name in _order(pipeline.stages):
        deps, _ = pipeline.stages[name]
        why: list[str] = []
        if name in (CODE_STAGE, PARAMS_STAGE):  # what they read is not data/
            why += [f"dvc status: {c}" for c in pipeline.dvc_status.get(name, [])
                    if not any(c.startswith(f"{d}:") for d in changing)]
        for dep in deps if name != CODE_STAGE else ():
            path = Path(dep)
            if dep in changing and dep.startswith(params_out + "/"):
                new = slices.get(path.name)
                keys = changed_keys(changing[dep], new) if new is not None else []
                why.append(f"params: {_short(keys)}" if keys else f"params: {dep} changes")
            elif dep in changing and dep.startswith(code_out + "/"):
                new = digests.get(path.name)
                files = changed_files(changing[dep], new) if new is not None else []
                why.append(f"code: {_short(files)}" if files else f"code: {dep} changes")
            elif any(_overlap(dep, c) and c != dep for c in changing):
                inside = sorted(c for c in changing if _overlap(dep, c))
                why.append(f"{dep}/: {_short([c[len(dep) + 1:] for c in inside], 2)} "
                           f"change{'s' if len(inside) == 1 else ''}")
        ups = [other for other, rerun in reruns.items() if rerun.reasons
               and other not in (CODE_STAGE, PARAMS_STAGE)
               and any(_overlap(d, out) for d in deps for out in pipeline.stages[other][1])]
        if ups:
            why.append(f"upstream: {_short(ups, 3)} rerun{'s' if len(ups) == 1 else ''}")
        if name not in (CODE_STAGE, PARAMS_STAGE):
            why += [f"dvc status: {c}" for c in pipeline.dvc_status.get(name, [])
                    if not any(c.startswith(f"{d}:") for d in changing)]
        reruns[name] = Rerun(name, list(dict.fromkeys(why)))
    return [r for r in reruns.values() if r.reasons]


def describe(reruns: list[Rerun]) -> str:
    """The lines ``koop status`` prints."""
    if not reruns:
        return "up to date: `dvc repro` would run nothing"
    width = max(len(r.stage) for r in reruns) + 2
    lines = [f"`dvc repro` would rerun {len(reruns)} stage(s):"]
    for r in reruns:
        lines.append(f"  {r.stage:<{width}}{r.reasons[0]}")
        lines += [f"  {'':<{width}}{reason}" for reason in r.reasons[1:]]
    return "\n".join(lines)
