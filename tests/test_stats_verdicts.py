"""Verdicts of the paired comparison (issue 21): seed spread, Holm family, diverged drops."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats as sps

from koopcli import stats as s
from koopcli.metrics import t_interval
from koopcli.report import verdicts as v


def _diff(err_a: np.ndarray, err_b: np.ndarray, seed: int = 0, **kw) -> s.PairedDifference:
    return s.paired_difference(
        err_a, err_b, model_a="a", model_b="b", rng=np.random.default_rng(seed), **kw
    )


def _with_p(p: float, n_drops: int = 40, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A single-seed pair whose paired t test has two-sided p-value ``p`` (exactly, up to
    rounding): differences ``c + z`` with ``z`` of mean 0 and sample sd 1."""
    rng = np.random.default_rng(seed)
    z = rng.normal(size=n_drops)
    z = (z - z.mean()) / z.std(ddof=1)
    c = sps.t.ppf(1.0 - p / 2.0, n_drops - 1) / np.sqrt(n_drops)
    base = rng.uniform(1.0, 2.0, n_drops)
    return base + c + z, base


# (a) one seed per model: the seed-sign rule is void, the words say so


def test_single_seed_pair_is_marked_seeds_not_sampled() -> None:
    rng = np.random.default_rng(1)
    err_b = rng.uniform(1.0, 2.0, 30)
    err_a = err_b + 0.4 + rng.normal(0.0, 0.1, 30)
    diff = _diff(err_a, err_b)
    # before issue 21 the seed rule passed by construction: one seed pair, sign of the mean
    assert s.seeds_agree(diff.mean, np.asarray(diff.seed_diffs))
    assert diff.seed_diffs == (pytest.approx(diff.mean),)
    assert diff.separated and not diff.seeds_sampled
    assert (diff.n_seeds_a, diff.n_seeds_b) == (1, 1)
    text = v.separation_sentence([diff], "h = 5")
    assert "seeds not sampled (one each)" in text and "same sign" not in text
    # not separated: the reason says it too
    tied = _diff(err_b + rng.normal(0.0, 0.1, 30), err_b)
    assert not tied.separated
    assert v.not_separated_reason(tied).endswith("; seeds not sampled (one each)")


def test_mixed_seed_counts_name_the_unsampled_model() -> None:
    rng = np.random.default_rng(2)
    base = rng.uniform(1.0, 2.0, 30)
    err_a = base + 0.5 + rng.normal(0.0, 0.02, (3, 30))
    diff = s.paired_difference(err_a, base, model_a="dkn", model_b="knn",
                               rng=np.random.default_rng(0))
    assert not diff.seeds_sampled and diff.separated
    assert v.seed_note(diff) == "seeds of knn not sampled (one)"
    assert "seed variance" in v.separation_sentence([diff], "h")  # the two-level interval


# (b) several seeds that disagree: the two-level interval holds the seed spread


def test_seed_disagreement_keeps_a_drop_separated_pair_apart() -> None:
    rng = np.random.default_rng(3)
    base = rng.uniform(1.0, 2.0, 60)
    # a's seeds straddle b's: per-seed offsets -0.4, 0, +0.55 (mean +0.05)
    err_a = base + np.array([[-0.4], [0.0], [0.55]]) + rng.normal(0.0, 0.01, (3, 60))
    err_b = base + np.array([[0.0], [0.01], [-0.01]]) + rng.normal(0.0, 0.01, (3, 60))
    drops_only = t_interval(err_a.mean(axis=0) - err_b.mean(axis=0))
    assert drops_only.low > 0  # the interval over drops alone excludes 0
    diff = _diff(err_a, err_b)
    assert diff.seeds_sampled and diff.mean == pytest.approx(float(drops_only.mean))
    assert diff.t_low < 0 < diff.t_high
    assert diff.boot_low < 0 < diff.boot_high
    assert not diff.separated and diff.verdict == "not separated"
    assert diff.p_value > 0.05
    assert diff.df < 3  # Welch-Satterthwaite: the seed term of a dominates, 2 df


