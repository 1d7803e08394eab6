"""Report section "Control through contact", for any control task: from ``koop control``'s
artefacts (``data/<entry>/control/``, ``control_metrics.json`` read through its task's
schema) and, when this machine recorded them, its solve times.

The section checks that the results are current (params, seed, trajectories, models), lets
the task draw its own part (``ControlTask.section``: text, figures, tables built from the
typed results), renders the solve-time figure where the task places it, and ends with the
paired comparisons of the controllers on the same tasks. Labels and colours come with the
results (set by the controller registry and the task); no controller is named here.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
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


def _read_runs(out_dir: Path, names: list[str], entry: str, keys: tuple[str, ...]
               ) -> dict[str, dict[str, np.ndarray]]:
    runs = {}
    for name in names:
        art = open_group(out_dir / f"{name}.zarr", "control", f"`koop control --system {entry}`")
        runs[name] = {k: art.array(k) for k in keys}
    return runs


def _solve_times(data_dir: Path, entry: str, fp: str) -> dict[str, Any]:
    """The recorded solve times of the run with fingerprint ``fp``, or {} (another run, or
    none)."""
    timing_file = timing_path(data_dir, entry, "control")
    if not timing_file.is_file():
        return {}
    try:
        recorded = json.loads(timing_file.read_text())
        if recorded.get("fingerprint") == fp:
            return dict(recorded["solve_times"])
    except (OSError, ValueError, KeyError):
        pass
    return {}


def _stale(params: Params, data_dir: Path, entry: str, m: ControlResults) -> str | None:
    """Why the results are not those params.yaml and the artefacts on disk would give."""
    rerun = f"rerun koop control --system {entry}"
    current = dump(params.control(entry)) if entry in params.top.control else None
    if m.params != current or m.seed != params.seed:
        return (f"Control results are stale (made with other control.{entry} params or seed "
                f"than params.yaml holds); {rerun}.")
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


def control_section(doc: Document, params: Params, data_dir: Path, entry: str) -> None:
    """The section, if ``koop control`` has run for ``entry``; nothing otherwise."""
    path = control_metrics_path(data_dir, entry)
    if not path.is_file():
        return
    doc.heading("Control through contact", 3)
    try:
        m = load_control_metrics(path)
        task = get_task(m.task)
        runs = _read_runs(control_dir(data_dir, entry), m.order, entry, task.run_keys)
    except (OSError, ValueError, KeyError, KoopError) as exc:
        doc.paragraph(f"Control results unreadable ({exc}); rerun koop control --system {entry}.")
        return
    stale = _stale(params, data_dir, entry, m)
    if stale is not None:
        doc.paragraph(stale)
        return
    times = _solve_times(data_dir, entry, m.fingerprint)
    render(doc, m, task.section(m, runs, times), times)
    comparisons(doc, m)
