"""The report's sentences on paired comparisons (``koopcli.stats.PairedDifference``).

Moved out of ``koopcli.stats`` (issue 33), which keeps only the statistics: every phrase a
verdict is written in lives here, beside the sections that print them.
"""

from __future__ import annotations

import numpy as np

from koopcli.stats import EQUAL_RTOL, PairedDifference, excludes_zero, few_seeds


def _num(value: float) -> str:
    return f"{value:.3g}" if np.isfinite(value) else "n/a"


def _p(value: float) -> str:
    return f"{value:.2g}" if np.isfinite(value) else "n/a"


def _two_level(diff: PairedDifference) -> bool:
    return max(diff.n_seeds_a, diff.n_seeds_b) >= 2


def _interval_text(diff: PairedDifference) -> str:
    level = f"{100 * diff.confidence:.3g}%"
    if _two_level(diff):
        return (
            f"mean difference {_num(diff.mean)}, {level} t with seed variance "
            f"[{_num(diff.t_low)}, {_num(diff.t_high)}] (df {_num(diff.df)}), "
            f"seed-and-drop bootstrap [{_num(diff.boot_low)}, {_num(diff.boot_high)}]"
        )
    return (
        f"mean difference {_num(diff.mean)}, {level} paired t "
        f"[{_num(diff.t_low)}, {_num(diff.t_high)}], "
        f"bootstrap [{_num(diff.boot_low)}, {_num(diff.boot_high)}]"
    )


def _family_text(diff: PairedDifference) -> str:
    kind = " exploratory" if diff.exploratory else " primary" if diff.primary else ""
    return f"{diff.family_size}{kind} pair{'s' if diff.family_size != 1 else ''}"


def _p_text(diff: PairedDifference) -> str:
    """``p = .., Holm-adjusted .. over m pairs``; empty for records without a p."""
    if not np.isfinite(diff.p_value):
        return ""
    if diff.family_size <= 1:
        return f"p = {_p(diff.p_value)}"
    return f"p = {_p(diff.p_value)}, Holm-adjusted {_p(diff.p_holm)} over {_family_text(diff)}"


def seed_note(diff: PairedDifference) -> str:
    """Whether the seeds were sampled, in words; empty for records without seed counts."""
    if diff.n_seeds_a == 0 or diff.n_seeds_b == 0:
        return ""
    single = [name for name, k in ((diff.model_a, diff.n_seeds_a), (diff.model_b, diff.n_seeds_b))
              if k < 2]
    if len(single) == 2:
        return "seeds not sampled (one each)"
    if single:
        return f"seeds of {single[0]} not sampled (one)"
    return f"seeds sampled ({diff.n_seeds_a} and {diff.n_seeds_b})"


def _diverged_text(diff: PairedDifference) -> str:
    parts = [f"{name} diverged on {k} drop{'s' if k != 1 else ''}" for name, k in
             ((diff.model_a, diff.n_diverged_a), (diff.model_b, diff.n_diverged_b)) if k]
    return ", ".join(parts) + " (scored as the worst finite error)" if parts else ""


def _holm_text(diff: PairedDifference) -> str:
    return f"p = {_p(diff.p_value)}, adjusted {_p(diff.p_holm)} over {_family_text(diff)}"


def _removed_by_holm(diff: PairedDifference) -> bool:
    """Separated by the unadjusted test, not after Holm's adjustment."""
    return diff.separated_unadjusted and not diff.separated


def _unsampled(diff: PairedDifference) -> str:
    """The seed note where the seeds were not sampled, else empty."""
    return "" if diff.seeds_sampled else seed_note(diff)


def equal_text(diff: PairedDifference) -> str:
    """``equal within numerical tolerance (...)``, the rule with its numbers; empty for a pair
    that is not ``equal``."""
    if not diff.equal:
        return ""
    where = "on every drop" if diff.equal_every_drop else "on average"
    return (f"equal within numerical tolerance {where} (|mean difference| {_num(abs(diff.mean))}"
            f" <= {_num(diff.tolerance)} = {EQUAL_RTOL:g} x the larger mean error)")