def test_two_level_t_covers_the_training_procedure_mean() -> None:
    """Seeds drawn afresh each repetition: the drop-only interval under-covers the
    difference of the procedures' means, the seed-augmented one does not."""
    rng = np.random.default_rng(4)
    covered = covered_drops = 0
    reps = 300
    for _ in range(reps):
        base = rng.uniform(1.0, 2.0, 20)
        err_a = base + 0.1 + rng.normal(0.0, 0.1, (3, 1)) + rng.normal(0.0, 0.05, (3, 20))
        err_b = base + rng.normal(0.0, 0.1, (3, 1)) + rng.normal(0.0, 0.05, (3, 20))
        diff = _diff(err_a, err_b, n_boot=20, seed=int(rng.integers(2**31)))
        covered += diff.t_low <= 0.1 <= diff.t_high
        ci = t_interval(err_a.mean(axis=0) - err_b.mean(axis=0))
        covered_drops += ci.low <= 0.1 <= ci.high
    assert covered / reps >= 0.92
    assert covered_drops / reps < 0.6


@settings(max_examples=40, deadline=None)
@given(
    n_a=st.integers(1, 4), n_b=st.integers(1, 4), n_drops=st.integers(2, 25),
    shift=st.floats(-1.0, 1.0), data_seed=st.integers(0, 2**32 - 1),
)
def test_p_value_and_t_interval_agree(
    n_a: int, n_b: int, n_drops: int, shift: float, data_seed: int
) -> None:
    rng = np.random.default_rng(data_seed)
    err_a = rng.uniform(0.0, 1.0, (n_a, n_drops)) + shift
    err_b = rng.uniform(0.0, 1.0, (n_b, n_drops))
    diff = _diff(err_a, err_b, n_boot=50)
    assert 0.0 <= diff.p_value <= 1.0
    assert (diff.p_value < 0.05) == s.excludes_zero(diff.t_low, diff.t_high)
    assert diff.seeds_sampled == (n_a >= 2 and n_b >= 2)
    assert diff.p_holm == diff.p_value and diff.family_size == 1
    if diff.separated:
        assert diff.separated_unadjusted and s.excludes_zero(diff.boot_low, diff.boot_high)


# (c) Holm over the family


def test_holm_by_hand() -> None:
    # sorted 0.005 (x4 = 0.02), 0.01 (x3 = 0.03), 0.03 (x2 = 0.06), 0.04 (x1, cummax 0.06)
    adjusted = s.holm_adjust([0.01, 0.04, 0.03, 0.005])
    assert adjusted == pytest.approx([0.03, 0.06, 0.06, 0.02], abs=1e-15)
    assert s.holm_adjust([0.2, np.nan]) == pytest.approx([0.4, np.nan], nan_ok=True)
    assert s.holm_adjust([]).size == 0


def _holm_reference(p: list[float]) -> list[float]:
    m, order = len(p), sorted(range(len(p)), key=lambda i: p[i])
    out, running = [0.0] * m, 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out


def test_holm_removes_every_separation_of_a_family_of_twenty() -> None:
    targets = np.linspace(0.02, 0.04, 20)
    raw = [
        s.paired_difference(*_with_p(p, seed=k), model_a=f"a{k}", model_b=f"b{k}",
                            rng=s.pair_rng(0, f"a{k}", f"b{k}"))
        for k, p in enumerate(targets)
    ]
    assert [d.p_value for d in raw] == pytest.approx(list(targets), rel=1e-6)
    family = s.adjust_family(raw)
    assert sum(d.separated_unadjusted for d in family) >= 10
    assert not any(d.separated for d in family)
    assert [d.p_holm for d in family] == pytest.approx(_holm_reference(list(targets)))
    assert min(d.p_holm for d in family) == pytest.approx(20 * 0.02, rel=1e-6)
    assert all(d.family_size == 20 and d.verdict == "not separated" for d in family)
    reason = v.not_separated_reason(family[0])
    assert reason.startswith("not separated after Holm correction (p = 0.02, adjusted 0.4 over "
                             "20 pairs)")
    # the same pairs one at a time (family of one) stay separated where unadjusted says so
    assert [d.separated for d in raw] == [d.separated_unadjusted for d in family]


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=40))
def test_holm_is_monotone_and_never_below_raw(p: list[float]) -> None:
    adjusted = s.holm_adjust(p)
    raw = np.asarray(p)
    assert np.all(adjusted >= raw) and np.all(adjusted <= 1.0)
    order = np.argsort(raw, kind="stable")
    assert np.all(np.diff(adjusted[order]) >= 0.0)
    assert adjusted == pytest.approx(_holm_reference(p))


