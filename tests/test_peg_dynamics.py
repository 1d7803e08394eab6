"""Equations of motion and integration of the peg: invariants that can fail."""

from __future__ import annotations

import math

import numpy as np
import pytest

from koopcli.systems.peg import (
    Peg,
    PegConfig,
    PegGeometry,
    contact_labels,
    mechanical_energy,
    penetration_depth,
    state_derivative,
)
from koopcli.systems.peg.integrate import integrate_fast
from tests.peg_helpers import integrate_dopri

GEO = PegGeometry()
A = GEO.half_hole
W = GEO.peg_width
L = GEO.peg_length
YC = -GEO.chamfer_depth
OCY = GEO.rounding_centres()[1][1]
FADE = GEO.side_fade
MIRROR = np.array([-1.0, 1.0, -1.0, -1.0, 1.0, -1.0])


@pytest.fixture(scope="module")
def drops():
    """Eight default drops, their config and result."""
    cfg = PegConfig()
    peg = Peg(cfg)
    x0 = peg.sample_initial_states(8, np.random.default_rng(7))
    return peg, x0, peg.simulate(x0, cfg.time_grid())


def test_free_flight_accelerations_are_exactly_ballistic():
    peg = Peg(PegConfig())
    rng = np.random.default_rng(0)
    n = 500
    x = np.column_stack(
        [
            rng.uniform(-0.05, 0.05, n),
            rng.uniform(0.04, 0.1, n),  # lowest corner above the top surface
            rng.uniform(-0.3, 0.3, n),
            rng.normal(size=(n, 3)),
        ]
    )
    f = state_derivative(peg.geometry, peg.physics, x)
    np.testing.assert_array_equal(f[:, :3], x[:, 3:])
    np.testing.assert_array_equal(f[:, 3:], np.tile([0.0, -9.81, 0.0], (n, 1)))
    assert not contact_labels(peg.geometry, x).any()


def test_free_flight_trajectory_is_ballistic(drops):
    peg, x0, res = drops
    t = res.t
    first = np.argmax(res.per_sample["contact"] > 0, axis=1)
    for i in range(len(x0)):
        k = first[i] - 1  # last sample before the first contact
        tt = t[: k + 1]
        exact = np.column_stack(
            [
                x0[i, 0] + x0[i, 3] * tt,
                x0[i, 1] + x0[i, 4] * tt - 0.5 * 9.81 * tt**2,
                x0[i, 2] + x0[i, 5] * tt,
            ]
        )
        np.testing.assert_allclose(res.x[i, : k + 1, :3], exact, rtol=0, atol=1e-14)


def test_energy_never_increases_with_damping_and_friction(drops):
    peg, _, res = drops
    e = mechanical_energy(peg.geometry, peg.physics, res.x)
    # Allowance: integrator tolerance on ~0.05 J of energy.
    rise = e - np.minimum.accumulate(e, axis=1)
    assert rise.max() < 1e-9
    assert np.all(e[:, -1] < e[:, 0] - 1e-3)  # and it does dissipate


def _single_impacts() -> dict[str, list[float]]:
    th = 0.02
    y = YC - 10e-3 + L / 2
    s = (YC - 0.2e-3 - y + 0.5 * W * math.sin(th)) / math.cos(th)
    x = -A + 0.3e-3 + 0.5 * W * math.cos(th) + s * math.sin(th)
    return {
        "corner on chamfer": [-(A + 0.5 * GEO.chamfer_width) + W / 2, 0.5 * YC + 1e-3 + L / 2]
        + [0.0, 0.0, -0.5, 0.0],
        "corner on rounded C": [-A - 0.3e-3 + W / 2, YC + 1e-3 + L / 2, 0.0, 0.0, -0.5, 0.0],
        "side on rounded C": [x, y, th, -0.3, 0.0, 0.0],
        # The corner half a fade length below the rounding's centre: contact in the fade.
        "side on C near the corner": [-A + W / 2 + 0.3e-3, OCY - 0.5 * FADE + L / 2, 0.0]
        + [-0.3, 0.0, 0.0],
    }


