"""A rounded C pressing into a flat peg side: full k*d up to the corner region.

The force of the disc-on-side contact is ``W(u) k d`` with a window ``W`` that is 1
except within ``side_fade`` (0.2 mm) of a peg corner. A rigid C at depth ``d`` in a side
meets the peg corner itself when the contact is about ``sqrt(2 r_C d)`` from it, so
the side must push with the full ``k d`` until about there; a fade of one rounding
radius (1 mm, the old rule) made the peg's corners 1 mm soft.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from koopcli.systems.peg import PegGeometry, PegPhysics, signed_distance, state_derivative
from koopcli.systems.peg.contact import rhs
from koopcli.systems.peg.jacobian import rhs_jacobian
from tests.peg_helpers import fd_jacobian

GEO = PegGeometry()
PHYS = PegPhysics()
W, L, R_C = GEO.peg_width, GEO.peg_length, GEO.radius_c
K = PHYS.stiffness
FADE = GEO.side_fade
(_, _), OC = GEO.rounding_centres()
D = 1e-5  # penetration, m: 10 N, the scale of a tight wedge
# Tilt at which the side line, tangent to the rounding, leaves the hole wall closest to
# the contact: the side crosses the wall about r tan(theta/2) + d/sin(theta) below it,
# smallest (sqrt(2 r d)) at theta = sqrt(2 d / r).
THETA = math.sqrt(2 * D / R_C)
CORNER_REGION = math.sqrt(2 * R_C * D)  # 0.14 mm


def _rot(th: float) -> np.ndarray:
    return np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])


def side_pressed_by_c(u: float, d: float = D, theta: float = THETA) -> np.ndarray:
    """State (at rest) with the left rounded C ``d`` deep in the peg's left side, the
    contact ``u`` above the bottom-left corner."""
    xi = np.array([-W / 2 - (R_C - d), -L / 2 + u])  # the rounding's centre, body frame
    x = np.asarray(OC) - _rot(theta) @ xi
    return np.array([x[0], x[1], theta, 0.0, 0.0, 0.0])


def _corners(y: np.ndarray) -> np.ndarray:
    body = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * [W / 2, L / 2]
    return y[:2] + body @ _rot(y[2]).T


def _contact_force(y: np.ndarray) -> tuple[np.ndarray, float]:
    """Total contact force (N, body frame) and torque (N m) on the peg at rest."""
    f = state_derivative(GEO, PHYS, y)
    force = PHYS.mass * np.array([f[3], f[4] + PHYS.gravity])
    return _rot(y[2]).T @ force, PHYS.inertia(GEO) * f[5]


def _smoothstep(z: np.ndarray) -> np.ndarray:
    z = np.clip(z, 0.0, 1.0)
    return z**3 * (10 - 15 * z + 6 * z**2)


def test_mid_side_force_is_k_d_along_the_normal():
    y = side_pressed_by_c(0.5 * L, theta=0.02)  # nearly upright, clear of both walls
    assert signed_distance(GEO, _corners(y))[0].min() > 1e-4  # no corner touches
    force, torque = _contact_force(y)
    # The C pushes the left side to the right (body +x) with k d, at the contact point.
    np.testing.assert_allclose(force, [K * D, 0.0], rtol=1e-9, atol=1e-9 * K * D)
    lever = -L / 2 + 0.5 * L  # contact height above the centre of mass, body frame
    assert torque == pytest.approx(-lever * K * D, abs=1e-9 * K * D * L)


def test_force_is_full_until_the_corner_region_and_fades_only_within_it():
    u = np.concatenate([np.linspace(1e-6, 2e-3, 2001), [5e-3, 1e-2, 0.02]])
    free = []
    for ui in u:
        y = side_pressed_by_c(ui)
        if signed_distance(GEO, _corners(y))[0].min() <= 0.0:
            continue  # the corner touches the wall or the rounding: a second contact
        free.append(ui)
        force, _ = _contact_force(y)
        w = _smoothstep(ui / FADE)
        dw = 30 * (ui / FADE) ** 2 * (1 - ui / FADE) ** 2 / FADE if ui < FADE else 0.0
        # Normal: W k d. Along the side: the window's slope, dW/du k d^2 / 2, pushing the
        # peg up its axis, which moves the contact towards the corner (lowering W k d^2/2).
        np.testing.assert_allclose(force[0], w * K * D, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(force[1], dw * 0.5 * K * D * D, rtol=1e-9, atol=1e-12)
        if ui >= FADE:
            assert force[0] == pytest.approx(K * D, rel=1e-12), ui
    free = np.array(free)
    # Full k d from one fade length plus the corner region (0.34 mm) on: inside the old
    # 1 mm fade, which gave 0.16 k d at 0.3 mm and 0.5 k d at 0.5 mm.
    assert free.min() < FADE  # and the fade itself is exercised without a corner contact
    assert np.all(free >= CORNER_REGION * 0.9)  # below that the corner always touches
    for ui in (FADE + CORNER_REGION, 0.3e-3, 0.5e-3, 0.9e-3):
        y = side_pressed_by_c(ui)
        assert signed_distance(GEO, _corners(y))[0].min() > 0.0, ui
        force, _ = _contact_force(y)
        assert force[0] == pytest.approx(K * D, rel=1e-12), ui


def test_total_force_is_continuous_as_the_contact_runs_off_the_corner():
    """From mid-side to past the corner (the corner then rides the rounding itself)."""
    u = np.linspace(-0.4e-3, 1e-3, 7001)  # steps of 0.2 um
    f = np.array([_contact_force(side_pressed_by_c(ui))[0] for ui in u])
    mag = np.linalg.norm(f, axis=1)
    assert np.max(np.abs(np.diff(f, axis=0))) < 0.01 * K * D
    assert mag[u >= FADE + CORNER_REGION].min() == pytest.approx(K * D, rel=1e-9)
    # Past the corner only the corner's own contact acts: it is inside the rounding
    # until it leaves it (d - u^2 / (2 r) > 0), so the force never drops to zero there.
    off = (u < 0) & (u > -0.8 * CORNER_REGION)
    assert np.all(mag[off] > 0.0)


def _check_jacobian(geo: PegGeometry, phys: PegPhysics, y: np.ndarray) -> None:
    g = geo.as_array()
    p = phys.as_array(geo)
    f, jac, f_ref = np.empty(6), np.empty((6, 6)), np.empty(6)
    rhs_jacobian(g, p, y, f, jac)
    rhs(g, p, y, f_ref)
    np.testing.assert_allclose(f, f_ref, rtol=1e-12, atol=1e-9)
    assert np.any(jac[3:] != 0.0)  # in contact
    fd = fd_jacobian(g, p, y)
    scale = np.abs(fd).max(axis=1, keepdims=True) + 1.0
    assert np.max(np.abs(jac - fd) / scale) < 1e-4


@pytest.mark.parametrize("model", ["kelvin_voigt", "hunt_crossley"])
@pytest.mark.parametrize("u", [0.05e-3, 0.1e-3, 0.17e-3, 0.5e-3])
def test_jacobian_in_the_short_fade(model, u):
    """The window's slope and curvature over 0.2 mm, moving (damping and friction on)."""
    y = side_pressed_by_c(u)
    y[3:] = [-2e-3, 1.5e-3, 0.05]  # slipping slower than v_eps: tanh not saturated
    _check_jacobian(GEO, PegPhysics(contact_model=model), y)