def test_compare_all_adjusts_over_the_pairs_it_is_given() -> None:
    rng = np.random.default_rng(5)
    base = rng.uniform(1.0, 2.0, (2, 40))
    errors = {name: base + off + rng.normal(0.0, 0.05, (2, 40))
              for name, off in (("rbf", 0.0), ("dkn", 0.03), ("combined", -0.05), ("knn", 0.2))}
    diffs = s.compare_all(errors, n_boot=200)
    assert len(diffs) == 6 and all(d.family_size == 6 and not d.exploratory for d in diffs)
    assert [d.p_holm for d in diffs] == pytest.approx(
        list(s.holm_adjust([d.p_value for d in diffs])))
    primary = s.compare_all(errors, n_boot=200, primary=[("dkn", "rbf"), ("combined", "dkn")])
    main = [d for d in primary if not d.exploratory]
    rest = [d for d in primary if d.exploratory]
    assert [(d.model_a, d.model_b) for d in main] == [("rbf", "dkn"), ("dkn", "combined")]
    assert all(d.family_size == 2 for d in main) and all(d.family_size == 4 for d in rest)
    assert [d.p_holm for d in rest] == pytest.approx(
        list(s.holm_adjust([d.p_value for d in rest])))
    # intervals and raw p do not depend on the family
    assert [d.p_value for d in primary] == [d.p_value for d in diffs]
    # combined vs knn: p = 0.026 alone, Holm-adjusted over the 4 exploratory pairs: 0.10
    (last,) = [d for d in rest if (d.model_a, d.model_b) == ("combined", "knn")]
    assert last.separated_unadjusted and not last.separated
    assert last.p_holm == pytest.approx(4 * last.p_value)
    assert ("combined and knn are not separated after Holm correction (p = 0.026, adjusted "
            "0.1 over 4 exploratory pairs; ") in v.separation_sentence(rest, "h")
    assert all(d.primary for d in main) and not any(d.primary for d in rest)
    with pytest.raises(ValueError, match="must name two of"):
        s.compare_all(errors, n_boot=10, primary=[("rbf", "edmd")])


# (d) diverged drops are scored, not dropped


def test_score_diverged_caps_with_the_family_worst() -> None:
    a = np.array([[0.5, np.nan, 1.0], [0.6, 0.7, np.inf]])
    b = np.array([0.2, 0.3, 2.5])
    c = np.array([[np.nan, 9.0, -np.inf]])
    errors = {"a": a, "b": b, "c": c}
    capped, n_diverged, cap = s.score_diverged(errors)
    assert cap == 9.0
    assert n_diverged == {"a": 2, "b": 0, "c": 2}
    assert capped["a"].tolist() == [[0.5, 9.0, 1.0], [0.6, 0.7, 9.0]]
    assert capped["b"].tolist() == [[0.2, 0.3, 2.5]]
    assert capped["c"].tolist() == [[9.0, 9.0, 9.0]]
    assert np.isnan(a[0, 1])  # inputs untouched
    clean, zero, none = s.score_diverged({"b": b})
    assert np.isnan(none) and zero == {"b": 0} and clean["b"].tolist() == [b.tolist()]
    # a drop every model diverged on is capped for all
    both, _, cap2 = s.score_diverged({"a": np.array([1.0, np.nan]), "b": np.array([2.0, np.nan])})
    assert cap2 == 2.0 and both["a"].tolist() == [[1.0, 2.0]] and both["b"].tolist() == [[2.0, 2.0]]
    # nothing finite: nothing to cap with
    _, counts, cap3 = s.score_diverged({"a": np.array([np.nan, np.inf])})
    assert np.isnan(cap3) and counts == {"a": 2}


def test_a_diverged_drop_counts_against_its_model() -> None:
    rng = np.random.default_rng(6)
    n = 24
    err_b = rng.uniform(0.5, 1.0, (3, n))
    err_a = err_b + rng.normal(0.0, 0.05, (3, n))
    err_a[1, 7] = np.nan  # one seed of a blew up on drop 7
    diffs = s.compare_all({"a": err_a, "b": err_b}, n_boot=300)
    (diff,) = diffs
    assert diff.n_drops == n
    assert (diff.n_diverged_a, diff.n_diverged_b) == (1, 0)
    cap = np.nanmax(np.concatenate([err_a, err_b]))
    scored = np.where(np.isnan(err_a), cap, err_a)
    assert diff.mean == pytest.approx(float((scored.mean(0) - err_b.mean(0)).mean()), rel=1e-12)
    keep = np.arange(n) != 7
    dropped = _diff(err_a[:, keep], err_b[:, keep])
    assert dropped.n_drops == n - 1
    assert diff.mean > dropped.mean
    assert "a diverged on 1 drop (scored as the worst finite error)" in v.separation_sentence(
        diffs, "h")
    legacy = s.compare_all({"a": err_a, "b": err_b}, n_boot=300, diverged="drop")[0]
    assert legacy.n_drops == n - 1 and legacy.n_diverged_a == 1


