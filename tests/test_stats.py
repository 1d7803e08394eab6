"""Paired model comparison over drops and seeds against constructed cases."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from koopcli import stats as s
from koopcli.metrics import t_interval
from koopcli.report import verdicts as v


def _diff(err_a: np.ndarray, err_b: np.ndarray, seed: int = 0, **kw) -> s.PairedDifference:
    return s.paired_difference(
        err_a, err_b, model_a="a", model_b="b", rng=np.random.default_rng(seed), **kw
    )


def _contains(low: float, high: float, value: float) -> bool:
    return low <= value <= high


@settings(max_examples=30, deadline=None)
@given(
    n_seeds=st.integers(1, 4),
    n_drops=st.integers(2, 30),
    data_seed=st.integers(0, 2**32 - 1),
)
def test_identical_inputs_are_equal(n_seeds: int, n_drops: int, data_seed: int) -> None:
    err = np.random.default_rng(data_seed).uniform(0.0, 5.0, size=(n_seeds, n_drops))
    diff = _diff(err, err.copy(), n_boot=200)
    assert diff.mean == 0.0
    assert _contains(diff.t_low, diff.t_high, 0.0)
    assert _contains(diff.boot_low, diff.boot_high, 0.0)
    assert not diff.separated and not diff.drop_separated
    assert diff.verdict == "equal" and diff.equal and diff.equal_every_drop
    assert diff.n_drops == n_drops
    assert len(diff.seed_diffs) == n_seeds * n_seeds


@settings(max_examples=30, deadline=None)
@given(
    n_seeds=st.integers(1, 4),
    n_drops=st.integers(2, 30),
    shift=st.floats(0.01, 5.0),
    data_seed=st.integers(0, 2**32 - 1),
)
def test_constant_shift_is_separated(
    n_seeds: int, n_drops: int, shift: float, data_seed: int
) -> None:
    rng = np.random.default_rng(data_seed)
    # seed-to-seed variation well below the shift: the two-level interval counts each model's
    # seed spread, and with two seeds its t has 1-2 degrees of freedom (t_0.975 up to 12.7)
    base = rng.uniform(0.0, 10.0, size=(1, n_drops))
    err_b = base + rng.uniform(-0.05 * shift, 0.05 * shift, size=(n_seeds, n_drops))
    err_a = err_b + shift
    diff = _diff(err_a, err_b, n_boot=200)
    assert diff.mean == pytest.approx(shift, abs=1e-12)
    assert diff.separated
    assert diff.verdict == "a > b"
    assert all(d > 0 for d in diff.seed_diffs)
    flipped = _diff(err_b, err_a, n_boot=200)
    assert flipped.verdict == "a < b"


def test_noisy_shift_intervals_bracket_the_true_mean() -> None:
    rng = np.random.default_rng(3)
    err_b = rng.uniform(0.5, 2.0, size=(3, 60))
    err_a = err_b + 0.3 + rng.normal(0.0, 0.1, size=(1, 60))
    diff = _diff(err_a, err_b, seed=4)
    assert _contains(diff.t_low, diff.t_high, 0.3)
    assert _contains(diff.boot_low, diff.boot_high, 0.3)
    assert diff.t_low > 0 and diff.boot_low > 0
    assert diff.separated and diff.verdict == "a > b"
    # one seed each: bootstrap and t intervals of a mean of 60 normal-ish samples nearly agree
    one = _diff(err_a[:1], err_b[:1], seed=4)
    assert _contains(one.t_low, one.t_high, 0.3) and one.separated
    assert one.boot_high - one.boot_low == pytest.approx(one.t_high - one.t_low, rel=0.2)


def test_one_lucky_seed_prevents_separation() -> None:
    rng = np.random.default_rng(5)
    base = rng.uniform(1.0, 2.0, size=40)
    err_a = np.stack([base - 0.2 + rng.normal(0, 0.01, 40) for _ in range(3)])
    # seed 2 of model b is much better than its others: it beats every seed of a
    err_b = np.stack([base, base, base - 0.3]) + rng.normal(0, 0.01, (3, 40))
    diff = _diff(err_a, err_b)
    assert diff.mean == pytest.approx(-0.1, abs=0.01)
    # over drops alone (seeds averaged first, as before issue 21) the pair looks separated
    drops_only = t_interval(err_a.mean(axis=0) - err_b.mean(axis=0))
    assert drops_only.high < 0
    positive = [i for i, d in enumerate(diff.seed_diffs) if d > 0]
    assert positive == [2, 5, 8]  # (i, 2) for every seed i of a, row-major
    # the seed variance of b (per-seed means base, base, base - 0.3) widens both intervals
    assert diff.seeds_sampled
    assert diff.t_low < 0 < diff.t_high and diff.boot_low < 0 < diff.boot_high
    assert not diff.separated and not diff.separated_unadjusted
    assert diff.verdict == "not separated"
    reason = v.not_separated_reason(diff)
    assert reason.startswith("t and bootstrap intervals contain 0; few seeds (3 and 3, df 2)")
    # the drop level, stated as what it is: these trained models, not the procedure
    assert "at the drop level a < b" in reason and "not for the training procedure" in reason


def _diverging_pair() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(6)
    err_a = rng.uniform(0.0, 1.0, size=(2, 12))
    err_b = rng.uniform(0.0, 1.0, size=(3, 12))
    err_a[0, 1] = np.nan
    err_a[1, 4], err_b[2, 4] = np.inf, -np.inf
    err_b[1, 9] = np.inf
    return err_a, err_b


def test_non_finite_drops_are_scored_by_the_cap() -> None:
    err_a, err_b = _diverging_pair()
    diff = _diff(err_a, err_b, seed=7)
    cap = max(err_a[np.isfinite(err_a)].max(), err_b[np.isfinite(err_b)].max())
    capped_a = np.where(np.isfinite(err_a), err_a, cap)
    capped_b = np.where(np.isfinite(err_b), err_b, cap)
    assert diff.n_drops == 12
    assert (diff.n_diverged_a, diff.n_diverged_b) == (2, 2)
    assert diff == _diff(capped_a, capped_b, seed=7, n_diverged=(2, 2))
    expected = capped_a.mean(axis=0) - capped_b.mean(axis=0)
    assert diff.mean == pytest.approx(expected.mean(), rel=1e-12)


def test_non_finite_drops_are_excluded_on_request() -> None:
    err_a, err_b = _diverging_pair()
    diff = _diff(err_a, err_b, seed=7, diverged="drop")
    keep = np.ones(12, dtype=bool)
    keep[[1, 4, 9]] = False
    clean = _diff(err_a[:, keep], err_b[:, keep], seed=7)
    assert diff.n_drops == 9
    assert diff == replace(clean, n_diverged_a=2, n_diverged_b=2)
    expected = err_a[:, keep].mean(axis=0) - err_b[:, keep].mean(axis=0)
    assert diff.mean == pytest.approx(expected.mean(), rel=1e-12)
    with pytest.raises(ValueError, match="diverged must be one of"):
        _diff(err_a, err_b, diverged="ignore")


def test_fewer_than_two_finite_drops_give_nan_intervals() -> None:
    err_a = np.array([[1.0, np.nan, 3.0]])
    err_b = np.array([[0.5, 1.0, np.inf]])
    diff = _diff(err_a, err_b, diverged="drop")
    assert diff.n_drops == 1
    assert diff.mean == pytest.approx(0.5)
    assert all(np.isnan([diff.t_low, diff.t_high, diff.boot_low, diff.boot_high]))
    assert np.isnan(diff.p_value) and np.isnan(diff.p_holm)
    assert not diff.separated and diff.verdict == "not separated"
    # capped (the default), every drop is scored: a = [1, 3, 3], b = [0.5, 1, 3]
    capped = _diff(err_a, err_b)
    assert capped.n_drops == 3 and capped.mean == pytest.approx(2.5 / 3)
    # nothing finite at all: nothing to cap with, no drop to score
    empty = _diff(np.array([np.nan, np.inf]), np.array([np.inf, np.nan]))
    assert empty.n_drops == 0 and np.isnan(empty.mean) and not empty.separated
    assert json.loads(json.dumps(empty.to_dict(), allow_nan=False))["mean"] is None
    assert "only 0 finite drops" in v.separation_sentence([empty], "h = 1")


def test_one_dimensional_input_is_one_seed() -> None:
    err_a = np.array([1.0, 2.0, 3.5])
    err_b = np.array([0.5, 1.0, 1.0])
    assert _diff(err_a, err_b) == _diff(err_a[np.newaxis], err_b[np.newaxis])
    assert len(_diff(err_a, err_b).seed_diffs) == 1


def test_mismatched_drops_and_bad_arguments_raise() -> None:
    with pytest.raises(ValueError, match="drop counts"):
        _diff(np.zeros((2, 3)), np.zeros((2, 4)))
    with pytest.raises(ValueError, match="confidence"):
        _diff(np.zeros(3), np.zeros(3), confidence=1.0)
    with pytest.raises(ValueError, match="n_seeds"):
        _diff(np.zeros((1, 2, 3)), np.zeros((1, 2, 3)))


def test_bootstrap_is_deterministic_for_a_given_seed() -> None:
    rng = np.random.default_rng(8)
    err_a, err_b = rng.normal(1.0, 0.3, (2, 25)), rng.normal(1.0, 0.3, (2, 25))
    first, second = _diff(err_a, err_b, seed=11), _diff(err_a, err_b, seed=11)
    assert (first.boot_low, first.boot_high) == (second.boot_low, second.boot_high)
    other = _diff(err_a, err_b, seed=12)
    assert (first.boot_low, first.boot_high) != (other.boot_low, other.boot_high)


def test_chunked_bootstrap_is_deterministic_and_consistent() -> None:
    samples = np.random.default_rng(9).normal(0.2, 1.0, 50)
    kw = {"confidence": 0.9, "n_boot": 3000}
    whole = s.bootstrap_mean_interval(samples, rng=np.random.default_rng(1), **kw)
    chunked = [
        s.bootstrap_mean_interval(samples, rng=np.random.default_rng(1), max_elements=777, **kw)
        for _ in range(2)
    ]
    assert chunked[0] == chunked[1]
    assert chunked[0] == pytest.approx(whole, abs=0.03)


def test_compare_all_pairs_are_independent_of_other_models() -> None:
    rng = np.random.default_rng(10)
    errors = {name: rng.uniform(0.0, 1.0, (3, 20)) for name in ("rbf", "dkn", "combined")}
    three = s.compare_all(errors, n_boot=300, seed=2)
    assert [(d.model_a, d.model_b) for d in three] == [
        ("rbf", "dkn"),
        ("rbf", "combined"),
        ("dkn", "combined"),
    ]
    two = s.compare_all({k: errors[k] for k in ("rbf", "dkn")}, n_boot=300, seed=2)
    # only the Holm adjustment depends on the family (nothing diverged here: no cap)
    assert len(two) == 1 and two[0] == replace(three[0], p_holm=two[0].p_value,
                                                   drop_p_holm=two[0].drop_p_value,
                                                   family_size=1)
    assert three[0].family_size == 3 and three[0].p_holm >= three[0].p_value
    assert s.compare_all(errors, n_boot=300, seed=3)[0] != three[0]


def test_t_interval_coverage_is_near_nominal() -> None:
    rng = np.random.default_rng(12)
    true_mean, covered, reps = 0.25, 0, 400
    for _ in range(reps):
        err_b = rng.uniform(0.0, 1.0, size=15)
        err_a = err_b + rng.normal(true_mean, 0.5, size=15)
        diff = _diff(err_a, err_b, n_boot=50, seed=int(rng.integers(2**31)))
        covered += _contains(diff.t_low, diff.t_high, true_mean)
    assert 0.90 <= covered / reps <= 0.99


def test_seed_spread_by_hand() -> None:
    err = np.array([[1.0, 3.0], [2.0, 4.0], [6.0, 8.0]])
    spread = s.seed_spread(err)
    # per-seed means 2, 3, 7: mean 4, sample variance ((-2)^2 + (-1)^2 + 3^2) / 2 = 7
    assert spread == s.SeedSpread(
        mean=4.0, std=pytest.approx(np.sqrt(7.0)), low=2.0, high=7.0, n_seeds=3
    )
    one = s.seed_spread(np.array([1.0, 2.0, np.nan]))
    assert one == s.SeedSpread(mean=1.5, std=0.0, low=1.5, high=1.5, n_seeds=1)
    # a drop non-finite for one seed is dropped for every seed
    partial = s.seed_spread(np.array([[1.0, np.inf], [3.0, 5.0]]))
    assert (partial.mean, partial.low, partial.high) == (2.0, 1.0, 3.0)


def test_to_dict_is_plain_json() -> None:
    rng = np.random.default_rng(13)
    diff = _diff(rng.uniform(size=(2, 8)), rng.uniform(size=(2, 8)), n_boot=100)
    out = diff.to_dict()
    assert json.loads(json.dumps(out, allow_nan=False)) == out
    assert out["model_a"] == "a" and out["n_drops"] == 8 and isinstance(out["seed_diffs"], list)
    assert isinstance(out["separated"], bool) and len(out["seed_diffs"]) == 4


def test_separation_sentence_lists_separated_pairs_first() -> None:
    rng = np.random.default_rng(14)
    base = rng.uniform(1.0, 2.0, (3, 30))
    errors = {
        "rbf": base + rng.normal(0, 0.05, (3, 30)),
        "dkn": base + rng.normal(0, 0.05, (3, 30)),
        "combined": base - 0.5 + rng.normal(0, 0.05, (3, 30)),
    }
    diffs = s.compare_all(errors, n_boot=500)
    assert [d.separated for d in diffs] == [False, True, True]
    text = v.separation_sentence(diffs, "h = 10")
    assert text.startswith("At h = 10: rbf > combined (")
    assert "seeds sampled (3 and 3)" in text and "Holm-adjusted" in text
    assert "over 3 pairs" in text
    assert text.index("dkn > combined") < text.index("rbf and dkn are not separated")
    assert "contain" in text and "95% t with seed variance [" in text and text.endswith(").")
    assert v.separation_sentence([], "h = 10") == "At h = 10: no model pairs to compare."


def test_exact_mcnemar_counts_only_discordant_tasks() -> None:
    # 10 tasks: both succeed on 4, both fail on 2, a alone on 0, b alone on 4
    a = [True] * 4 + [False] * 2 + [False] * 4
    b = [True] * 4 + [False] * 2 + [True] * 4
    out = s.exact_mcnemar(a, b)
    assert (out["b01"], out["b10"], out["n"]) == (4, 0, 10)
    assert out["rate_diff"] == pytest.approx(-0.4)
    assert out["p_value"] == pytest.approx(2 * 0.5**4)  # both-sided binomial, 4 of 4
    assert s.exact_mcnemar(a, a)["p_value"] == 1.0
    with pytest.raises(ValueError, match="same tasks"):
        s.exact_mcnemar(a, b[:3])


def test_wilson_and_mean_interval() -> None:
    low, high = s.wilson_interval(8, 8, 0.95)
    assert high == 1.0 and 0.6 < low < 0.7
    assert all(np.isnan(s.wilson_interval(0, 0, 0.95)))
    iv = s.mean_interval(np.array([1.0, 2.0, 3.0]), 0.95)
    assert iv["mean"] == 2.0 and iv["low"] < 2.0 < iv["high"]
