"""Verdicts that read true (issue 32): floating-point noise is "equal", a refinement that
returned its base reads "= base", a small pre-declared primary family carries the headline
verdicts, and a pair with few seeds also gets its drop-level verdict."""

from __future__ import annotations

import numpy as np
import pytest

from koopcli import stats as s
from koopcli.metrics_schema import Comparison
from koopcli.params import EvaluateConfig
from koopcli.report.summary import oriented, short_verdict, verdict_text
from koopcli.report.verdicts import not_separated_reason, separation_sentence
from koopcli.stages.evaluate import compare_family, family_intervals, primary_pairs


def _diff(err_a: np.ndarray, err_b: np.ndarray, **kw) -> s.PairedDifference:
    return s.paired_difference(err_a, err_b, model_a=kw.pop("a", "a"), model_b=kw.pop("b", "b"),
                               rng=np.random.default_rng(0), **kw)


# --- numerical tolerance ---------------------------------------------------------------


def test_fifteen_drops_differing_by_rounding_are_equal_not_separated() -> None:
    """The issue's case: 15 drops differing by 5e-15 (sd 1e-15) gave p = 2e-13, "a > b"."""
    rng = np.random.default_rng(0)
    base = rng.uniform(0.04, 0.06, 15)
    noisy = base + 5e-15 + rng.normal(0.0, 1e-15, 15)
    diff = _diff(noisy, base)
    assert diff.verdict == "equal" and diff.equal and diff.equal_every_drop
    assert not diff.separated and not diff.separated_unadjusted and not diff.drop_separated
    assert diff.p_value == 1.0
    assert diff.tolerance == pytest.approx(s.EQUAL_RTOL * noisy.mean())
    assert "equal within numerical tolerance on every drop" in separation_sentence([diff], "h")


def test_a_zero_variance_offset_within_tolerance_has_p_one() -> None:
    """``_t_test`` gave p = 0 for a zero variance and a mean of 4.98e-15."""
    low, high, p, _ = s._t_test(4.98e-15, [(0.0, 14)], 0.95, tol=1e-11)
    assert p == 1.0 and low == high == 4.98e-15
    base = np.full(15, 0.05)
    diff = _diff(base, base + 4.98e-15)
    assert diff.mean != 0.0 and diff.p_value == 1.0 and diff.verdict == "equal"
    assert "equal within numerical tolerance" in not_separated_reason(diff)


def test_a_small_real_difference_above_the_tolerance_still_separates() -> None:
    rng = np.random.default_rng(1)
    base = rng.uniform(0.04, 0.06, 15)
    diff = _diff(base + 1e-6 + rng.normal(0.0, 1e-7, 15), base)  # 2e-5 relative
    assert not diff.equal and diff.separated and diff.verdict == "a > b"


def test_a_refinement_that_returned_its_base_reads_equals_base() -> None:
    """``rbf_ms`` returned ``rbf`` (best epoch 0): the report read ``rbf > rbf_ms (separated,
    Holm p = 0.0003)`` for a mean difference of 4.98e-15."""
    rng = np.random.default_rng(2)
    rbf = rng.uniform(0.02, 0.08, 30)
    errors = {"rbf": rbf, "rbf_ms": rbf - 4.98e-15 + rng.normal(0.0, 1e-16, 30),
              "dmd": rbf + 0.05 + rng.normal(0.0, 0.01, 30)}
    records = [Comparison.model_validate(d.to_dict()) for d in
               s.compare_all(errors, n_boot=200, primary=[("rbf_ms", "rbf")])]
    (pair,) = [r for r in records if {r.model_a, r.model_b} == {"rbf", "rbf_ms"}]
    assert pair.verdict == "equal" and pair.equal_every_drop and not pair.separated
    assert pair.primary and pair.p_value == 1.0
    d = oriented(records, "rbf_ms", "rbf")
    assert verdict_text(d).startswith("= base (rbf_ms returned rbf: equal within numerical")
    assert short_verdict(d) == "rbf_ms = base rbf (equal on every drop)"
    # the other way round it is an equality, not a "= base"
    assert short_verdict(oriented(records, "rbf", "rbf_ms")).startswith("rbf = rbf_ms")


# --- the primary family ----------------------------------------------------------------


PEG_MODELS = ["freeze", "cv", "dmd", "knn", "knn_state", "poly", "dkn", "rbf", "rbf_large",
              "rbf_uniform", "combined", "rbf_ms", "poly_ms"]


