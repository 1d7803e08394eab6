"""The peg under an input force (Fx, Fy) at its centre of mass: invariants that can fail."""

from __future__ import annotations

import numpy as np
import pytest

from koopcli.systems.excitation import ExcitationConfig, excitation_inputs
from koopcli.systems.peg import Peg, PegConfig, mechanical_energy
from koopcli.systems.peg.contact import rhs
from koopcli.systems.peg.geometry import with_input_force
from koopcli.systems.peg.integrate import input_runs
from koopcli.systems.peg.jacobian import rhs_jacobian

G = 9.81
M = 0.1
DURATION = 0.15  # s: every default drop lands within 0.07 s


@pytest.fixture(scope="module")
def drops():
    """Six default drops over 0.15 s and their autonomous result."""
    cfg = PegConfig(duration=DURATION)
    peg = Peg(cfg)
    x0 = peg.sample_initial_states(6, np.random.default_rng(11))
    return peg, x0, peg.simulate(x0, cfg.time_grid())


def _same_bytes(a, b) -> None:
    assert a.x.tobytes() == b.x.tobytes()
    for key in a.per_sample:
        assert a.per_sample[key].tobytes() == b.per_sample[key].tobytes()
    assert a.per_trajectory.keys() == b.per_trajectory.keys()
    for key in a.per_trajectory:
        assert a.per_trajectory[key].tobytes() == b.per_trajectory[key].tobytes()


