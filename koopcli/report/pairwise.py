"""Paired comparisons in the report: the rule in words, one matrix figure per horizon group
(from rest, from measured states), the pairs Holm's correction unseparated, a folded table
of every pair (primary and secondary), and prose only for the primary questions (the paper's
ordering; each Koopman model against the best yardstick)."""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from koopcli.metrics_schema import Comparison, Interval
from koopcli.models import MODELS
from koopcli.report import figures as figs
from koopcli.report.document import Document
from koopcli.report.summary import (
    CLAIM,
    best_of,
    claim_sentence,
    short_verdict,
    to_diff,
    verdict_text,
    versus_sentence,
)
from koopcli.report.verdicts import seed_note
from koopcli.stats import EQUAL_RTOL, FEW_SEEDS_DF, few_seeds


def rule_paragraph(confidence: float, unit: str = "drops") -> str:
    """How a pair is judged (``koopcli.stats``), in words."""
    alpha = 1.0 - confidence
    return (
        f"Each pair: the mean over {unit} of (error of a - error of b), every model scored on "
        f"the same {unit}, each model's per-drop errors averaged over its training seeds "
        "first. A drop on which a model diverged is scored as a failure, at the worst finite "
        "per-drop error of its horizon family (every model and seed), so every model is "
        f"scored on every drop. When both models have at least two seeds the interval is "
        f"two-level, over drops and seeds: a {confidence:.0%} Student-t interval whose "
        "variance adds each model's seed variance to the variance over drops "
        "(Welch-Satterthwaite degrees of freedom), and a bootstrap that resamples seeds "
        "and drops; with one seed per model it is a paired t and a bootstrap over drops, "
        "and the pair says \"seeds not sampled\": the interval holds for these trained "
        "networks, not for the training procedure (a model with several seeds against one "
        "with a single seed adds the first's seed variance, and its partner's seeds are "
        "still not sampled). " + tolerance_rule() + " " + family_rule(alpha)
    )


def tolerance_rule() -> str:
    """The numerical-tolerance rule (``stats.EQUAL_RTOL``), in words."""
    return (
        f"Equal: a pair whose |mean difference| is at most {EQUAL_RTOL:g} times the larger of "
        "the two models' mean errors is equal within numerical tolerance (rounding, not "
        "evidence): never separated, p = 1. A multi-step fit equal to its base on every drop "
        "returned its base and reads \"= base\"."
    )


def family_rule(alpha: float) -> str:
    """The primary family, the secondary one and the drop-level verdict, in words."""
    return (
        "Families: per horizon, a small primary family is declared before the numbers are "
        "read: the paper's ordering (combined - dkn, dkn - rbf), each multi-step fit against "
        "its base, and the best Koopman model (the lowest mean error of that horizon among "
        "the Koopman models, picked on these drops) against every yardstick. The t test's p "
        "is adjusted with Holm's step-down method within the primary family, and separately "
        "over every other pair (secondary evidence). A pair is separated when its "
        f"Holm-adjusted p is below {alpha:.2g}, both intervals exclude 0 and it is not equal. "
        f"Few seeds: a two-level pair whose t has fewer than {FEW_SEEDS_DF:g} degrees of "
        "freedom also gets the drop-level verdict, a paired t over the drops of the "
        "seed-mean errors alone, Holm-adjusted in the same family: it holds for these "
        "trained models, not for the training procedure."
    )


def order_by(means: Mapping[str, float | None], names: list[str]) -> list[str]:
    """``names`` sorted by mean error (missing means last, in their order)."""
    return sorted(names, key=lambda n: (means.get(n) is None, means.get(n) or 0.0))


def matrix_cells(records: list[Comparison], models: list[str]
                 ) -> tuple[np.ndarray, list[list[str]]]:
    """The (n, n) mean of row - column (NaN where no pair) and each cell's status
    (:data:`figures.PAIR_STATUS`) for :func:`figures.pairwise_matrix`."""
    index = {m: i for i, m in enumerate(models)}
    n = len(models)
    mean = np.full((n, n), np.nan)
    status = [["not_separated"] * n for _ in range(n)]
    for rec in records:
        if rec.model_a not in index or rec.model_b not in index or rec.mean is None:
            continue
        i, j = index[rec.model_a], index[rec.model_b]
        mean[i, j], mean[j, i] = rec.mean, 0.0 - rec.mean
        s = figs.pair_status(rec.separated, rec.separated_unadjusted, rec.equal)
        status[i][j] = status[j][i] = s
    return mean, status


def removed_by_holm(records: list[Comparison]) -> list[Comparison]:
    """Pairs separated by the unadjusted test but not after Holm's correction."""
    return [r for r in records if r.separated_unadjusted and not r.separated]


def _fmt(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3g}"


