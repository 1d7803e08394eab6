"""The report's first answers (issue 32): per entry, each model's error in physical units,
the recommended model for prediction and for control with the rule that picks it, and the
verdicts of the primary comparisons.

Rules, stated in the report:

* *for prediction*: the Koopman model with the lowest from-rest pose nRMSE up to each drop's
  end of task (the headline; ties: the first in study order);
* *for control*: the Koopman model with the lowest pose nRMSE from measured states at the
  longest measured horizon, since a model predictive controller predicts from measured
  states;
* when a yardstick's mean is lower than the recommended model's, the line says so with the
  primary verdict of the pair (separated, at the drop level only, or not separated).

Ranking uses the normalised pose error (one number over states of different units); the table
shows each pose state in its display unit (``Metrics.models[m].pose_units``), so no system
is named here.
"""

from __future__ import annotations

from dataclasses import dataclass

from koopcli.metrics_schema import PAPER_ORDER, TO_END, Comparison, Interval, Metrics
from koopcli.models import MODELS
from koopcli.report.document import Document
from koopcli.report.summary import best_of, oriented, short_verdict
from koopcli.stats import FEW_SEEDS_DF

QUESTION_TITLES = {
    "ordering": "the paper's ordering",
    "refinement": "multi-step fits against their base",
    "yardstick": "the best Koopman model against the yardsticks",
}


def _fmt(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3g}"


def compact_cell(iv: Interval | None) -> str:
    """``mean [low, high]`` and the diverged drops if any; ``n/a`` when not recorded."""
    if iv is None:
        return "n/a"
    text = f"{_fmt(iv.mean)} [{_fmt(iv.ci_low)}, {_fmt(iv.ci_high)}]"
    return text + (f" ({iv.n_diverged} div.)" if iv.n_diverged else "")


def role(s: Metrics, name: str) -> str:
    return MODELS[name].role if name in MODELS else s.models[name].role


def last_measured(s: Metrics) -> str | None:
    """The longest measured horizon key (``h<steps>``) that scored a drop, None when none
    did (a horizon longer than every task window scores nowhere)."""
    scored = [k for k in s.measured.horizons if s.measured.n_drops.get(k, 0) > 0]
    return max(scored, key=lambda k: int(k[1:])) if scored else None


def _rest_error(s: Metrics, name: str) -> dict[str, Interval]:
    model = s.models[name]
    # metrics written before pose_error: the same RMS, with the t interval over drops
    return model.pose_error if model.pose_error is not None else model.pose_rmse


def _measured_error(s: Metrics, name: str, key: str | None) -> dict[str, Interval]:
    table = s.measured.models[name].pose_error if key is not None else None
    return {} if table is None or key is None else table[key]


def answers_table(s: Metrics) -> tuple[list[str], list[list[object]]]:
    """Header and rows: per model its role, seeds and each pose state's RMS error in its
    unit from rest (to the end of the task) and from measured states (the longest horizon).
    Koopman models first, each role sorted by the from-rest headline."""
    units = next(iter(s.models.values())).pose_units if s.models else {}
    key = last_measured(s)

    def rank(name: str) -> tuple[bool, bool, float]:
        mean = s.models[name].pose_nrmse[TO_END].mean
        return role(s, name) != "koopman", mean is None, mean or 0.0

    header = ["model", "role", "seeds",
              *(f"from rest: {p} ({units.get(p, '?')})" for p in s.pose_states)]
    if key is not None:
        header += [f"measured, h = {key[1:]}: {p} ({units.get(p, '?')})" for p in s.pose_states]
    rows: list[list[object]] = []
    for name in sorted(s.models, key=rank):
        rest, measured = _rest_error(s, name), _measured_error(s, name, key)
        row: list[object] = [name, role(s, name), s.models[name].n_members,
                             *(compact_cell(rest.get(p)) for p in s.pose_states)]
        if key is not None:
            row += [compact_cell(measured.get(p)) for p in s.pose_states]
        rows.append(row)
    return header, rows


