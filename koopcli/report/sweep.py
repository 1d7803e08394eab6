"""The sweep figure (error vs lifted dimension) and the report's "Sweeps" section.

Both take a :class:`koopcli.sweep_model.Summary` (``data/sweeps/<name>/summary.json``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from koopcli.report import figures as figs  # noqa: E402
from koopcli.report.document import Document  # noqa: E402

if TYPE_CHECKING:
    from koopcli.sweep_model import Row, Summary


def _key(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=repr)


def _short(param: str) -> str:
    return param.rsplit(".", 1)[-1]


def plotted_models(summary: Summary) -> list[str]:
    """Models whose lifted dimension changes across the sweep, or, if none does (an
    eps-only sweep), every model with a lift."""
    lifts: dict[str, set[int]] = {}
    for r in summary.rows:
        if r.n_lift is not None and r.mean is not None:
            lifts.setdefault(r.model, set()).add(r.n_lift)
    varying = [m for m, v in lifts.items() if len(v) > 1]
    return sorted(varying or lifts)


def line_params(rows: Sequence[Row], swept: Sequence[str]) -> list[str]:
    """The swept params that label the lines of one model's panel: all but those that
    move together with the lifted dimension (one value per n_lift and vice versa, e.g.
    ``n_centers`` against ``n_lift = n_centers + n_state + 1``)."""
    out = []
    for p in swept:
        pairs = {(r.n_lift, _key(r.params.get(p))) for r in rows}
        lifts = {a for a, _ in pairs}
        values = {b for _, b in pairs}
        if not (len(lifts) > 1 and len(pairs) == len(lifts) == len(values)):
            out.append(p)
    return out


def error_vs_lift(summary: Summary) -> Figure:
    """One panel per model: the headline error against the lifted dimension with its
    interval as error bars, one line per value of the other swept params."""
    models = plotted_models(summary)
    n = max(1, len(models))
    fig, axes = plt.subplots(1, n, figsize=(4.4 * n, 3.8), squeeze=False)
    markers = ("o", "s", "^", "D", "v", "P", "X", "*")
    for ax, model in zip(axes[0], models, strict=False):
        rows = [r for r in summary.rows if r.model == model and r.n_lift is not None
                and r.mean is not None]
        by = line_params(rows, summary.swept)
        groups: dict[str, list[Row]] = {}
        for r in rows:
            groups.setdefault(_key([r.params.get(p) for p in by]), []).append(r)
        for k, (label, grp) in enumerate(sorted(groups.items())):
            grp.sort(key=lambda r: r.n_lift or 0)
            x = np.array([r.n_lift for r in grp], dtype=float)
            y = np.array([r.mean for r in grp], dtype=float)
            lo = np.array([np.nan if r.ci_low is None else r.ci_low for r in grp])
            hi = np.array([np.nan if r.ci_high is None else r.ci_high for r in grp])
            err = np.vstack([np.clip(y - lo, 0, None), np.clip(hi - y, 0, None)])
            values = json.loads(label)
            text = ", ".join(f"{_short(p)}={v}" for p, v in zip(by, values, strict=True))
            ax.errorbar(x, y, yerr=np.nan_to_num(err), marker=markers[k % len(markers)],
                        ms=4, capsize=3, lw=1.2, label=text or model,
                        color=None if len(groups) > 1 else figs.colour(model))
        ax.set_yscale("log")
        ax.set_xlabel("lifted dimension n_lift")
        ax.set_ylabel(f"{summary.metric}, {summary.horizon} (-)")
        ax.set_title(model, fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    level = f"{summary.confidence:.0%} " if summary.confidence else ""
    fig.suptitle(f"sweep {summary.name} ({summary.entry})\nmean over validation drops, "
                 f"{level}interval", fontsize=9)
    fig.tight_layout()
    return fig


def _fmt(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.3g}"


def sweep_section(doc: Document, summaries: Sequence[Summary]) -> None:
    """The report's "Sweeps": per sweep, the figure and the table with intervals."""
    doc.heading("Sweeps")
    doc.paragraph(
        "DVC experiment sweeps collected by `koop sweep-report` (docs/sweeps.md) from "
        "data/sweeps/<name>/summary.json; each experiment is one full `dvc exp run`."
    )
    for s in summaries:
        doc.heading(f"Sweep {s.name}: {s.entry}, {', '.join(s.swept) or 'no param changed'}",
                    3)
        doc.figure(
            error_vs_lift(s),
            f"Sweep {s.name}: {s.metric} at {s.horizon} on {s.entry} against the lifted "
            "dimension, mean over validation drops with its interval, per model and per "
            "value of the other swept params.",
        )
        plotted = set(plotted_models(s))
        rows = [[r.model, r.experiment, *(r.params.get(p) for p in s.swept),
                 "-" if r.n_lift is None else r.n_lift,
                 f"{_fmt(r.mean)} [{_fmt(r.ci_low)}, {_fmt(r.ci_high)}]"
                 + (f" seeds {_fmt(r.seed_low)}-{_fmt(r.seed_high)}"
                    if r.n_members > 1 and r.seed_low != r.seed_high else "")]
                for r in s.rows if r.model in plotted]
        doc.table(["model", "experiment", *(_short(p) for p in s.swept), "lifted dim",
                   f"{s.metric}, {s.horizon}"], rows)
        if s.skipped:
            doc.paragraph("Left out: " + "; ".join(f"{k['name']} ({k['reason']})"
                                                   for k in s.skipped) + ".")
