"""The report's generated sentences, from the paired comparisons of ``evaluate``."""

from __future__ import annotations

from koopcli.metrics_schema import Comparison
from koopcli.stats import PairedDifference, not_separated_reason, separation_sentence

CLAIM = ("combined", "dkn", "rbf")
"""The paper's ordering on the peg (sec. V-C, Fig. 7): combined < DKN < RBF."""


def to_diff(record: Comparison) -> PairedDifference:
    """A comparison record of metrics.json back as a :class:`PairedDifference`."""
    nan = float("nan")
    fields = {k: (nan if v is None else v) for k, v in record.model_dump().items()}
    fields["seed_diffs"] = tuple(nan if v is None else v for v in record.seed_diffs)
    return PairedDifference(**fields)


def find(records: list[Comparison], a: str, b: str) -> tuple[PairedDifference, int] | None:
    """The comparison of ``a`` and ``b`` and its orientation (+1: a - b, -1: b - a)."""
    for rec in records:
        if rec.model_a == a and rec.model_b == b:
            return to_diff(rec), 1
        if rec.model_a == b and rec.model_b == a:
            return to_diff(rec), -1
    return None


def claim_sentence(records: list[Comparison], label: str) -> str:
    """Whether combined < dkn < rbf holds at one horizon, pair by pair."""
    parts = []
    for a, b in zip(CLAIM[:-1], CLAIM[1:], strict=True):
        found = find(records, a, b)
        if found is None:
            parts.append(f"{a} vs {b}: not both evaluated")
            continue
        d, sign = found
        mean = sign * d.mean
        lo, hi = sorted((sign * d.t_low, sign * d.t_high))
        if d.separated and mean < 0:
            verdict = f"{a} < {b} holds (separated)"
        elif d.separated:
            verdict = f"{a} < {b} is reversed: {a} is worse (separated)"
        else:
            verdict = f"{a} and {b} cannot be separated ({not_separated_reason(d)})"
        parts.append(f"{verdict}, {a} - {b} = {mean:.3g} [{lo:.3g}, {hi:.3g}]")
    return f"Paper's ordering at {label}: " + "; ".join(parts) + "."


def pair_sentence(
    records: list[Comparison], left: list[str], right: list[str], label: str
) -> str:
    """``separation_sentence`` over the comparisons of a model in ``left`` with one in
    ``right`` (the Koopman models against the yardsticks)."""
    keep = [
        to_diff(r)
        for r in records
        if (r.model_a in left and r.model_b in right)
        or (r.model_a in right and r.model_b in left)
    ]
    return separation_sentence(keep, label) if keep else ""