@dataclass(frozen=True)
class Pick:
    """A recommended model: the best Koopman model of one horizon family and the best
    yardstick when it has a lower mean (with the primary record of the pair)."""

    model: str | None
    mean: Interval | None
    beaten_by: str | None
    record: Comparison | None


def pick(means: dict[str, Interval], records: list[Comparison]) -> Pick:
    """The lowest-mean Koopman model of ``means`` (model -> headline interval) and the
    yardstick with a lower mean than it, if any."""
    flat = {m: iv.mean for m, iv in means.items()}
    names = list(means)
    best = best_of(flat, [m for m in names if m in MODELS and MODELS[m].role == "koopman"])
    if best is None:
        return Pick(None, None, None, None)
    yard = best_of(flat, [m for m in names if m in MODELS and MODELS[m].role == "yardstick"])
    below = (yard is not None and flat[yard] is not None and flat[best] is not None
             and flat[yard] < flat[best])  # type: ignore[operator]
    if not below:
        return Pick(best, means[best], None, None)
    match = [r for r in records if {r.model_a, r.model_b} == {best, yard}]
    return Pick(best, means[best], yard, match[0] if match else None)


def _states(s: Metrics, errors: dict[str, Interval]) -> str:
    units = next(iter(s.models.values())).pose_units
    parts = [f"{p} {_fmt(errors[p].mean)} {units.get(p, '')}".rstrip() for p in s.pose_states
             if p in errors]
    return ", ".join(parts)


def _beaten(choice: Pick, records: list[Comparison], means: dict[str, Interval]) -> str:
    if choice.beaten_by is None or choice.model is None:
        return ""
    y = choice.beaten_by
    d = oriented(records, choice.model, y)
    verdict = "not compared" if d is None else short_verdict(d)
    if d is not None and d.separated and d.mean > 0:
        lead = f"the yardstick {y} beats every Koopman model"
    elif d is not None and d.drop_separated and d.mean > 0:
        lead = f"the yardstick {y} beats every Koopman model at the drop level"
    else:
        lead = f"the yardstick {y} has a lower mean than every Koopman model"
    return f" But {lead} ({_fmt(means[y].mean)}; {verdict})."


def recommendation_lines(s: Metrics, entry: str) -> list[tuple[str, str]]:
    """The models recommended for prediction and for control, each with its rule, its error
    and whether a yardstick does better: ``(line, "rest" | "measured")``."""
    lines: list[tuple[str, str]] = []
    rest_means = {m: b.pose_nrmse[TO_END] for m, b in s.models.items()}
    rest = pick(rest_means, s.comparisons[TO_END])
    if rest.model is not None and rest.mean is not None:
        lines.append((
            f"{entry}, for prediction: {rest.model}, the lowest from-rest error among the "
            f"Koopman models (pose nRMSE to the end of the task {compact_cell(rest.mean)}; "
            f"{_states(s, _rest_error(s, rest.model))})."
            + _beaten(rest, s.comparisons[TO_END], rest_means), "rest"))
    key = last_measured(s)
    if key is not None:
        means = {m: b.pose_nrmse[key] for m, b in s.measured.models.items()}
        ctl = pick(means, s.measured.comparisons[key])
        if ctl.model is not None and ctl.mean is not None:
            states = _states(s, _measured_error(s, ctl.model, key))
            lines.append((
                f"{entry}, for control: {ctl.model}, the lowest error from measured states "
                f"among the Koopman models, as an MPC predicts (pose nRMSE at h = {key[1:]} "
                f"steps {compact_cell(ctl.mean)}{'; ' + states if states else ''})."
                + _beaten(ctl, s.measured.comparisons[key], means), "measured"))
    return lines