def drop_level_text(diff: PairedDifference) -> str:
    """The drop-level verdict of a pair with few seeds, with what it means; empty otherwise
    (one seed each: the drop level is the verdict itself)."""
    if not few_seeds(diff) or not np.isfinite(diff.drop_p_value):
        return ""
    sign = "<" if diff.mean < 0 else ">"
    if diff.drop_separated:
        head = f"at the drop level {diff.model_a} {sign} {diff.model_b}"
    else:
        head = "not separated at the drop level either"
    return (f"few seeds ({diff.n_seeds_a} and {diff.n_seeds_b}, df {_num(diff.df)}); {head} "
            f"(paired t over drops of the seed-mean errors [{_num(diff.drop_t_low)}, "
            f"{_num(diff.drop_t_high)}], Holm p = {_p(diff.drop_p_holm)}: holds for these trained "
            "models, not for the training procedure)")


def _bare_reason(diff: PairedDifference) -> str:
    """Why a pair is not separated, other than the Holm adjustment and the seeds."""
    if diff.equal:
        return equal_text(diff)
    if diff.n_drops < 2:
        return f"only {diff.n_drops} finite drop{'s' if diff.n_drops != 1 else ''}"
    contains = [
        name
        for name, low, high in (
            ("t", diff.t_low, diff.t_high),
            ("bootstrap", diff.boot_low, diff.boot_high),
        )
        if not excludes_zero(low, high)
    ]
    if len(contains) == 2:
        return "t and bootstrap intervals contain 0"
    if contains:
        return f"{contains[0]} interval contains 0"
    if not np.isfinite(diff.p_value):
        # a record from before issue 21, judged by the former seed-sign rule
        seeds = np.asarray(diff.seed_diffs)
        opposite = int(np.sum(np.sign(seeds) != np.sign(diff.mean)))
        return (f"seeds disagree: {opposite} of {seeds.size} seed pairs have the opposite sign "
                "or none")
    return f"p = {_p(diff.p_value)} not below {_p(1.0 - diff.confidence)}"


def not_separated_reason(diff: PairedDifference) -> str:
    """Why a pair is not separated, in words (with "seeds not sampled" where so, and the
    drop-level verdict where the seeds are few)."""
    if _removed_by_holm(diff):
        reason = f"not separated after Holm correction ({_holm_text(diff)})"
    else:
        reason = _bare_reason(diff)
    return _join(reason, _unsampled(diff), drop_level_text(diff))


def _join(*parts: str) -> str:
    return "; ".join(p for p in parts if p)


def _separated_clause(diff: PairedDifference) -> str:
    sign = "<" if diff.mean < 0 else ">"
    return (
        f"{diff.model_a} {sign} {diff.model_b} ("
        + _join(_interval_text(diff), _p_text(diff), seed_note(diff), _diverged_text(diff))
        + ")"
    )


def _equal_clause(diff: PairedDifference) -> str:
    return (f"{diff.model_a} and {diff.model_b} are "
            + equal_text(diff))


def _not_separated_clause(diff: PairedDifference) -> str:
    if diff.equal:
        return _equal_clause(diff)
    head = f"{diff.model_a} and {diff.model_b} are not separated"
    if _removed_by_holm(diff):
        head, reason = f"{head} after Holm correction", _holm_text(diff)
    else:
        reason = _bare_reason(diff)
    parts = _join(reason, _unsampled(diff), drop_level_text(diff), _interval_text(diff),
                  _diverged_text(diff))
    return f"{head} ({parts})"


def separation_sentence(diffs: list[PairedDifference], label: str) -> str:
    """One plain-English paragraph on which model pairs are separated at horizon ``label``.

    Separated pairs come first (``a < b`` or ``a > b`` with both intervals, the raw and
    Holm-adjusted p and whether the seeds were sampled), then the pairs that are not
    separated with the reason (``equal`` pairs: the tolerance rule; few seeds: the drop-level
    verdict too).
    """
    if not diffs:
        return f"At {label}: no model pairs to compare."
    clauses = [_separated_clause(d) for d in diffs if d.separated]
    clauses += [_not_separated_clause(d) for d in diffs if not d.separated]
    return f"At {label}: " + "; ".join(clauses) + "."
