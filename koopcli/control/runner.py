"""The closed loop of one control task: every controller of the line-up on the same held-out
tasks, scored, compared pairwise. Pure (no I/O): :mod:`koopcli.stages.control` reads the
models, writes what this returns and hands each controller's arrays to ``write``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from koopcli.control.comparisons import compare, entrant
from koopcli.control.controllers import ControllerSpec, lineup

SCHEMA_VERSION = 1
"""Of ``control_metrics.json`` (:mod:`koopcli.control.schema`)."""


@dataclass(frozen=True)
class Validation:
    """The entry's validation runs on the models' step: states ``x`` (n, n_steps, n_state),
    inputs ``u`` (n, n_steps - 1, n_input), times ``t`` (n_steps,) s."""

    x: np.ndarray
    u: np.ndarray
    t: np.ndarray


@dataclass(frozen=True)
class Outcome:
    """What one control run produced: the body of ``control_metrics.json`` (JSON-plain up to
    numpy scalars, no wall times), the solve times and wall times (the timing file), and the
    line-up that ran."""

    metrics: dict[str, Any]
    solve_times: dict[str, Any]
    walls: dict[str, float]
    lineup: list[ControllerSpec]


def solve_time_summary(runs: Sequence[Any]) -> dict[str, Any]:
    """Median, p95 and a log-spaced histogram of the per-step wall times, s."""
    s = np.concatenate([r.solve_s[np.isfinite(r.solve_s)] for r in runs])
    edges = np.geomspace(1e-6, 1.0, 61)
    counts, _ = np.histogram(np.clip(s, edges[0], edges[-1]), bins=edges)
    return {
        "n_steps": int(s.size),
        "median_s": float(np.median(s)),
        "p95_s": float(np.percentile(s, 95)),
        "mean_s": float(np.mean(s)),
        "max_s": float(np.max(s)),
        "quantiles_s": {f"p{q}": float(np.percentile(s, q)) for q in (5, 25, 50, 75, 95, 99)},
        "hist_edges_s": edges.tolist(),
        "hist_counts": counts.tolist(),
    }


def _model_role(model: str | None) -> str | None:
    from koopcli.models import MODELS

    return MODELS[model].role if model in MODELS else None


def run_task(
    task: Any,
    models: Mapping[str, Any],
    validation: Validation,
    *,
    write: Callable[[ControllerSpec, dict[str, np.ndarray]], None] | None = None,
    say: Callable[[str], None] = lambda line: None,
) -> Outcome:
    """Draw ``task``'s held-out and tuning tasks, tune its feedback, run every controller of
    the line-up (:func:`~koopcli.control.controllers.lineup`) on the held-out tasks on the
    true plant, score and summarise each, and compare them pairwise.

    ``models``: name -> fitted model with ``B``, in the order of ``control.<name>.models``;
    ``write(spec, arrays)`` gets each controller's artefact arrays as soon as it has run;
    ``say`` the progress lines.
    """
    cfg = task.cfg
    walls: dict[str, float] = {}
    open_loop = {name: task.open_loop(m, validation.x, validation.u, validation.t)
                 for name, m in models.items()}
    held, tuning = task.held_out(), task.tuning()
    note = task.tuning_note()
    tuned = None
    if note is not None:
        say(f"tuning {note}")
        tic = time.perf_counter()
        tuned = task.tune(tuning)
        walls[f"{tuned.key}_tuning_s"] = time.perf_counter() - tic
    specs = lineup(task, models)
    results: dict[str, Any] = {}
    solve_times: dict[str, Any] = {}
    entrants = {}
    every = np.arange(held.n)
    for spec in specs:
        idx = every if spec.tasks is None else np.asarray(spec.tasks, dtype=np.int64)
        say(f"{spec.label} on {idx.size} tasks of {cfg.run_duration} s")
        tic = time.perf_counter()
        runs = task.run_fresh(spec.make, held, idx)
        walls[f"closed_loop_{spec.name}_s"] = time.perf_counter() - tic
        records = [task.score(r, int(i)) for r, i in zip(runs, idx, strict=True)]
        results[spec.name] = {
            "label": spec.label,
            "colour": spec.colour,
            "kind": spec.kind,
            "role": spec.role,
            "model": spec.model,
            "subsets": {
                subset: task.summarise([rec for rec, i in zip(records, idx, strict=True)
                                        if mask[i]])
                for subset, mask in held.subsets.items()},
            "per_task": records,
        }
        solve_times[spec.name] = solve_time_summary(runs)
        entrants[spec.name] = entrant(spec.role, spec.model, _model_role(spec.model), idx,
                                      [rec["success"] for rec in records])
        if write is not None:
            write(spec, task.arrays(runs, held, idx))
    names = [s.name for s in specs]
    by_model = {s.model: s.name for s in specs if s.model is not None}
    metrics = {
        "schema_version": SCHEMA_VERSION,
        "task": task.name,
        "dt": task.dt,
        "n_steps": task.n_steps,
        "confidence": cfg.confidence,
        "models": {n: {"controller": by_model[n], "n_lift": m.n_lift, "open_loop": open_loop[n]}
                   for n, m in models.items()},
        "n_val_runs": int(validation.x.shape[0]),
        "tasks": held.records,
        "order": names,
        "controllers": results,
        "comparisons": compare(names, entrants, cfg.confidence),
        **({} if tuned is None else {tuned.key: tuned.record}),
        **task.metrics_extra(),
    }
    return Outcome(metrics, solve_times, walls, specs)
