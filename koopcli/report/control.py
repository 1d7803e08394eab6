"""Report section "Control through contact", one per control block, for any control task:
from ``koop control``'s artefacts (``data/<name>/control/``, ``control_metrics.json`` read
through its task's schema) and, when this machine recorded them, its solve times.

The section checks that the results are current (params, seed, the entry's trajectories and
models), lets the task draw its own part (``ControlTask.section``: text, figures, tables
built from the typed results), renders the solve-time figure where the task places it,
sets each model's error from measured states (the entry's ``metrics.json``) beside its
closed-loop success with their rank correlation (:func:`accuracy`), and ends with the paired
comparisons of the controllers on the same tasks. Labels and colours come with the results
(set by the controller registry and the task); no controller is named here.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from koopcli.control import section as items
from koopcli.control.schema import ControlResults
from koopcli.control_schema import load_control_metrics
from koopcli.errors import KoopError
from koopcli.io.artefacts import (
    control_dir,
    control_metrics_path,
    model_path,
    read_trajectory_fingerprint,
    timing_path,
    trajectories_path,
)
from koopcli.io.store import open_group
from koopcli.params import Params, dump
from koopcli.report.document import Document
from koopcli.systems import get_task


def _ms(value: float | None) -> str:
    return "n/a" if value is None else f"{value * 1e3:.3g}"


def solve_time_figure(times: Mapping[str, Mapping[str, Any]], labels: Mapping[str, str],
                      colours: Mapping[str, str]) -> Figure:
    """Per-step solve-time histograms (log time axis) of each controller."""
    fig, ax = plt.subplots(figsize=(6.5, 3.4))
    for name, t in times.items():
        edges = np.asarray(t["hist_edges_s"]) * 1e3
        counts = np.asarray(t["hist_counts"], float)
        ax.stairs(counts / max(counts.sum(), 1.0), edges, color=colours.get(name, "k"),
                  label=f"{labels.get(name, name)} (median {_ms(t['median_s'])} ms)")
    ax.set_xscale("log")
    ax.set_xlabel("wall time per control step (ms)")
    ax.set_ylabel("fraction of steps")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def comparison_rows(m: ControlResults, family: str = "family") -> list[list[object]]:
    """One row per paired comparison of ``family`` (``family`` or ``all_pairs``)."""
    labels = m.labels()
    rows: list[list[object]] = []
    for c in getattr(m.comparisons, family):
        rows.append([labels.get(c.a, c.a), labels.get(c.b, c.b), c.contrast, c.n,
                     c.b10, c.b01,
                     "n/a" if c.rate_diff is None else f"{c.rate_diff * 100:+.0f}",
                     f"{c.p_value:.3g}", f"{c.p_holm:.3g}", c.verdict])
    return rows


_COMPARISON_HEADER = ["a", "b", "contrast", "tasks", "only a succeeds", "only b succeeds",
                      "a - b (points)", "p", "p (Holm)", "verdict"]


def comparisons(doc: Document, m: ControlResults) -> None:
    """The declared family of paired comparisons as a table, every pair folded below."""
    conf = m.comparisons.confidence
    doc.paragraph(
        f"Paired comparisons on the same held-out tasks (exact McNemar test on the tasks "
        f"where exactly one of the two succeeds; Holm-corrected over the declared family, "
        f"separated at p < {1 - conf:.2g}): every Koopman MPC against the planner on the "
        f"true model and against the best baseline, and each MPC on a yardstick model "
        f"against the best MPC on a lifted one.")
    if m.comparisons.family:
        doc.table(_COMPARISON_HEADER, comparison_rows(m))
    if m.comparisons.all_pairs:
        doc.details(f"Every pair of controllers ({len(m.comparisons.all_pairs)}, Holm over "
                    "all of them; exploratory)", _COMPARISON_HEADER,
                    comparison_rows(m, "all_pairs"))


def _read_runs(out_dir: Path, names: list[str], control: str, keys: tuple[str, ...]
               ) -> dict[str, dict[str, np.ndarray]]:
    runs = {}
    for name in names:
        art = open_group(out_dir / f"{name}.zarr", "control",
                         f"`koop control --control {control}`")
        runs[name] = {k: art.array(k) for k in keys}
    return runs


def _solve_times(data_dir: Path, control: str, fp: str) -> dict[str, Any]:
    """The recorded solve times of control block ``control``'s run with fingerprint ``fp``,
    or {} (another run, or none)."""
    timing_file = timing_path(data_dir, control, "control")
    if not timing_file.is_file():
        return {}
    try:
        recorded = json.loads(timing_file.read_text())
        if recorded.get("fingerprint") == fp:
            return dict(recorded["solve_times"])
    except (OSError, ValueError, KeyError):
        pass
    return {}


def _stale(params: Params, data_dir: Path, control: str, m: ControlResults) -> str | None:
    """Why the results are not those params.yaml and the artefacts on disk would give."""
    rerun = f"rerun koop control --control {control}"
    known = control in params.top.control
    current = dump(params.control(control)) if known else None
    entry = params.control_entry(control) if known else m.entry
    if m.params != current or m.seed != params.seed or m.entry != entry:
        return (f"Control results are stale (made with other control.{control} params or "
                f"seed than params.yaml holds); {rerun}.")
    trajectories = trajectories_path(data_dir, entry)
    try:
        data_now = read_trajectory_fingerprint(trajectories, entry)
    except KoopError:
        data_now = None
    if m.inputs.get("trajectories") != data_now:
        return (f"Control results are stale (made on other trajectories than "
                f"{trajectories}); {rerun}.")
    for model in m.params["models"]:
        try:
            now = open_group(model_path(data_dir, entry, model), "model", "koop train").attrs
        except KoopError:
            now = {}
        if m.inputs.get(f"model:{model}") != now.get("fingerprint"):
            return (f"Control results are stale (made with another {model} model than "
                    f"data/{entry}/models/{model}.zarr); {rerun}.")
    return None


# --- model accuracy against closed-loop success ----------------------------------------


@dataclass(frozen=True)
class ModelPoint:
    """One Koopman MPC's model: its error from measured states at each horizon (the
    evaluation's mean nRMSE of the pose, ``None`` where not evaluated) and its success."""

    model: str
    controller: str
    errors: dict[str, float | None]
    successes: int
    n_tasks: int

    @property
    def rate(self) -> float:
        return self.successes / self.n_tasks if self.n_tasks else float("nan")


