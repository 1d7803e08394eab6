"""A peg wedged at the geometric minimum two-point depth stays wedged; energy over a wedge.

The wedged pose is built from the geometry alone: the peg tilted by ``theta``, its left
side tangent to the left rounded C (the contact ``u`` up the side from the bottom face)
and its bottom-right corner on the right block (hole wall or rounded C). For each tilt
one ``u`` puts the corner on the surface; the smallest over all tilts is the minimum
two-point depth. With sharp edges that is Whitney's ``sqrt(W^2 - w^2)`` = 6.403 mm
(``PegGeometry.min_two_point_depth``); the 1 mm rounding at C moves it to 6.557 mm, at
the tilt where the corner sits where the rounding meets the wall.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq, minimize_scalar

from koopcli.systems.peg import (
    Peg,
    PegConfig,
    PegGeometry,
    contact_labels,
    mechanical_energy,
    signed_distance,
    two_point_contact,
)

GEO = PegGeometry()
W, L, R_C = GEO.peg_width, GEO.peg_length, GEO.radius_c
(_, _), OC = GEO.rounding_centres()
SETTLE = 0.03  # s
HOLD = 0.12  # s, after the settle
V_EPS = PegConfig().friction_velocity


def _rot(th: float) -> np.ndarray:
    return np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])


def wedge_pose(theta: float, u: float) -> np.ndarray:
    """At rest, left side tangent to the left rounded C, ``u`` above the bottom face."""
    xi = np.array([-W / 2 - R_C, -L / 2 + u])  # the rounding's centre, body frame
    x = np.asarray(OC) - _rot(theta) @ xi
    return np.array([x[0], x[1], theta, 0.0, 0.0, 0.0])


def _corner_gap(theta: float, u: float) -> float:
    y = wedge_pose(theta, u)
    corner = y[:2] + _rot(theta) @ np.array([W / 2, -L / 2])
    return float(signed_distance(GEO, corner)[0])


def wedge_depth(theta: float) -> float:
    """The ``u`` at which the bottom-right corner touches the right block, m."""
    return brentq(lambda u: _corner_gap(theta, u), 1e-3, 0.03, xtol=1e-15)


THETA_MIN = minimize_scalar(
    wedge_depth, bounds=(0.2, 0.4), method="bounded", options={"xatol": 1e-10}
).x
U_MIN = wedge_depth(THETA_MIN)
# At the minimum; 0.005 rad less (the corner on the wall, 1 um deeper); 0.003 rad more
# (the corner on the rounded C, 6 um deeper).
OFFSETS = (-0.005, 0.0, 0.003)


@pytest.fixture(scope="module")
def wedges():
    cfg = PegConfig(duration=SETTLE + HOLD)
    peg = Peg(cfg)
    x0 = np.array([wedge_pose(THETA_MIN + o, wedge_depth(THETA_MIN + o)) for o in OFFSETS])
    return peg, x0, peg.simulate(x0, cfg.time_grid())


def test_the_minimum_wedge_is_just_above_whitney():
    whitney = GEO.min_two_point_depth
    assert whitney <= U_MIN < 1.03 * whitney
    # With the corner on the wall, Whitney's construction from the rounding's centre:
    # (w + r) cos(theta) + u sin(theta) = W + r, smallest, sqrt((W + r)^2 - (w + r)^2),
    # where the corner is level with the centre: where the rounding meets the wall.
    assert U_MIN == pytest.approx(
        math.sqrt((W + GEO.clearance + R_C) ** 2 - (W + R_C) ** 2), rel=1e-6
    )
    for o in OFFSETS:
        assert wedge_depth(THETA_MIN + o) >= U_MIN


@pytest.mark.parametrize("k", range(len(OFFSETS)))
def test_a_peg_wedged_at_the_minimum_depth_stays_wedged(wedges, k):
    """Released at rest, it settles and then holds, creeping only.

    It starts with zero penetration, so it sinks (about 15 um) until the two contacts
    carry its weight. After that it must hold its two-point contact with the contacts
    sticking. With the tanh friction regularisation a contact that sticks still creeps
    at ``v_eps atanh(F_t / (mu N))``, well below ``v_eps`` while the friction demand
    ``F_t / (mu N)`` is moderate, whereas a contact that slides (a peg toppling out of
    the wedge or slipping in) saturates the tanh and moves at ``v_eps`` or more. So the
    bound is a contact-point speed below ``v_eps / 2`` (friction demand < 46%) and a
    drift below ``v_eps / 2`` held over the whole hold (60 um; toppling out moves
    millimetres).
    """
    peg, x0, res = wedges
    x = res.x[k]
    u0 = wedge_depth(THETA_MIN + OFFSETS[k])
    flag, depth = two_point_contact(GEO, x)
    assert flag[1:].all()  # from the first sample with any load on
    assert np.all(depth[1:] >= u0 - 1e-6)  # it does not back out of the hole
    hold = x[res.t >= SETTLE]
    c, s = np.cos(hold[:, 2]), np.sin(hold[:, 2])
    for bx, by in ((-W / 2, -L / 2 + u0), (W / 2, -L / 2)):  # the two contact points
        rx, ry = c * bx - s * by, s * bx + c * by
        speed = np.hypot(hold[:, 3] - hold[:, 5] * ry, hold[:, 4] + hold[:, 5] * rx)
        assert speed.max() < 0.5 * V_EPS
    drift = 0.5 * V_EPS * HOLD
    assert np.abs(hold[:, :2] - hold[0, :2]).max() < drift
    assert np.abs(hold[:, 2] - hold[0, 2]).max() < 2 * drift / W  # creep at both ends
    d_hold = depth[res.t >= SETTLE]
    assert np.abs(d_hold - d_hold[0]).max() < drift


def test_energy_never_increases_over_a_wedge(wedges):
    peg, _, res = wedges
    e = mechanical_energy(peg.geometry, peg.physics, res.x)
    # Allowance: the integrator tolerance, as for the drops in test_peg_dynamics.
    assert (e - np.minimum.accumulate(e, axis=1)).max() < 1e-9
    # Sinking into the wedge dissipates: m g dy, ~15 um at least.
    assert np.all(e[:, -1] < e[:, 0] - peg.physics.mass * peg.physics.gravity * 5e-6)


def test_energy_is_conserved_in_a_frictionless_wedge_contact():
    """Without damping and friction the peg slides through the wedge pose elastically."""
    cfg = PegConfig(damping=0.0, friction_coefficient=0.0, rtol=1e-10, atol=1e-13)
    peg = Peg(cfg)
    x0 = wedge_pose(THETA_MIN, U_MIN)[None]
    t = np.arange(0.0, 0.02, 1e-4)
    res = peg.simulate(x0, t)
    flag, _ = two_point_contact(GEO, res.x[0])
    assert flag[1:20].all()  # wedge-like: in two-point contact as it starts to slide
    assert contact_labels(GEO, res.x[0])[1:].all()
    e = mechanical_energy(peg.geometry, peg.physics, res.x[0])
    # Scale: the gravitational energy of a peg length, m g L = 0.06 J.
    scale = peg.physics.mass * peg.physics.gravity * L
    assert np.ptp(e) < 1e-9 * scale


# Drops 58 and 74 of PegConfig().sample_initial_states(100, default_rng(0)): released at
# rest, they jam at 6.61 and 6.63 mm (3% above Whitney's minimum).
BORDERLINE_DROPS = np.array(
    [
        [0.00445443678534383, 0.04741293928565508, -0.04811760580445375, 0.0, 0.0, 0.0],
        [0.00523607395200694, 0.04355265524660454, -0.02525164075381951, 0.0, 0.0, 0.0],
    ]
)


@pytest.mark.parametrize(("side_fade", "stays"), [(2e-4, True), (1e-3, False)])
def test_borderline_jams_stay_wedged_with_the_short_fade(side_fade, stays):
    """The issue's artefact: with a 1 mm fade (the old rule, one rounding radius) these
    borderline jams topple out of the hole onto the top surface; with the 0.2 mm fade
    they stay wedged to the end of the drop (also at rtol 1e-10, with LSODA, with half
    the friction velocity, and for fades of 0.1 to 0.6 mm)."""
    cfg = PegConfig(side_fade=side_fade)
    peg = Peg(cfg)
    res = peg.simulate(BORDERLINE_DROPS, cfg.time_grid())
    for x in res.x:
        flag, depth = two_point_contact(GEO, x)
        first = int(np.argmax(flag))
        if stays:
            assert flag.any() and depth[first] < 1.04 * GEO.min_two_point_depth
            assert flag[first:].all()  # wedged from the first two-point contact on
            assert abs(x[-1, 2]) < 0.35  # still at the wedge's tilt, not lying down
        else:
            assert not flag[-500:].any()
            assert abs(x[-1, 2]) > 1.5  # toppled over onto the top surface
    np.testing.assert_array_equal(res.per_trajectory["inserted"], [stays, stays])
