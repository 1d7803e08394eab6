"""Eq. (6) pointwise, its slope, and the dissipation it implies."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from koopcli.systems.block import StribeckFriction

LAW = StribeckFriction(
    breakaway_force=5.0, coulomb_force=4.0, viscous_coefficient=0.5, breakaway_velocity=0.1
)


def eq6_by_hand(v: float) -> float:
    # Written out from the paper with the Simscape thresholds, independent of the module.
    v_st = 0.1 * math.sqrt(2.0)
    v_c = 0.1 / 10.0
    stribeck = math.sqrt(2 * math.e) * (5.0 - 4.0) * (v / v_st) * math.exp(-((v / v_st) ** 2))
    return stribeck + 4.0 * math.tanh(v / v_c) + 0.5 * v


@pytest.mark.parametrize("v", [-2.0, -0.3, -0.1414, -0.01, 0.0, 1e-4, 0.005, 0.05, 0.1414, 1.7])
def test_eq6_pointwise(v: float) -> None:
    assert float(LAW.force(v)) == pytest.approx(eq6_by_hand(v), rel=1e-12, abs=1e-14)


def test_peak_at_stribeck_velocity_reaches_breakaway() -> None:
    # With v_c << v_st the Stribeck bump plus Coulomb peaks near F_brk at v_st.
    v = np.linspace(0.0, 1.0, 200001)
    f = LAW.force(v)
    assert f.max() == pytest.approx(5.0 + 0.5 * v[f.argmax()], rel=2e-3)


@given(st.floats(-5, 5, allow_nan=False))
def test_odd_and_dissipative(v: float) -> None:
    assert float(LAW.force(-v)) == pytest.approx(-float(LAW.force(v)), abs=1e-12)
    assert v * float(LAW.force(v)) >= 0.0


@given(st.floats(-1, 1, allow_nan=False))
def test_slope_matches_finite_difference(v: float) -> None:
    h = 1e-7
    fd = (float(LAW.force(v + h)) - float(LAW.force(v - h))) / (2 * h)
    assert float(LAW.slope(v)) == pytest.approx(fd, rel=1e-5, abs=1e-3)