def measured_errors(data_dir: Path, entry: str) -> tuple[list[str], dict[str, dict[str, float]]]:
    """The horizons (``h10``, ...) and each model's mean pose nRMSE from measured states
    (``measured.models.<m>.pose_nrmse.<h>.mean``) of ``data/<entry>/metrics.json``; empty
    where the entry is not evaluated."""
    from koopcli.io.artefacts import metrics_path

    try:
        measured = json.loads(metrics_path(data_dir, entry).read_text())["measured"]
    except (OSError, ValueError, KeyError, TypeError):
        return [], {}
    horizons = [str(h) for h in measured.get("horizons", [])]
    out: dict[str, dict[str, float]] = {}
    for model, block in (measured.get("models") or {}).items():
        nrmse = block.get("pose_nrmse", {}) if isinstance(block, dict) else {}
        out[model] = {h: float(nrmse[h]["mean"]) for h in horizons
                      if isinstance(nrmse.get(h), dict) and nrmse[h].get("mean") is not None}
    return horizons, out


def model_points(m: ControlResults, errors: Mapping[str, Mapping[str, float]],
                 horizons: list[str]) -> list[ModelPoint]:
    """Every Koopman MPC's model with its errors and its success on every task it ran."""
    out = []
    for model, info in m.models.items():
        s = m.controllers[info.controller].subsets["all"]
        out.append(ModelPoint(model, info.controller,
                              {h: errors.get(model, {}).get(h) for h in horizons},
                              s.success.n, s.n_tasks))
    return out


