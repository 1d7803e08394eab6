"""The report's overview: the answers first (issue 32: per entry the error in physical units,
the recommended models and the primary verdicts, ``report.answers``), then the study's
questions (issue 20), one verdict line each with its interval and a link to the evidence,
then a table of contents.

Questions: the paper's ordering combined < dkn < rbf; the Koopman models against the
yardsticks, from rest and from measured states; the task outcomes; control. The verdicts are
computed from the same records the sections show, so the overview cannot disagree with them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from koopcli.io.artefacts import control_metrics_path
from koopcli.metrics_schema import TO_END, Comparison, Interval, TaskOutcomes
from koopcli.models import MODELS
from koopcli.report.answers import answers_section
from koopcli.report.bilinear import bilinear_lines
from koopcli.report.context import SystemContext
from koopcli.report.document import Document
from koopcli.report.measured import steps
from koopcli.report.peg import OUTCOME_REFERENCE
from koopcli.report.summary import (
    CLAIM,
    best_of,
    claim_verdict,
    interval_text,
    oriented,
    verdict_text,
)


@dataclass
class Evidence:
    """One evaluated entry and the anchors of its sections (``rest_pairs``, ``measured_pairs``,
    ``outcomes``, ...)."""

    ctx: SystemContext
    anchors: dict[str, str] = field(default_factory=dict)


def _roles(names: list[str], role: str) -> list[str]:
    return [n for n in names if n in MODELS and MODELS[n].role == role]


def ordering_line(entry: str, records: list[Comparison], where: str) -> str:
    parts = []
    for a, b in zip(CLAIM[:-1], CLAIM[1:], strict=True):
        d = oriented(records, a, b)
        if d is not None:
            parts.append(f"{a} - {b} = {interval_text(d)}")
    return (f"{entry}, {where}: the paper's ordering {' < '.join(CLAIM)} "
            f"{claim_verdict(records)} ({'; '.join(parts)}).")


def versus_line(entry: str, means: dict[str, Interval], records: list[Comparison],
                where: str) -> str | None:
    """The best Koopman model against the best yardstick at one horizon."""
    names = list(means)
    flat = {m: means[m].mean for m in names}
    best_k = best_of(flat, _roles(names, "koopman"))
    best_y = best_of(flat, _roles(names, "yardstick"))
    if best_k is None or best_y is None:
        return None
    d = oriented(records, best_k, best_y)
    if d is None:
        return None
    return (f"{entry}, {where}: best Koopman model {best_k} ({flat[best_k]:.3g}) vs best "
            f"yardstick {best_y} ({flat[best_y]:.3g}): {best_k} - {best_y} = "
            f"{interval_text(d)}, {verdict_text(d)}.")


def outcome_line(entry: str, outcomes: dict[str, TaskOutcomes]) -> str | None:
    koopman = _roles(list(outcomes), "koopman")
    if not koopman:
        return None
    best = max(koopman, key=lambda m: outcomes[m].accuracy)
    o = outcomes[best]
    span = ("" if o.accuracy_low is None or o.accuracy_high is None
            else f" (members {o.accuracy_low:.2f}-{o.accuracy_high:.2f})")
    ref = outcomes.get(OUTCOME_REFERENCE)
    ref_text = "" if ref is None else f", {OUTCOME_REFERENCE} {ref.accuracy:.2f}"
    beats = "beats" if o.accuracy > o.base_rate else "does not beat"
    return (f"{entry}: best Koopman outcome accuracy {best} {o.accuracy:.2f}{span}, base rate "
            f"{o.base_rate:.2f}{ref_text}: it {beats} the base rate; depth MAE "
            f"{'n/a' if o.depth_mae_mm is None else f'{o.depth_mae_mm:.2g} mm'}.")


def _mm(iv: dict[str, Any]) -> str:
    return f"{iv['mean'] * 1e3:.3g} [{iv['low'] * 1e3:.3g}, {iv['high'] * 1e3:.3g}] mm"


def _rate(iv: dict[str, Any]) -> str:
    return f"{iv['rate']:.0%} [{iv['low']:.0%}, {iv['high']:.0%}]"


def peg_control_line(entry: str, subsets: dict[str, Any], labels: dict[str, str],
                     koopman: list[str]) -> str:
    """Insertion rate (Wilson intervals over the same tasks) of the best Koopman MPC, then of
    the controllers that are not Koopman MPC."""
    best = max(koopman, key=lambda n: subsets[n]["success"]["rate"])
    level = sum(subsets[n]["success"]["rate"] == subsets[best]["success"]["rate"]
                for n in koopman)
    others = [n for n in subsets if n not in koopman]
    parts = [f"{labels[n]} {_rate(subsets[n]['success'])}, wedged "
             f"{subsets[n]['wedged']['n']}" for n in [best, *others]]
    return (f"{entry}: tasks inserted, best Koopman MPC first ({level} of the "
            f"{len(koopman)} Koopman MPCs reach its rate; Wilson intervals over "
            f"{subsets[best]['n_tasks']} tasks): " + "; ".join(parts) + ".")


def control_line(entry: str, data_dir: Path) -> str | None:
    """Closed-loop final error (a tracking task: its summaries hold ``final_error``) or
    insertion rate (an insertion: ``wedged``) of the best Koopman MPC against the other
    controllers (all tasks), from control block ``entry``'s control_metrics.json; ``None``
    for a task with neither (its own report section speaks for it)."""
    try:
        m = json.loads(control_metrics_path(data_dir, entry).read_text())
        subsets = {n: c["subsets"]["all"] for n, c in m["controllers"].items()}
        labels = {n: c.get("label", n) for n, c in m["controllers"].items()}
    except (OSError, ValueError, KeyError, TypeError):
        return None
    koopman = [n for n in subsets if n.startswith("koopman_mpc_")]
    if not koopman:
        return None
    first = subsets[koopman[0]]
    if "wedged" in first:  # an insertion (the peg's tasks)
        return peg_control_line(entry, subsets, labels, koopman)
    if "final_error" not in first:  # a task this line does not know: its section speaks
        return None
    # the RMS over a run is mostly the initial offset, the same for every controller: the
    # final error tells them apart
    best = min(koopman, key=lambda n: subsets[n]["final_error"]["mean"])
    others = [n for n in subsets if n not in koopman]
    parts = [f"{labels[n]} {_mm(subsets[n]['final_error'])}, success "
             f"{subsets[n]['success']['rate']:.0%}" for n in [best, *others]]
    return (f"{entry}: closed-loop final position error over all tasks, best Koopman MPC "
            "first (t intervals over tasks): " + "; ".join(parts) + ".")


def overview(evidence: list[Evidence], controls: dict[str, str], data_dir: Path,
             taken: set[str]) -> Document:
    """The overview blocks, to be inserted at the top of the report (``taken``: the anchors
    the body already uses)."""
    doc = Document("overview", anchors=set(taken))
    doc.heading("Overview: answers in physical units", 2, anchor="overview")
    answers_section(doc, [(ev.ctx.entry, ev.ctx.summary, ev.anchors) for ev in evidence
                          if ev.ctx.summary is not None and ev.ctx.results])
    doc.heading("The study's questions", 3, anchor="questions")
    doc.paragraph(
        "One verdict line per question and entry, with its interval; the link leads to the "
        "evidence. Separated means: after Holm's correction within the horizon's primary "
        "family (the paper's ordering, multi-step fits against their base, the best Koopman "
        "model against each yardstick; see each entry's paired differences for the rule). "
        "Errors are pose normalised RMS."
    )
    questions: list[tuple[str, list[tuple[str, str]]]] = [
        ("1. Does the paper's ordering combined < dkn < rbf hold?", []),
        ("2. Do the Koopman models beat the yardsticks, predicting from rest?", []),
        ("3. ... and predicting from measured states (as a controller uses them)?", []),
        ("4. Do the models get the task's outcome right?", []),
        ("5. Does Koopman MPC control through contact?", []),
        ("6. Do inputs acting through the lift (bilinear models) predict better than a "
         "linear B?", []),
    ]
    for ev in evidence:
        s = ev.ctx.summary
        if s is None or not ev.ctx.results:
            continue
        names = list(s.models)
        rest, ms = ev.anchors.get("rest_pairs", ""), ev.anchors.get("measured_pairs", "")
        if all(c in names for c in CLAIM):
            questions[0][1].append((ordering_line(ev.ctx.entry, s.comparisons[TO_END],
                                                  "from rest, to the end of the task"), rest))
        line = versus_line(ev.ctx.entry, {m: b.pose_nrmse[TO_END] for m, b in s.models.items()},
                           s.comparisons[TO_END], "from rest, to the end of the task")
        if line:
            questions[1][1].append((line, rest))
        if s.measured.horizons:
            last = max(s.measured.horizons, key=steps)
            where = f"from measured states, h = {steps(last)} steps"
            line = versus_line(ev.ctx.entry,
                               {m: b.pose_nrmse[last] for m, b in s.measured.models.items()},
                               s.measured.comparisons[last], where)
            if line:
                questions[2][1].append((line, ms))
            if all(c in names for c in CLAIM):
                questions[0][1].append((ordering_line(ev.ctx.entry,
                                                      s.measured.comparisons[last], where), ms))
        outcomes = {m: b.outcomes for m, b in s.models.items()
                    if isinstance(b.outcomes, TaskOutcomes)}
        line = outcome_line(ev.ctx.entry, outcomes) if outcomes else None
        if line:
            questions[3][1].append((line, ev.anchors.get("outcomes", rest)))
        for line in bilinear_lines(s):
            questions[5][1].append((line, ev.anchors.get("bilinear", rest)))
    for entry, anchor in controls.items():
        line = control_line(entry, data_dir)
        if line:
            questions[4][1].append((line, anchor))
    for question, lines in questions:
        doc.paragraph(question)
        if lines:
            doc.links(lines)
        else:
            doc.paragraph("Not evaluated in this study (no entry has the models or artefacts).")
    doc.heading("Contents", 2, anchor="contents")
    doc.contents()
    return doc
