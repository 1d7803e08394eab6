"""The report's generated sentences, from the paired comparisons of ``evaluate``."""

from __future__ import annotations

from dataclasses import fields, replace

from koopcli.metrics_schema import PAPER_ORDER, Comparison
from koopcli.models import MODELS
from koopcli.report.verdicts import drop_level_text, equal_text, not_separated_reason, seed_note
from koopcli.stats import PairedDifference, few_seeds

CLAIM = PAPER_ORDER
"""The paper's ordering on the peg (sec. V-C, Fig. 7): combined < DKN < RBF."""

_DIFF_FIELDS = {f.name for f in fields(PairedDifference)}


def to_diff(record: Comparison) -> PairedDifference:
    """A comparison record of metrics.json back as a :class:`PairedDifference` (the record's
    report-only keys, e.g. ``question``, left out)."""
    nan = float("nan")
    values = {k: (nan if v is None else v) for k, v in record.model_dump().items()
              if k in _DIFF_FIELDS}
    values["seed_diffs"] = tuple(nan if v is None else v for v in record.seed_diffs)
    return PairedDifference(**values)


def returned_base(d: PairedDifference) -> bool:
    """``a`` refines ``b`` (``ModelSpec.refines``) and made the same predictions: equal within
    the numerical tolerance on every drop."""
    spec = MODELS.get(d.model_a)
    return bool(spec is not None and spec.refines == d.model_b and d.equal_every_drop)


def flip(d: PairedDifference) -> PairedDifference:
    """The same comparison read the other way round: ``b - a``."""
    return replace(
        d, model_a=d.model_b, model_b=d.model_a, mean=0.0 - d.mean, t_low=0.0 - d.t_high,
        t_high=0.0 - d.t_low, boot_low=0.0 - d.boot_high, boot_high=0.0 - d.boot_low,
        seed_diffs=tuple(0.0 - v for v in d.seed_diffs),
        verdict={"a < b": "a > b", "a > b": "a < b"}.get(d.verdict, d.verdict),
        n_seeds_a=d.n_seeds_b, n_seeds_b=d.n_seeds_a, n_diverged_a=d.n_diverged_b,
        n_diverged_b=d.n_diverged_a, drop_t_low=0.0 - d.drop_t_high,
        drop_t_high=0.0 - d.drop_t_low,
    )


def find(records: list[Comparison], a: str, b: str) -> tuple[PairedDifference, int] | None:
    """The comparison of ``a`` and ``b`` and its orientation (+1: a - b, -1: b - a)."""
    for rec in records:
        if rec.model_a == a and rec.model_b == b:
            return to_diff(rec), 1
        if rec.model_a == b and rec.model_b == a:
            return to_diff(rec), -1
    return None


def oriented(records: list[Comparison], a: str, b: str) -> PairedDifference | None:
    """The comparison of ``a`` and ``b`` as ``a - b``, whichever order evaluate wrote."""
    found = find(records, a, b)
    if found is None:
        return None
    d, sign = found
    return d if sign > 0 else flip(d)


def _num(value: float) -> str:
    return "n/a" if value != value else f"{value:.3g}"  # NaN != NaN


def interval_text(d: PairedDifference) -> str:
    """``mean [t_low, t_high]`` of ``a - b``."""
    return f"{_num(d.mean)} [{_num(d.t_low)}, {_num(d.t_high)}]"


def difference_cells(records: list[Comparison], a: str, b: str) -> tuple[str, str]:
    """The table cells of ``a - b``: its interval and its verdict (``"n/a"``, ``"not
    compared"`` when the records hold no such pair)."""
    d = oriented(records, a, b)
    return ("n/a", "not compared") if d is None else (interval_text(d), verdict_text(d))


def verdict_text(d: PairedDifference) -> str:
    """``a < b`` / ``a > b`` when separated after Holm, ``= base`` for a refinement that
    returned its base, ``equal`` within the numerical tolerance, else why not; with the seed
    note where the seeds were not sampled and the drop-level verdict where they are few."""
    if returned_base(d):
        return f"= base ({d.model_a} returned {d.model_b}: {equal_text(d)})"
    if d.equal:
        return equal_text(d)
    if d.separated:
        sign = "<" if d.mean < 0 else ">"
        note = "" if d.seeds_sampled else seed_note(d)
        p = f"Holm p = {d.p_holm:.2g}" if d.p_holm == d.p_holm else ""
        extra = "; ".join(x for x in (p, note, drop_level_text(d)) if x)
        return f"{d.model_a} {sign} {d.model_b} (separated{', ' + extra if extra else ''})"
    return f"not separated ({not_separated_reason(d)})"