@pytest.mark.parametrize(("case", "x0"), list(_single_impacts().items()))
def test_energy_is_conserved_without_damping_friction_and_gravity(case, x0):
    cfg = PegConfig(damping=0.0, friction_coefficient=0.0, gravity=0.0, rtol=1e-10, atol=1e-13)
    peg = Peg(cfg)
    t = np.arange(0.0, 0.02, 1e-4)
    res = peg.simulate(np.array([x0]), t)
    labels = res.per_sample["contact"][0]
    on = np.flatnonzero(labels)
    assert on.size, f"{case}: no impact"
    end = on[0] + np.argmax(labels[on[0] :] == 0)
    e = mechanical_energy(peg.geometry, peg.physics, res.x[0])
    first = e[: end + 3]
    assert np.ptp(first) / first[0] < 1e-7, case
    # Later impacts (the peg rattles in the hole, elastically) conserve it too.
    assert np.ptp(e) / e[0] < 1e-7, case


def test_side_contact_near_a_corner_exercises_the_fade_window():
    """The 'side on C near the corner' impact must pass through 0 < u < side_fade."""
    cfg = PegConfig(damping=0.0, friction_coefficient=0.0, gravity=0.0, rtol=1e-10, atol=1e-13)
    peg = Peg(cfg)
    x0 = np.array([_single_impacts()["side on C near the corner"]])
    x = peg.simulate(x0, np.arange(0.0, 0.004, 1e-4)).x[0]
    (_, _), (ocx, ocy) = GEO.rounding_centres()
    c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
    xi_x = c * (ocx - x[:, 0]) + s * (ocy - x[:, 1])
    xi_y = -s * (ocx - x[:, 0]) + c * (ocy - x[:, 1])
    delta = GEO.radius_c - (-xi_x - W / 2)  # rounded C into the left side
    u = xi_y + L / 2
    assert np.any((delta > 0) & (u > 0) & (u < FADE))


def test_mirrored_drop_gives_the_mirrored_trajectory(drops):
    peg, x0, res = drops
    mirrored = peg.simulate(x0[:3] * MIRROR, res.t)
    np.testing.assert_allclose(mirrored.x, res.x[:3] * MIRROR, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(mirrored.per_sample["contact"], res.per_sample["contact"][:3])


def test_penetration_is_a_small_fraction_of_the_peg_width(drops):
    peg, _, res = drops
    pen = penetration_depth(peg.geometry, res.x)
    assert 0 < pen.max() < 0.01 * W


def test_results_converge_as_the_tolerance_tightens(drops):
    peg, x0, res = drops
    g = peg.geometry.as_array()
    p = peg.physics.as_array(peg.geometry)
    tight = integrate_fast(g, p, x0, res.t, 1e-10, 1e-13)
    # Default tolerance (rtol 1e-8): end positions within 1 um, tilts within 1e-5 rad.
    np.testing.assert_allclose(res.x[:, -1, :2], tight[:, -1, :2], rtol=0, atol=1e-6)
    np.testing.assert_allclose(res.x[:, -1, 2], tight[:, -1, 2], rtol=0, atol=1e-5)
    loose = integrate_fast(g, p, x0, res.t, 1e-6, 1e-9)
    err_loose = np.abs(loose[:, :, :2] - tight[:, :, :2]).max()
    err_default = np.abs(res.x[:, :, :2] - tight[:, :, :2]).max()
    assert err_default < err_loose


def test_dopri5_agrees_with_rosenbrock(drops):
    peg, x0, res = drops
    g = peg.geometry.as_array()
    p = peg.physics.as_array(peg.geometry)
    x = integrate_dopri(g, p, x0[:2], res.t, 1e-10, 1e-12)
    np.testing.assert_allclose(x[:, :, :2], res.x[:2, :, :2], rtol=0, atol=1e-6)


def test_hunt_crossley_also_dissipates():
    cfg = PegConfig(contact_model="hunt_crossley")
    peg = Peg(cfg)
    x0 = peg.sample_initial_states(4, np.random.default_rng(3))
    res = peg.simulate(x0, cfg.time_grid())
    e = mechanical_energy(peg.geometry, peg.physics, res.x)
    assert (e - np.minimum.accumulate(e, axis=1)).max() < 1e-9
    assert penetration_depth(peg.geometry, res.x).max() < 0.01 * W
