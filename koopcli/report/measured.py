"""Report section "From measured states": every model predicting h steps ahead from states
measured inside each drop (``metrics["measured"]``, ``koopcli.stages.measured``), as an MPC
uses a model; the from-rest figure stays the headline."""

from __future__ import annotations

from koopcli.metrics_schema import Interval, Metrics
from koopcli.models import MODELS
from koopcli.report import figures as figs
from koopcli.report.document import Document
from koopcli.report.pairwise import pairwise_section


def steps(key: str) -> int:
    """Model steps of a horizon key ``h<steps>``."""
    return int(key[1:])


def interval_cell(s: Interval) -> str:
    """``mean [ci]``, the seed range when seeds differ, and the diverged drops if any."""
    text = f"{_fmt(s.mean)} [{_fmt(s.ci_low)}, {_fmt(s.ci_high)}]"
    if s.seed_low is not None and s.seed_high is not None and s.seed_high != s.seed_low:
        text += f" seeds {_fmt(s.seed_low)}-{_fmt(s.seed_high)}"
    if s.n_diverged:
        text += f" ({s.n_diverged} diverged)"
    return text


def measured_label(key: str) -> str:
    return f"h = {steps(key)} steps from measured"


def _fmt(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3g}"


def measured_table(summary: Metrics) -> tuple[list[str], list[list[object]]]:
    """Header and rows (model, role, one ``mean [ci]`` per horizon), sorted by the mean at
    the longest horizon (models with no mean there last)."""
    ms = summary.measured
    keys = ms.horizons
    last = max(keys, key=steps)

    def rank(name: str) -> tuple[bool, float]:
        mean = ms.models[name].pose_nrmse[last].mean
        return mean is None, mean or 0.0

    rows: list[list[object]] = [
        [name, MODELS[name].role if name in MODELS else summary.models[name].role,
         *(interval_cell(ms.models[name].pose_nrmse[k]) for k in keys)]
        for name in sorted(ms.models, key=rank)
    ]
    header = ["model", "role",
              *(f"h = {steps(k)} steps ({ms.n_drops[k]} drops, {ms.n_scored[k]} starts)"
                for k in keys)]
    return header, rows


def measured_section(doc: Document, summary: Metrics, entry: str,
                     window: str) -> dict[str, str]:
    """The section; returns the anchors of its table and of its pairwise matrix."""
    ms = summary.measured
    anchor = doc.heading("From measured states", 3)
    keys = ms.horizons
    if not keys or not ms.models:
        doc.paragraph("No prediction from measured states was scored for this entry.")
        return {"table": anchor}
    doc.paragraph(
        f"As a model predictive controller uses a model: the state is measured at a start "
        f"drawn inside a drop ({ms.starts_per_drop} starts per drop, up to where the from-rest "
        f"score stops, {window}; {ms.n_pairs} (drop, start) pairs), lifted, and predicted h "
        f"steps ahead (with the recorded inputs, for a model with B). A horizon is scored "
        f"from a start only where it ends inside the drop's task window; per drop the mean "
        f"over its scored starts is the unit, so the interval is over drops (the header says "
        f"how many drops and starts each horizon scored). "
        f"Pose normalised RMS error over steps 1..h, mean over drops with its "
        f"{summary.confidence:.0%} t interval; sorted by the longest horizon. The from-rest "
        f"figure above stays the paper's headline."
    )
    header, rows = measured_table(summary)
    doc.table(header, rows)
    series = {}
    for name, model in ms.models.items():
        ivs = [model.pose_nrmse[k] for k in sorted(keys, key=steps)]
        series[name] = ([steps(k) for k in sorted(keys, key=steps)], [s.mean for s in ivs],
                        [s.ci_low for s in ivs], [s.ci_high for s in ivs])
    doc.figure(
        figs.error_vs_horizon(series, summary.dt_model, summary.confidence,
                              f"{entry}: from measured states"),
        f"{entry}: pose normalised RMS error from measured states against the horizon, one "
        f"line per model with its {summary.confidence:.0%} band over drops; yardsticks dashed.",
    )
    last = max(keys, key=steps)
    matrix = pairwise_section(
        doc, "Paired differences from measured states", ms.comparisons,
        {m: v.pose_nrmse for m, v in ms.models.items()}, measured_label, f"{entry}: from measured "
        "states", last,
    )
    return {"table": anchor, "pairs": matrix}