def rank_correlation(points: list[ModelPoint], horizon: str) -> dict[str, Any]:
    """Spearman's rank correlation over models between the error at ``horizon`` and the
    success rate, with its two-sided p (``scipy.stats.spearmanr``); ``None`` where fewer than
    three models have both or either is constant. A model of contact that matters for control
    reads as a negative rho: the lower the error, the more successes."""
    from scipy.stats import spearmanr

    pts = [(p.errors[horizon], p.rate) for p in points if p.errors.get(horizon) is not None]
    if len(pts) < 3 or len({e for e, _ in pts}) < 2 or len({r for _, r in pts}) < 2:
        return {"n": len(pts), "rho": None, "p": None}
    res = spearmanr([e for e, _ in pts], [r for _, r in pts])
    return {"n": len(pts), "rho": float(res.statistic), "p": float(res.pvalue)}


def inversions(points: list[ModelPoint], horizon: str) -> list[tuple[ModelPoint, ModelPoint]]:
    """Pairs (better, worse): ``better`` predicts more accurately at ``horizon`` (by more
    than a tenth) yet succeeds less often than ``worse``, the largest gaps in success
    first."""
    pairs = []
    for a in points:
        for b in points:
            ea, eb = a.errors.get(horizon), b.errors.get(horizon)
            if ea is None or eb is None or a is b:
                continue
            if ea < 0.9 * eb and a.rate < b.rate:
                pairs.append((a, b))
    return sorted(pairs, key=lambda ab: (ab[0].rate - ab[1].rate, ab[0].model, ab[1].model))


def accuracy_figure(points: list[ModelPoint], horizons: list[str], colours: Mapping[str, str]
                    ) -> Figure:
    """Success rate against the error from measured states, one panel per horizon."""
    fig, axes = plt.subplots(1, len(horizons), figsize=(3.6 * len(horizons), 3.4),
                             squeeze=False, sharey=True)
    for ax, h in zip(axes[0], horizons, strict=True):
        for p in points:
            e = p.errors.get(h)
            if e is None:
                continue
            ax.scatter([e], [p.rate * 100], color=colours.get(p.controller, "k"), s=22)
            ax.annotate(p.model, (e, p.rate * 100), fontsize=6, xytext=(3, 2),
                        textcoords="offset points")
        ax.set_xscale("log")
        ax.set_xlabel(f"pose nRMSE from measured states, {h}")
        ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].set_ylabel("closed-loop success (%)")
    fig.tight_layout()
    return fig