def test_the_cap_is_the_family_worst_not_the_pair_worst() -> None:
    errors = {
        "a": np.array([1.0, np.nan, 1.2, 0.9]),
        "b": np.array([1.1, 1.0, 1.3, 1.0]),
        "c": np.array([5.0, 6.0, 4.0, 5.5]),
    }
    ab = s.compare_all(errors, n_boot=50)[0]
    # drop 1 of a is scored 6.0 (c's worst), not 1.3 (the worst of a and b)
    assert ab.mean == pytest.approx(((1.0 - 1.1) + (6.0 - 1.0) + (1.2 - 1.3) + (0.9 - 1.0)) / 4)


# (e) a model's own interval holds the seed spread


def test_model_interval_widens_with_the_seed_spread() -> None:
    rng = np.random.default_rng(7)
    base = rng.uniform(0.2, 0.5, 240)
    err = base + np.array([[-0.03], [0.0], [0.03]]) + rng.normal(0.0, 0.02, (3, 240))
    out = s.model_interval(err, 0.95, 2000, np.random.default_rng(0))
    assert set(out) == {"mean", "ci_low", "ci_high", "n_drops", "n_seeds", "seeds_sampled"}
    assert out["n_seeds"] == 3 and out["n_drops"] == 240 and out["seeds_sampled"] is True
    drops_only = t_interval(err.mean(axis=0))
    assert out["mean"] == pytest.approx(float(drops_only.mean))
    assert out["ci_low"] < drops_only.low and out["ci_high"] > drops_only.high
    assert out["ci_high"] - out["ci_low"] > 1.5 * (drops_only.high - drops_only.low)
    assert out == s.model_interval(err, 0.95, 2000, np.random.default_rng(0))
    one = s.model_interval(err[0], 0.95, 2000, np.random.default_rng(0))
    ci = t_interval(err[0])
    assert (one["ci_low"], one["ci_high"]) == (float(ci.low), float(ci.high))
    assert one["seeds_sampled"] is False and one["n_seeds"] == 1
    short = s.model_interval(np.array([[1.0], [2.0]]), confidence=0.95, n_boot=100,
                             rng=np.random.default_rng(0))
    assert short["n_drops"] == 1 and np.isnan(short["ci_low"])


# determinism, memory, records


def test_two_level_bootstrap_is_deterministic_and_chunk_consistent() -> None:
    rng = np.random.default_rng(8)
    a, b = rng.normal(1.0, 0.3, (3, 50)), rng.normal(1.1, 0.3, (2, 50))
    kw = {"n_boot": 3000}
    whole = s.two_level_replicates([a, b], [1.0, -1.0], rng=np.random.default_rng(1), **kw)
    chunked = [
        s.two_level_replicates([a, b], [1.0, -1.0], rng=np.random.default_rng(1),
                               max_elements=777, **kw)
        for _ in range(2)
    ]
    assert np.array_equal(chunked[0], chunked[1])
    assert np.quantile(chunked[0], [0.025, 0.975]) == pytest.approx(
        np.quantile(whole, [0.025, 0.975]), abs=0.03)
    assert whole.mean() == pytest.approx(a.mean() - b.mean(), abs=0.01)
    errors = {"x": a, "y": b, "z": rng.normal(1.0, 0.3, (1, 50))}
    assert s.compare_all(errors, n_boot=200, seed=4) == s.compare_all(errors, n_boot=200, seed=4)


def test_identical_multi_seed_models_have_p_one() -> None:
    err = np.random.default_rng(9).uniform(0.0, 1.0, (3, 20))
    diff = _diff(err, err.copy(), n_boot=200)
    assert diff.mean == 0.0 and diff.p_value == 1.0 and not diff.separated


def test_records_from_before_issue_21_still_read() -> None:
    """The report rebuilds a PairedDifference from the old fields only."""
    old = s.PairedDifference(
        model_a="rbf", model_b="dkn", mean=0.1, t_low=0.05, t_high=0.15, boot_low=0.06,
        boot_high=0.14, n_drops=30, seed_diffs=(0.2, -0.1), separated=False,
        verdict="not separated", confidence=0.95,
    )
    assert "seeds disagree" in v.not_separated_reason(old)
    text = v.separation_sentence([old], "h")
    assert "seeds" in text and "Holm" not in text and "p = " not in text
    assert v.seed_note(old) == ""
