"""A sharp chamfer top A (``radius_a = 0``, as in the paper's Fig. 4, which rounds only C)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from koopcli.systems.peg import (
    Peg,
    PegConfig,
    PegGeometry,
    PegPhysics,
    chamfer_outline,
    mechanical_energy,
    signed_distance,
)
from koopcli.systems.peg.contact import rhs
from koopcli.systems.peg.jacobian import rhs_jacobian
from koopcli.systems.peg.rodas import feature_length
from tests.peg_helpers import fd_jacobian

SHARP = PegGeometry(radius_a=0.0)
W, L = SHARP.peg_width, SHARP.peg_length
A_LEFT = np.array([-(SHARP.half_hole + SHARP.chamfer_width), 0.0])
S, C = math.sin(SHARP.chamfer_angle), math.cos(SHARP.chamfer_angle)


def _rot(th: float) -> np.ndarray:
    return np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])


def _body(y: np.ndarray, p: np.ndarray) -> np.ndarray:
    """World points ``p`` (..., 2) in the body frame of state ``y``."""
    return (np.asarray(p) - y[:2]) @ _rot(y[2])


def vertex_under_bottom_face(u: float, gap: float, theta: float = -0.05) -> np.ndarray:
    """At rest, with A ``gap`` below the bottom face (negative: inside), ``u`` from its
    left corner; tilted clockwise so the bottom-right corner hangs over the hole."""
    xi = np.array([-W / 2 + u, -L / 2 - gap])
    x = A_LEFT - _rot(theta) @ xi
    return np.array([x[0], x[1], theta, 0.0, 0.0, 0.0])


def test_sharp_a_geometry():
    (oax, oay), _ = SHARP.rounding_centres()
    assert (oax, oay) == pytest.approx(tuple(A_LEFT), abs=1e-15)
    assert SHARP.tangent_lengths()[0] == 0.0
    out = chamfer_outline(SHARP, n_arc=16)
    assert out["left"].shape == chamfer_outline(PegGeometry(), n_arc=16)["left"].shape
    np.testing.assert_allclose(out["left"][1:17], np.tile(A_LEFT, (16, 1)), atol=1e-15)
    sd, _, _ = signed_distance(SHARP, out["surface"])
    assert np.abs(sd).max() < 1e-12
    # Outside, in the cone of normals at A: the distance to the point A.
    for ang in np.linspace(math.atan2(C, S), 0.5 * math.pi, 7)[1:-1]:  # chamfer to top
        n = np.array([math.cos(ang), math.sin(ang)])
        sd, normal, f = signed_distance(SHARP, A_LEFT + 2e-4 * n)
        assert sd == pytest.approx(2e-4, abs=1e-15) and f == 2
        np.testing.assert_allclose(normal, n, atol=1e-12)
    # Inside: the nearer of the two faces, the top or the chamfer (a ridge between them).
    p_top = A_LEFT + np.array([-1e-4, -2e-5])
    p_ch = A_LEFT + np.array([1e-5, -1e-4])
    assert signed_distance(SHARP, p_top)[0] == pytest.approx(-2e-5, abs=1e-15)
    assert signed_distance(SHARP, p_ch)[0] == pytest.approx(
        S * p_ch[0] + C * p_ch[1] - S * A_LEFT[0], abs=1e-15
    )
    assert signed_distance(SHARP, p_ch)[2] == 3


def test_step_limit_does_not_depend_on_a_sharp_a():
    assert feature_length(SHARP.as_array()) == SHARP.side_fade
    assert feature_length(PegGeometry(radius_a=1e-4).as_array()) == 1e-4
    assert feature_length(PegGeometry(radius_c=1e-4, side_fade=5e-4).as_array()) == 1e-4


def test_vertex_pushes_into_a_flat_side_with_k_d():
    phys = PegPhysics()
    d = 1e-5
    y = vertex_under_bottom_face(5e-3, -d)
    f = np.empty(6)
    rhs(SHARP.as_array(), phys.as_array(SHARP), y, f)
    force = _rot(y[2]).T @ (phys.mass * np.array([f[3], f[4] + phys.gravity]))
    # Up the peg axis (the bottom face's inward normal), k d, nothing along the face.
    np.testing.assert_allclose(force, [0.0, phys.stiffness * d], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("model", ["kelvin_voigt", "hunt_crossley"])
@pytest.mark.parametrize(
    ("u", "gap"),
    [
        (5e-3, -1e-5),  # A in the middle of the bottom face
        (1e-4, -1e-5),  # in the fade next to the bottom-left corner
        (3e-5, -1e-5),  # nearer the corner: the left side is still farther than the face
        (1e-5, -3e-5),  # across the corner's bisector: the left side is the nearer one
    ],
)
def test_jacobian_near_a_sharp_a(model, u, gap):
    geo, phys = SHARP, PegPhysics(contact_model=model)
    g, p = geo.as_array(), phys.as_array(geo)
    y = vertex_under_bottom_face(u, gap)
    y[3:] = [1.5e-3, -2e-3, 0.04]  # slipping slower than v_eps: tanh not saturated
    f, jac, f_ref = np.empty(6), np.empty((6, 6)), np.empty(6)
    rhs_jacobian(g, p, y, f, jac)
    rhs(g, p, y, f_ref)
    np.testing.assert_allclose(f, f_ref, rtol=1e-12, atol=1e-9)
    assert np.any(jac[3:] != 0.0)
    fd = fd_jacobian(g, p, y)
    scale = np.abs(fd).max(axis=1, keepdims=True) + 1.0
    assert np.max(np.abs(jac - fd) / scale) < 1e-4


def _drops_near_a() -> np.ndarray:
    face = vertex_under_bottom_face(3e-3, 1e-3)  # the bottom face falls onto A
    # A bottom corner falling onto A itself (10 um to the chamfer side), upright.
    corner = np.array([A_LEFT[0] + 1e-5 + W / 2, 1e-3 + L / 2, 0.0, 0.0, 0.0, 0.0])
    return np.array([face, corner])


def test_sharp_a_drops_agree_between_fast_and_lsoda():
    duration = 0.15
    fast = Peg(PegConfig(radius_a=0.0, duration=duration))
    lsoda = Peg(PegConfig(radius_a=0.0, duration=duration, integrator="lsoda"))
    x0 = np.vstack([fast.sample_initial_states(2, np.random.default_rng(4)), _drops_near_a()])
    t = fast.config.time_grid()
    a = fast.simulate(x0, t)
    b = lsoda.simulate(x0, t)
    assert np.isfinite(a.x).all() and np.isfinite(b.x).all()
    np.testing.assert_allclose(a.x[:, :, :2], b.x[:, :, :2], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(a.per_trajectory["inserted"], b.per_trajectory["inserted"])
    e = mechanical_energy(fast.geometry, fast.physics, a.x)
    assert (e - np.minimum.accumulate(e, axis=1)).max() < 1e-9
    # The drops near A do touch it: the vertex inside the bottom face, and the corner
    # within 20 um of A at its first contact.
    face, corner = a.x[2], a.x[3]
    assert any(np.all(np.abs(_body(y, A_LEFT)) < [W / 2, L / 2]) for y in face)
    first = np.argmax(a.per_sample["contact"][3] > 0)
    assert np.hypot(*(_body(corner[first], A_LEFT) - [-W / 2, -L / 2])) < 2e-5


def test_vertex_contact_conserves_energy_without_damping_and_friction():
    cfg = PegConfig(
        radius_a=0.0, damping=0.0, friction_coefficient=0.0, gravity=0.0, rtol=1e-10, atol=1e-13
    )
    peg = Peg(cfg)
    x0 = vertex_under_bottom_face(3e-3, 2e-4)
    x0[4] = -0.3  # falling onto A
    res = peg.simulate(x0[None], np.arange(0.0, 0.01, 1e-4))
    assert res.per_sample["contact"].any()
    e = mechanical_energy(peg.geometry, peg.physics, res.x[0])
    assert np.ptp(e) / e[0] < 1e-7
