"""Confidence intervals and error summaries against known cases."""

from __future__ import annotations

import numpy as np
import pytest

from koopcli import metrics as m


def test_t_interval_known_case() -> None:
    ci = m.t_interval(np.array([1.0, 2.0, 3.0, 4.0, 5.0]), 0.95)
    # mean 3, s = sqrt(2.5), t_{0.975, 4} = 2.7764451
    half = 2.7764451052 * np.sqrt(2.5) / np.sqrt(5)
    assert float(ci.mean) == 3.0
    assert float(ci.low) == pytest.approx(3.0 - half, rel=1e-9)
    assert float(ci.high) == pytest.approx(3.0 + half, rel=1e-9)


def test_t_interval_covers_the_mean_at_the_nominal_rate() -> None:
    rng = np.random.default_rng(0)
    draws = rng.normal(1.0, 2.0, size=(4000, 10))
    ci = m.t_interval(draws.T, 0.95)
    coverage = np.mean((ci.low <= 1.0) & (1.0 <= ci.high))
    assert 0.935 < coverage < 0.965


def test_errors_are_zero_for_a_perfect_prediction() -> None:
    x = np.random.default_rng(1).normal(size=(3, 20, 2))
    nerr = m.normalised_error(x, x, np.array([1.0, 2.0]))
    assert np.all(nerr == 0)
    assert np.all(m.horizon_rmse(nerr, 10) == 0)
    assert np.all(m.rmse_per_state(x, x) == 0)


def test_normalised_error_by_hand() -> None:
    true = np.zeros((1, 2, 2))
    pred = np.array([[[0.0, 0.0], [3.0, 8.0]]])
    nerr = m.normalised_error(pred, true, np.array([1.0, 2.0]))
    # step 1: (3/1, 8/2) -> RMS sqrt((9 + 16) / 2)
    assert nerr[0, 1] == pytest.approx(np.sqrt(12.5))
    assert m.horizon_rmse(nerr, 5)[0] == pytest.approx(np.sqrt(12.5))


def test_masked_rmse_skips_step_zero_and_empty_masks() -> None:
    nerr = np.array([[9.0, 1.0, 3.0]])
    value, count = m.masked_rmse(nerr, np.array([[True, True, False]]))
    assert (value, count) == (1.0, 1)
    value, count = m.masked_rmse(nerr, np.zeros((1, 3), bool))
    assert np.isnan(value) and count == 0


def test_spectral_summary_and_json_safety() -> None:
    s = m.spectral_summary(np.array([0.5, 1.0, 1.2j, -1.01]))
    assert s == {"spectral_radius": 1.2, "n_eig_outside_unit_circle": 2}
    assert m.json_safe({"a": np.float64(np.inf), "b": [np.int64(2), np.nan]}) == {
        "a": None,
        "b": [2, None],
    }