def short_verdict(d: PairedDifference) -> str:
    """A pair's verdict in a few words, oriented ``a - b``: ``a < b (Holm p = ..)``, ``a = b``
    (``= base`` for a refinement that returned it) or ``a vs b not separated (..)``; a pair
    with few seeds adds its drop-level verdict (``a < b at the drop level only`` where only
    that one separates)."""
    sign = "<" if d.mean < 0 else ">"
    p = f"Holm p = {d.p_holm:.2g}" if d.p_holm == d.p_holm else "no p"
    if returned_base(d):
        return f"{d.model_a} = base {d.model_b} (equal on every drop)"
    if d.equal:
        return f"{d.model_a} = {d.model_b} (equal within numerical tolerance)"
    few = few_seeds(d)
    drop = ""
    if few and d.drop_separated:
        drop = f"few seeds, df {d.df:.2g}: also at the drop level, Holm p = {d.drop_p_holm:.2g}"
    elif few:
        drop = f"few seeds, df {d.df:.2g}: not separated at the drop level either"
    if d.separated:
        return f"{d.model_a} {sign} {d.model_b} ({p}{'; ' + drop if drop else ''})"
    if few and d.drop_separated:
        return (f"{d.model_a} {sign} {d.model_b} at the drop level only (Holm p = "
                f"{d.drop_p_holm:.2g}, for these trained models, not for the training "
                f"procedure; over seeds not separated, {p}, few seeds: df {d.df:.2g})")
    return f"{d.model_a} vs {d.model_b} not separated ({p}{'; ' + drop if drop else ''})"


def claim_sentence(records: list[Comparison], label: str) -> str:
    """Whether combined < dkn < rbf holds at one horizon, pair by pair."""
    parts = []
    for a, b in zip(CLAIM[:-1], CLAIM[1:], strict=True):
        d = oriented(records, a, b)
        if d is None:
            parts.append(f"{a} vs {b}: not both evaluated")
            continue
        if d.separated and d.mean < 0:
            verdict = f"{a} < {b} holds (separated after Holm)"
        elif d.separated:
            verdict = f"{a} < {b} is reversed: {a} is worse (separated after Holm)"
        elif d.equal:
            verdict = f"{a} and {b} are {equal_text(d)}"
        else:
            verdict = f"{a} and {b} cannot be separated ({not_separated_reason(d)})"
        parts.append(f"{verdict}, {a} - {b} = {interval_text(d)}")
    return f"Paper's ordering at {label}: " + "; ".join(parts) + "."


def claim_verdict(records: list[Comparison]) -> str:
    """One word for the paper's ordering at one horizon: holds, reversed, partly or
    unresolved (not every pair separated in the paper's direction)."""
    signs = []
    for a, b in zip(CLAIM[:-1], CLAIM[1:], strict=True):
        d = oriented(records, a, b)
        if d is None:
            return "not evaluated"
        signs.append(0 if not d.separated else (1 if d.mean < 0 else -1))
    if all(s == 1 for s in signs):
        return "holds"
    if all(s == -1 for s in signs):
        return "reversed"
    if any(s == -1 for s in signs):
        return "contradicted in part"
    return "holds in part" if any(signs) else "unresolved"


def best_of(means: dict[str, float | None], names: list[str]) -> str | None:
    """The name in ``names`` with the lowest finite mean (None if none has one)."""
    scored = [(m, means[m]) for m in names if means.get(m) is not None]
    return min(scored, key=lambda x: x[1])[0] if scored else None  # type: ignore[arg-type,return-value]


def versus_sentence(records: list[Comparison], models: list[str], reference: str,
                    label: str) -> str:
    """Each of ``models`` against ``reference`` at one horizon (``model - reference``)."""
    parts = []
    for model in models:
        d = oriented(records, model, reference)
        if d is None:
            continue
        parts.append(f"{model} - {reference} = {interval_text(d)}: {verdict_text(d)}")
    if not parts:
        return ""
    return f"At {label}, against the best yardstick {reference}: " + "; ".join(parts) + "."