def primary_lines(entry: str, records: list[Comparison], where: str) -> list[str]:
    """One line per question of the primary family of one horizon: each pair's short
    verdict, oriented as declared (``model_a`` of the question first)."""
    primary = [r for r in records if r.primary]
    if not primary:
        return []
    size = primary[0].family_size
    lines = []
    for question, title in QUESTION_TITLES.items():
        pairs = [r for r in primary if r.question == question]
        if not pairs:
            continue
        if question == "ordering":  # left to right, as the paper states it
            pairs.sort(key=lambda r: min(PAPER_ORDER.index(m) for m in (r.model_a, r.model_b)))
        verdicts = []
        for r in pairs:
            a, b = _declared_order(r)
            d = oriented(records, a, b)
            if d is not None:
                verdicts.append(short_verdict(d))
        lines.append(f"{entry}, {where}, {title}: " + "; ".join(verdicts)
                     + f" (Holm over the {size} primary pairs).")
    return lines


def _declared_order(r: Comparison) -> tuple[str, str]:
    """The pair as its question reads: refined - base, best Koopman - yardstick, the paper's
    ordering left to right."""
    a, b = r.model_a, r.model_b
    swap = {
        "refinement": b in MODELS and MODELS[b].refines == a,
        "yardstick": a in MODELS and MODELS[a].role == "yardstick",
        "ordering": a in PAPER_ORDER and b in PAPER_ORDER
        and PAPER_ORDER.index(a) > PAPER_ORDER.index(b),
    }.get(r.question or "", False)
    return (b, a) if swap else (a, b)


def answers_section(doc: Document, entries: list[tuple[str, Metrics, dict[str, str]]]) -> None:
    """Per entry ``(entry, metrics, anchors)``: the table in physical units, then the
    recommended models and the primary verdicts, each linked to its evidence (``anchors``:
    ``rest_pairs``, ``measured_pairs``, ``rest_table``)."""
    doc.paragraph(
        "RMS error per pose state in its unit: mean over validation drops [interval over "
        "drops; with several seeds, over seeds and drops], ranked by the pose nRMSE."
    )
    for entry, s, anchors in entries:
        doc.heading(f"{entry}: error in physical units", 3, anchor=f"answers-{entry}")
        header, rows = answers_table(s)
        doc.table(header, rows)
        if any(m.pose_error is None for m in s.models.values()):
            doc.paragraph("n/a: this metrics.json predates the errors in physical units from "
                          "measured states (from rest: the t interval over drops); rerun "
                          f"`koop evaluate --system {entry}` for them.")
        rest, measured = anchors.get("rest_pairs", ""), anchors.get("measured_pairs", "")
        links = [(line, anchors.get("rest_table", rest) if kind == "rest" else measured or rest)
                 for line, kind in recommendation_lines(s, entry)]
        links += [(line, rest) for line in primary_lines(
            entry, s.comparisons[TO_END], "from rest to the end of the task")]
        key = last_measured(s)
        if key is not None:
            links += [(line, measured or rest) for line in primary_lines(
                entry, s.measured.comparisons[key], f"from measured states at h = {key[1:]}")]
        if links:
            doc.links(links)
    doc.paragraph(
        "How to read: from rest, each model predicts each validation drop from its first "
        "state up to the end of the task; from measured states, h steps ahead of states "
        "measured along each drop (as a model predictive controller uses a model), at the "
        "longest horizon scored. The recommendations follow stated rules: for prediction the "
        "Koopman model with the lowest from-rest pose nRMSE, for control the one with the "
        "lowest pose nRMSE from measured states; a yardstick with a lower mean is named with "
        "the verdict of its primary comparison. Primary comparisons are declared per horizon "
        "before the numbers are read (the paper's ordering, each multi-step fit against its "
        "base, the best Koopman model against every yardstick) and Holm-adjusted among "
        "themselves; every other pair is secondary evidence in the entry's sections. \"=\": "
        "equal within numerical tolerance (\"= base\": a multi-step fit that returned its "
        "base). Few seeds (a two-level interval with under "
        f"{FEW_SEEDS_DF:g} degrees of freedom): the drop-level verdict is given too, a "
        "paired t over drops of the seed-mean errors, which holds for these trained models, "
        "not for the training procedure."
    )