def test_primary_pairs_are_the_ordering_the_refinements_and_the_best_against_yardsticks(
) -> None:
    means = {m: 1.0 for m in PEG_MODELS} | {"combined": 0.1, "knn_state": 0.05, "dkn": None}
    pairs = primary_pairs(means)
    assert pairs[:2] == [("combined", "dkn", "ordering"), ("dkn", "rbf", "ordering")]
    assert [p for p in pairs if p[2] == "refinement"] == [("rbf_ms", "rbf", "refinement"),
                                                          ("poly_ms", "poly", "refinement")]
    # best Koopman: the lowest mean among the Koopman models (knn_state is a yardstick)
    assert [p for p in pairs if p[2] == "yardstick"] == [
        ("combined", y, "yardstick") for y in ("freeze", "cv", "dmd", "knn", "knn_state")]
    assert primary_pairs({"freeze": 1.0, "dmd": 0.5}) == []


def _peg_family(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """The peg from measured states at h = 50: combined 0.075 (3 seeds whose means spread),
    knn_state 0.014 (one seed), the other 11 models worse than combined."""
    n = 40
    drop = rng.uniform(0.8, 1.2, n)  # a shared per-drop difficulty
    seeds = np.array([[-0.02], [0.0], [0.02]])
    errors = {m: (0.2 + 0.01 * k) * drop + rng.normal(0.0, 0.01, n)
              for k, m in enumerate(PEG_MODELS)}
    errors["combined"] = 0.075 * drop + seeds + rng.normal(0.0, 0.002, (3, n))
    errors["dkn"] = 0.09 * drop + seeds + rng.normal(0.0, 0.002, (3, n))
    errors["knn_state"] = 0.014 * drop + rng.normal(0.0, 0.001, n)
    return errors


def test_few_seeds_get_the_drop_level_verdict_in_a_small_primary_family() -> None:
    """The peg's combined (3 seeds) against knn_state read "not separated": 2-4 df and Holm
    over all 78 pairs. In the primary family, with the drop-level verdict, it separates and
    says at which level."""
    errors = _peg_family(np.random.default_rng(3))
    config = EvaluateConfig(n_boot=300)
    everything = s.compare_all(errors, n_boot=300)  # before: one family of 78 pairs
    (old,) = [d for d in everything if {d.model_a, d.model_b} == {"combined", "knn_state"}]
    assert old.family_size == 78 and not old.separated and s.few_seeds(old)
    intervals = family_intervals(errors, config.confidence, config.n_boot, 0, "h50")
    records = [Comparison.model_validate(r)
               for r in compare_family(errors, intervals, config, seed=0)]
    (pair,) = [r for r in records if {r.model_a, r.model_b} == {"combined", "knn_state"}]
    primary = [r for r in records if r.primary]
    assert pair.primary and pair.question == "yardstick"
    assert pair.family_size == len(primary) < 20
    assert all(r.exploratory and r.family_size == 78 - len(primary)
               for r in records if not r.primary)
    assert pair.drop_separated and pair.drop_p_holm < 0.05
    d = oriented(records, "combined", "knn_state")
    assert not d.separated  # over seeds: 2 df
    text = short_verdict(d)
    assert text.startswith("combined > knn_state at the drop level only")
    assert "for these trained models, not for the training procedure" in text
    assert "few seeds: df 2" in text
    long = verdict_text(d)
    assert "over 9 primary pairs" in long and "at the drop level combined > knn_state" in long


def test_the_study_records_its_primary_pairs(tiny_study) -> None:
    """metrics.json marks each horizon's primary pairs and why; the rest is secondary."""
    from koopcli.metrics_schema import load_metrics

    m = load_metrics(tiny_study.data / "block" / "metrics.json")
    families = [(m.comparisons[k], {n: b.pose_nrmse[k].mean for n, b in m.models.items()})
                for k in m.horizons]
    families += [(m.measured.comparisons[k],
                  {n: b.pose_nrmse[k].mean for n, b in m.measured.models.items()})
                 for k in m.measured.horizons]
    for records, means in families:
        koopman = [n for n in means if m.models[n].role == "koopman" and means[n] is not None]
        best = min(koopman, key=lambda n: means[n])
        primary = [r for r in records if r.primary]
        assert {frozenset((r.model_a, r.model_b)) for r in primary} == {
            frozenset((best, y)) for y in ("freeze", "dmd", "knn")}
        assert all(r.question == "yardstick" and r.family_size == 3 and not r.exploratory
                   for r in primary)
        rest = [r for r in records if not r.primary]
        assert len(rest) == 12 and all(r.exploratory and r.family_size == 12 and
                                       r.question is None for r in rest)