def _ballistic(x0: np.ndarray, force: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Closed-form flight (n, 6) from ``x0`` (6,) under a constant force (2,) N."""
    a = np.array([force[0] / M, force[1] / M - G])
    out = np.empty((t.size, 6))
    out[:, :2] = x0[:2] + np.outer(t, x0[3:5]) + 0.5 * np.outer(t**2, a)
    out[:, 2] = x0[2] + x0[5] * t
    out[:, 3:5] = x0[3:5] + np.outer(t, a)
    out[:, 5] = x0[5]
    return out


def _high_flight_states() -> np.ndarray:
    """Two states 0.2 m above the top surface, moving and spinning: nothing in reach."""
    return np.array([[0.01, 0.2, 0.05, 0.3, -0.2, 1.5], [-0.02, 0.25, -0.1, -0.1, 0.4, -2.0]])


def test_class_declares_its_inputs():
    assert Peg.input_names == ("Fx", "Fy")
    assert Peg.input_units == ("N", "N")
    assert Peg(PegConfig()).n_input == 2


def test_zero_input_is_simulate_bit_for_bit(drops):
    peg, x0, res = drops
    u = np.zeros((len(x0), res.t.size - 1, 2))
    _same_bytes(peg.simulate_with_input(x0, res.t, u), res)
    _same_bytes(peg.simulate_with_input(x0, res.t, -u), res)  # -0.0 is a zero force too
    # A forced drop leaves the others' bytes alone.
    u[0, 100:, 1] = -0.5
    forced = peg.simulate_with_input(x0, res.t, u)
    assert forced.x[1:].tobytes() == res.x[1:].tobytes()
    assert not np.array_equal(forced.x[0], res.x[0])


def test_zero_input_is_simulate_bit_for_bit_on_lsoda(drops):
    _, x0, _ = drops
    cfg = PegConfig(duration=0.1, integrator="lsoda")
    peg = Peg(cfg)
    t = cfg.time_grid()
    res = peg.simulate(x0[:1], t)
    _same_bytes(peg.simulate_with_input(x0[:1], t, np.zeros((1, t.size - 1, 2))), res)


def test_input_force_enters_the_right_hand_side_at_the_centre_of_mass():
    peg = Peg(PegConfig())
    g = peg.geometry.as_array()
    p = with_input_force(peg.physics.as_array(peg.geometry), 0.3, -0.7)
    f, f_jac, jac = np.empty(6), np.empty(6), np.empty((6, 6))
    for y in _high_flight_states():
        rhs(g, p, y, f)
        np.testing.assert_allclose(f[3:], [0.3 / M, -0.7 / M - G, 0.0], rtol=1e-15, atol=0)
        np.testing.assert_array_equal(f[:3], y[3:])
        rhs_jacobian(g, p, y, f_jac, jac)
        np.testing.assert_allclose(f_jac, f, rtol=1e-15, atol=0)  # x * (1/m) vs x / m
        # The force does not depend on the state: the Jacobian is that of free flight.
        expected = np.zeros((6, 6))
        expected[[0, 1, 2], [3, 4, 5]] = 1.0
        np.testing.assert_array_equal(jac, expected)


@pytest.mark.parametrize("integrator", ["fast", "lsoda"])
def test_free_flight_under_a_constant_force_is_ballistic(integrator):
    cfg = PegConfig(duration=0.05, integrator=integrator)
    peg = Peg(cfg)
    t = cfg.time_grid()
    x0 = _high_flight_states()
    force = np.array([[0.3, 0.5], [-0.2, -1.5]])
    u = np.broadcast_to(force[:, None, :], (2, t.size - 1, 2))
    calls: list[int] = []
    res = peg.simulate_with_input(x0, t, u, progress=calls.append)
    assert sum(calls) == 2
    assert not res.per_sample["contact"].any()
    # The fast path advances contact-free intervals by the exact map; LSODA to rtol 1e-8.
    tol = 1e-12 if integrator == "fast" else 1e-8
    for i in range(2):
        exact = _ballistic(x0[i], force[i], t)
        np.testing.assert_allclose(res.x[i], exact, rtol=0, atol=tol)


def test_a_force_jump_mid_flight_gives_piecewise_ballistic_flight():
    cfg = PegConfig(duration=0.05)
    peg = Peg(cfg)
    t = cfg.time_grid()
    x0 = _high_flight_states()[:1]
    k = 217  # the force jumps at t_k
    u = np.zeros((1, t.size - 1, 2))
    u[0, :k] = [0.4, 1.2]
    u[0, k:] = [-0.6, -0.3]
    assert input_runs(u[0]) == [(0, k), (k, t.size - 1)]
    x = peg.simulate_with_input(x0, t, u).x[0]
    first = _ballistic(x0[0], u[0, 0], t[: k + 1])
    np.testing.assert_allclose(x[: k + 1], first, rtol=0, atol=1e-12)
    second = _ballistic(first[-1], u[0, k], t[k:] - t[k])
    np.testing.assert_allclose(x[k:], second, rtol=0, atol=1e-12)
    # One closed-loop step is the same zero-order-hold interval.
    after = _ballistic(x[k], u[0, k], np.array([1e-3]))[0]
    np.testing.assert_allclose(peg.step(x[k], u[0, k], 1e-3), after, rtol=0, atol=1e-14)


def test_contact_never_adds_energy_beyond_the_work_of_the_input(drops):
    peg, x0, res = drops
    t = res.t
    exc = ExcitationConfig(u_max=(0.5, 0.5), hold_range=(0.005, 0.03))
    u = excitation_inputs(exc, len(x0), t.size - 1, float(t[1] - t[0]), np.random.default_rng(4))
    assert all(len(input_runs(ui)) > 3 for ui in u)
    out = peg.simulate_with_input(x0, t, u)
    contact = out.per_sample["contact"]
    assert contact.any(axis=1).all()
    e = mechanical_energy(peg.geometry, peg.physics, out.x)
    # A constant force over [t_j, t_{j+1}) does work F . (r_{j+1} - r_j), exactly.
    work = np.einsum("ijk,ijk->ij", u, np.diff(out.x[:, :, :2], axis=1))
    balance = e - np.concatenate([np.zeros((len(x0), 1)), np.cumsum(work, axis=1)], axis=1)
    rise = balance - np.minimum.accumulate(balance, axis=1)
    assert rise.max() < 1e-9
    # Before the first contact the balance holds with equality (a wrong sign fails here) ...
    for i in range(len(x0)):
        free = balance[i, : np.argmax(contact[i] > 0)]
        np.testing.assert_allclose(free, free[0], rtol=0, atol=1e-10)
    # ... and the contacts do dissipate.
    assert np.all(balance[:, -1] < balance[:, 0] - 1e-3)


def test_input_of_the_wrong_shape_or_not_finite_is_refused(drops):
    peg, x0, res = drops
    n = res.t.size - 1
    expected = rf"\({len(x0)}, {n}, 2\)"
    for bad in (np.zeros((len(x0), n)), np.zeros((len(x0), n + 1, 2)), np.zeros((1, n, 2))):
        with pytest.raises(ValueError, match=expected):
            peg.simulate_with_input(x0, res.t, bad)
    u = np.zeros((len(x0), n, 2))
    for value in (np.nan, np.inf):
        u[2, 7, 1] = value
        with pytest.raises(ValueError, match="NaN or an infinite"):
            peg.simulate_with_input(x0, res.t, u)
    with pytest.raises(ValueError, match=r"\(1, 1, 2\)"):
        peg.step(x0[0], np.zeros(3), 1e-3)


def test_an_excitation_needs_one_bound_per_force():
    with pytest.raises(ValueError, match="Fx, Fy"):
        Peg(PegConfig(excitation=ExcitationConfig(u_max=(1.0,))))
    Peg(PegConfig(excitation=ExcitationConfig(u_max=(1.0, 2.0))))
