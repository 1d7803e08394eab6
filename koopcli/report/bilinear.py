"""Inputs through the lift (issue 22): each linear-B model beside its bilinear form
(``<base>_bl``, from ``ModelSpec.refines``), the re-lifted diagnostic, and the verdicts
against DMDc and between the best of each kind, all from ``metrics.json``."""

from __future__ import annotations

from koopcli.metrics_schema import TO_END, Metrics, Relifted
from koopcli.models import MODELS, bilinear_name, yardstick
from koopcli.report.document import Document
from koopcli.report.measured import interval_cell
from koopcli.report.summary import difference_cells

DMD = yardstick("linear")
"""The linear yardstick on [x, 1] (``dmd``) that every lifted model with inputs is held
against."""


def bilinear_pairs(names: list[str]) -> list[tuple[str, str]]:
    """``(base, base_bl)`` for every bilinear model in ``names`` whose base is there too."""
    return [(MODELS[m].refines, m) for m in names  # type: ignore[misc]
            if m in MODELS and MODELS[m].refines is not None
            and m == bilinear_name(MODELS[m].refines) and MODELS[m].refines in names]


def _relift_cell(r: Relifted | None) -> str:
    if r is None or r.mean is None:
        return "n/a"
    if abs(r.mean) > 1e3:
        return f"diverges (mean {r.mean:.2g})"
    return f"{r.mean:.3g} [{r.ci_low:.3g}, {r.ci_high:.3g}]"


def _best(summary: Metrics, names: list[str]) -> str | None:
    scored = [(summary.models[n].pose_nrmse[TO_END].mean, n) for n in names
              if summary.models[n].pose_nrmse[TO_END].mean is not None]
    return min(scored)[1] if scored else None


def bilinear_lines(summary: Metrics) -> list[str]:
    """The two verdicts of the section: the best bilinear model against DMDc, and against
    the best linear-B Koopman model (from rest, to the end of the task)."""
    pairs = bilinear_pairs(list(summary.models))
    koopman = [bl for _, bl in pairs if MODELS[bl].role == "koopman"]
    linear = [b for b, bl in pairs if MODELS[b].role == "koopman"]
    best_bl, best_lin = _best(summary, koopman), _best(summary, linear)
    records = summary.comparisons[TO_END]
    lines = []
    if best_bl is not None and DMD in summary.models:
        diff, verdict = difference_cells(records, best_bl, DMD)
        lines.append(f"{summary.entry}: the best bilinear model {best_bl} against DMDc ({DMD}): "
                     f"{best_bl} - {DMD} = {diff}; {verdict}.")
    if best_bl is not None and best_lin is not None:
        diff, verdict = difference_cells(records, best_bl, best_lin)
        lines.append(f"{summary.entry}: the best bilinear model {best_bl} against the best "
                     f"linear-B model {best_lin}: {best_bl} - {best_lin} = {diff}; {verdict}.")
    return lines


def bilinear_rows(summary: Metrics) -> tuple[list[str], list[list[object]]]:
    records = summary.comparisons[TO_END]
    rows: list[list[object]] = []
    for base, bl in bilinear_pairs(list(summary.models)):
        rows.append([
            base, interval_cell(summary.models[base].pose_nrmse[TO_END]),
            _relift_cell(summary.relifted.get(base)),
            bl, interval_cell(summary.models[bl].pose_nrmse[TO_END]),
            *difference_cells(records, bl, base),
            *(difference_cells(records, bl, DMD) if DMD in summary.models
              and bl != bilinear_name(DMD)
              else ("", "")),
        ])
    header = ["linear B", "from rest to end", "re-lifted (diagnostic)", "bilinear",
              "from rest to end", "bilinear - linear B", "verdict", f"bilinear - {DMD}",
              "verdict"]
    return header, rows


def bilinear_section(doc: Document, summary: Metrics) -> str | None:
    """The section, or ``None`` when the entry has no bilinear models."""
    header, rows = bilinear_rows(summary)
    if not rows:
        return None
    anchor = doc.heading("Inputs through the lift: linear B against bilinear", 3)
    doc.paragraph(
        "EDMDc's z+ = K z + B u moves every lifted state by the same B u; the bilinear form "
        "z+ = K z + B u + sum_i u_i N_i z lets a force act on each observable as it does "
        "through the lift's gradient. Each bilinear model keeps its base's lift (for the deep "
        "models, the learned observables) and fits [K B N] by least squares, or N alone to the "
        "base's one-step residual, with the input term scaled (alpha in [0, 1]) by training "
        "rollouts (fit_info records which). Pose nRMSE from rest to the end of the task, mean "
        f"[{summary.confidence:.0%} interval]; differences are paired over the same drops. "
        "The re-lifted column is a diagnostic, not a Koopman model: the linear-B model stepped "
        "from lift(x) of its own prediction at every step, which shows how much of its error "
        "the state-independent B explains."
    )
    doc.table(header, rows)
    for line in bilinear_lines(summary):
        doc.paragraph(line)
    return anchor