def accuracy(doc: Document, m: ControlResults, task: Any,
             runs: Mapping[str, Mapping[str, np.ndarray]],
             times: Mapping[str, Mapping[str, Any]], data_dir: Path) -> None:
    """Each model's error from measured states beside its closed-loop success, their rank
    correlation over models per horizon, and where a more accurate model controls worse,
    the tasks it fails (drawn by the task: ``ControlTask.contrast``)."""
    horizons, errors = measured_errors(data_dir, m.entry)
    points = model_points(m, errors, horizons)
    if len(points) < 2:
        return
    if not horizons:
        doc.paragraph(f"Model accuracy against control: {m.entry} is not evaluated here "
                      f"(data/{m.entry}/metrics.json), so no error from measured states "
                      "stands beside the successes.")
        return
    conf = m.confidence
    from koopcli.stats import wilson_interval

    rows = []
    for p in sorted(points, key=lambda p: (-p.rate, p.model)):
        low, high = wilson_interval(p.successes, p.n_tasks, conf)
        rows.append([p.model, m.controllers[p.controller].kind, m.models[p.model].n_lift,
                     *("n/a" if p.errors[h] is None else f"{p.errors[h]:.4f}"
                       for h in horizons),
                     f"{p.successes}/{p.n_tasks} ({p.rate:.0%} [{low:.0%}, {high:.0%}])"])
    corr = {h: rank_correlation(points, h) for h in horizons}
    said = "; ".join(
        f"{h}: rho = {c['rho']:+.2f} (p = {c['p']:.2g}, {c['n']} models)"
        if c["rho"] is not None else f"{h}: undefined ({c['n']} models with an error, or "
        "a constant column)" for h, c in corr.items())
    doc.paragraph(
        f"Model accuracy against control: each Koopman MPC's model with its error from "
        f"measured states (data/{m.entry}/metrics.json: the mean pose nRMSE over steps "
        f"1..h from states measured along the validation runs, as an MPC uses a model; the "
        f"mean over the model's training seeds where it has several, while each MPC plans "
        f"with seed 0) beside its closed-loop success ({conf:.0%} Wilson interval). "
        f"Spearman rank correlation over models between error and success ({said}): a "
        "negative rho means the more accurate models control better.")
    doc.table(["model", "MPC", "lifted size", *(f"nRMSE {h}" for h in horizons),
               "success"], rows)
    doc.figure(accuracy_figure(points, horizons, m.colours()),
               "Closed-loop success of each Koopman MPC against its model's error from "
               "measured states, per horizon (log scale).")
    h = horizons[len(horizons) // 2]
    pairs = inversions(points, h)
    if not pairs:
        doc.paragraph(f"No model that predicts more accurately ({h}) controls worse than a "
                      "less accurate one.")
        return
    better, worse = pairs[0]
    doc.paragraph(
        f"Where accuracy does not give control ({h}): "
        + "; ".join(f"{a.model} ({a.errors[h]:.4f}, {a.rate:.0%}) below {b.model} "
                    f"({b.errors[h]:.4f}, {b.rate:.0%})" for a, b in pairs[:6])
        + (f" and {len(pairs) - 6} more pairs" if len(pairs) > 6 else "") + ".")
    shared = _discordant(m, better.controller, worse.controller)
    if shared:
        render(doc, m, task.contrast(m, runs, better.controller, worse.controller, shared),
               times)


def _discordant(m: ControlResults, a: str, b: str) -> list[int]:
    """The tasks both ran where ``a`` fails and ``b`` succeeds, in task order."""
    sa, sb = _successes(m, a), _successes(m, b)
    return sorted(i for i in sa if i in sb and not sa[i] and sb[i])


def _successes(m: ControlResults, name: str) -> dict[int, bool]:
    """Held-out task -> success of controller ``name``: by each record's ``task`` where the
    task's schema records it (the peg's), else by position for a controller that ran every
    task (the block's); {} where neither says which tasks it ran."""
    per = m.controllers[name].per_task
    if all(getattr(t, "task", None) is not None for t in per):
        return {int(t.task): bool(t.success) for t in per}
    if len(per) == len(m.tasks):
        return {i: bool(t.success) for i, t in enumerate(per)}
    return {}


def render(doc: Document, m: ControlResults, parts: list[items.Item],
           times: Mapping[str, Mapping[str, Any]]) -> None:
    """Put a task's section ``parts`` into ``doc``."""
    for part in parts:
        if isinstance(part, items.Paragraph):
            doc.paragraph(part.text)
        elif isinstance(part, items.Table):
            doc.table(part.header, part.rows)
        elif isinstance(part, items.Figure):
            doc.figure(part.figure, part.caption)
        elif isinstance(part, items.SolveTimes):
            shown = {n: times[n] for n in m.order if n in times}
            if shown:
                doc.figure(solve_time_figure(shown, m.labels(), m.colours()), part.caption)
            else:
                doc.paragraph("Solve times not recorded on this machine.")
        else:
            raise TypeError(f"a control section holds {type(part).__name__}, not an item of "
                            "koopcli.control.section")


def control_section(doc: Document, params: Params, data_dir: Path, control: str) -> None:
    """The section of control block ``control``, if ``koop control`` has run for it; nothing
    otherwise."""
    path = control_metrics_path(data_dir, control)
    if not path.is_file():
        return
    try:
        m = load_control_metrics(path)
        task = get_task(m.task)
        runs = _read_runs(control_dir(data_dir, control), m.order, control, task.run_keys)
    except (OSError, ValueError, KeyError, KoopError) as exc:
        doc.heading(f"Control through contact: {control}", 3)
        doc.paragraph(f"Control results unreadable ({exc}); rerun koop control --control "
                      f"{control}.")
        return
    doc.heading(f"Control through contact: {control} (task {m.task} on {m.entry})", 3)
    stale = _stale(params, data_dir, control, m)
    if stale is not None:
        doc.paragraph(stale)
        return
    times = _solve_times(data_dir, control, m.fingerprint)
    render(doc, m, task.section(m, runs, times), times)
    accuracy(doc, m, task, runs, times, data_dir)
    comparisons(doc, m)