def _p(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.2g}"


def _family(rec: Comparison) -> str:
    if rec.primary:
        return f"primary ({rec.question or '-'}) of {rec.family_size}"
    return f"{'secondary' if rec.exploratory else 'all'} of {rec.family_size}"


def _table_verdict(rec: Comparison) -> str:
    d = to_diff(rec)
    if rec.separated or rec.equal:
        return verdict_text(d)
    if few_seeds(d) and rec.drop_separated:
        return short_verdict(d)
    return "removed by Holm" if rec.separated_unadjusted else "not separated"


def detail_rows(records: list[Comparison], label: str) -> list[list[object]]:
    rows: list[list[object]] = []
    for rec in records:
        d = to_diff(rec)
        diverged = ", ".join(f"{m} {k}" for m, k in ((rec.model_a, rec.n_diverged_a),
                                                     (rec.model_b, rec.n_diverged_b)) if k)
        rows.append([
            label, rec.model_a, rec.model_b, _fmt(rec.mean),
            f"[{_fmt(rec.t_low)}, {_fmt(rec.t_high)}]",
            f"[{_fmt(rec.boot_low)}, {_fmt(rec.boot_high)}]",
            _p(rec.p_value), f"{_p(rec.p_holm)} ({_family(rec)})",
            seed_note(d) or "-", diverged or "-", _table_verdict(rec),
        ])
    return rows


def holm_paragraph(comps: Mapping[str, list[Comparison]], label: Callable[[str], str]) -> str:
    """How many pairs are separated per horizon, in the primary family and among the
    secondary pairs, and how many separations Holm's correction removed (and which)."""
    parts = []
    for key, records in comps.items():
        gone = removed_by_holm(records)
        primary = [r for r in records if r.primary]
        kept = sum(r.separated for r in records)
        names = ", ".join(f"{r.model_a} vs {r.model_b}" for r in gone[:6])
        more = f" and {len(gone) - 6} more" if len(gone) > 6 else ""
        head = f"{label(key)}: {kept} of {len(records)} pairs separated"
        if primary:
            head += (f" ({sum(r.separated for r in primary)} of the {len(primary)} primary "
                     "pairs)")
        equal = sum(r.equal for r in records)
        if equal:
            head += f", {equal} equal within numerical tolerance"
        parts.append(f"{head}, {len(gone)} removed by Holm" + (f" ({names}{more})" if gone
                                                                 else ""))
    return "Holm's correction, per horizon: " + "; ".join(parts) + "."


def pairwise_section(
    doc: Document,
    title: str,
    comps: Mapping[str, list[Comparison]],
    means: Mapping[str, Mapping[str, Interval]],
    label: Callable[[str], str],
    figure_title: str,
    order_key: str,
) -> str:
    """The matrix figure, the Holm count, the primary prose and the folded table of one
    horizon group. ``means[model][key]`` gives each model's interval (to order the matrix
    and find the best yardstick). Returns the section's anchor."""
    anchor = doc.heading(title, 4)
    names = list(means)
    order = order_by({m: means[m][order_key].mean for m in names}, names)
    panels = {}
    for key, records in comps.items():
        mean, status = matrix_cells(records, order)
        panels[label(key)] = (order, mean, status)
    doc.figure(
        figs.pairwise_matrix(panels, figure_title),
        f"{figure_title}: mean difference of pose nRMSE, row model minus column model, over "
        f"the same drops (models ordered by their mean at {label(order_key)}). Blue: the row "
        "model's error is lower, red: higher; strong colour: separated after Holm's "
        "correction; pale and hatched: separated before the correction only; grey: not "
        "separated." + ("" if len(order) <= figs.ANNOTATE_MAX else
                        f" With {len(order)} models the cells carry no numbers; the folded "
                        "table below has every pair's."),
    )
    doc.paragraph(holm_paragraph(comps, label))
    if all(c in names for c in CLAIM):
        for key, records in comps.items():
            doc.paragraph(claim_sentence(records, label(key)))
    koopman = [m for m in order if MODELS[m].role == "koopman"]
    yard = [m for m in names if MODELS[m].role == "yardstick"]
    for key, records in comps.items():
        best = best_of({m: means[m][key].mean for m in yard}, yard)
        if best is None:
            continue
        text = versus_sentence(records, koopman, best, label(key))
        if text:
            doc.paragraph(text)
    rows = [row for key, records in comps.items() for row in detail_rows(records, label(key))]
    doc.details(
        f"Every pair ({len(rows)} rows): differences, intervals, p and verdicts",
        ["horizon", "a", "b", "mean a - b", "t interval", "bootstrap", "p", "p Holm (family)",
         "seeds", "diverged drops", "verdict"],
        rows,
    )
    return anchor
