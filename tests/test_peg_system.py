"""The Peg system through its System interface: sampling, results, attrs, reference path."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from koopcli.systems.base import SimulationResult, System
from koopcli.systems.peg import Peg, PegConfig, PegGeometry, signed_distance


def test_class_attributes():
    assert issubclass(Peg, System)
    assert Peg.name == "peg"
    assert Peg.state_names == ("x", "y", "theta", "xdot", "ydot", "thetadot")
    assert Peg.state_units == ("m", "m", "rad", "m/s", "m/s", "rad/s")
    assert Peg(PegConfig()).n_state == 6


def test_initial_states_drop_from_rest_onto_a_chamfer():
    cfg = PegConfig()
    peg = Peg(cfg)
    geo = peg.geometry
    x0 = peg.sample_initial_states(400, np.random.default_rng(5))
    assert x0.shape == (400, 6) and x0.dtype == np.float64
    np.testing.assert_array_equal(x0[:, 3:], 0.0)
    assert np.abs(x0[:, 2]).max() <= math.radians(3.0)
    # The bottom corner on one side sits over that chamfer, 2-20 mm above it.
    c, s = np.cos(x0[:, 2]), np.sin(x0[:, 2])
    by = -geo.peg_length / 2
    fits = []
    for side in (-1.0, 1.0):
        bx = side * geo.peg_width / 2
        cx = x0[:, 0] + c * bx - s * by
        cy = x0[:, 1] + s * bx + c * by
        frac = (side * cx - geo.half_hole) / geo.chamfer_width
        height = cy + (1 - frac) * geo.chamfer_depth
        tol = 1e-12
        fits.append(
            (frac >= 0.1 - tol)
            & (frac <= 0.9 + tol)
            & (height >= 0.002 - tol)
            & (height <= 0.02 + tol)
        )
    assert np.all(fits[0] | fits[1])
    assert fits[0].any() and fits[1].any()  # both chamfers
    # Nothing touches at the start.
    body = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * [geo.peg_width / 2, geo.peg_length / 2]
    for bx, by in body:
        corners = np.stack([x0[:, 0] + c * bx - s * by, x0[:, 1] + s * bx + c * by], axis=1)
        assert signed_distance(geo, corners)[0].min() > 0


def test_initial_states_are_reproducible_and_take_velocity_ranges():
    cfg = PegConfig(xdot_range=(-0.1, 0.1), ydot_range=(-0.5, 0.0), thetadot_range=(-1.0, 1.0))
    peg = Peg(cfg)
    a = peg.sample_initial_states(50, np.random.default_rng(9))
    b = peg.sample_initial_states(50, np.random.default_rng(9))
    np.testing.assert_array_equal(a, b)
    assert np.abs(a[:, 3]).max() <= 0.1 and (a[:, 4] <= 0).all() and np.abs(a[:, 5]).max() <= 1
    assert np.ptp(a[:, 3]) > 0.1 and np.ptp(a[:, 5]) > 1


def test_simulate_returns_the_documented_arrays():
    cfg = PegConfig(duration=0.1)
    peg = Peg(cfg)
    x0 = peg.sample_initial_states(5, np.random.default_rng(2))
    t = cfg.time_grid()
    calls: list[int] = []
    res = peg.simulate(x0, t, progress=calls.append)
    assert isinstance(res, SimulationResult)
    assert sum(calls) == 5
    assert res.x.shape == (5, t.size, 6) and res.x.dtype == np.float64
    np.testing.assert_array_equal(res.x[:, 0], x0)
    np.testing.assert_array_equal(res.t, t)
    contact = res.per_sample["contact"]
    assert contact.shape == (5, t.size) and contact.dtype == np.int8
    assert set(np.unique(contact)) <= {0, 1, 2, 3}
    depth = res.per_trajectory["insertion_depth"]
    assert depth.shape == (5,) and depth.dtype == np.float64
    inserted = res.per_trajectory["inserted"]
    assert inserted.shape == (5,) and inserted.dtype == np.bool_


def test_simulate_rejects_bad_shapes():
    peg = Peg(PegConfig())
    with pytest.raises(ValueError, match="x0"):
        peg.simulate(np.zeros((2, 5)), np.linspace(0, 0.01, 11))
    with pytest.raises(ValueError, match="increasing"):
        peg.simulate(np.zeros((2, 6)), np.array([0.0, 0.01, 0.005]))


def test_attrs_are_plain_json_and_rebuild_the_geometry():
    peg = Peg(PegConfig())
    attrs = peg.attrs()
    assert json.loads(json.dumps(attrs)) == attrs
    for key, v in attrs.items():
        assert type(v) in (float, str, list), key
    assert PegGeometry.from_attrs(attrs) == peg.geometry
    assert attrs["chamfer_angle"] == pytest.approx(math.radians(50.0))
    assert attrs["stiffness"] == 1e6 and attrs["contact_model"] == "kelvin_voigt"


@pytest.mark.parametrize(("integrator", "duration"), [("lsoda", 0.4), ("radau", 0.08)])
def test_fast_path_agrees_with_solve_ivp(integrator, duration):
    cfg_fast = PegConfig(duration=duration)
    cfg_ref = PegConfig(duration=duration, integrator=integrator)
    fast, ref = Peg(cfg_fast), Peg(cfg_ref)
    x0 = fast.sample_initial_states(2, np.random.default_rng(4))
    t = cfg_fast.time_grid()
    calls: list[int] = []
    a = fast.simulate(x0, t)
    b = ref.simulate(x0, t, progress=calls.append)
    assert calls == [1, 1]
    np.testing.assert_allclose(a.x[:, :, :2], b.x[:, :, :2], rtol=0, atol=1e-6)
    np.testing.assert_allclose(a.x[:, :, 2], b.x[:, :, 2], rtol=0, atol=1e-5)
    np.testing.assert_array_equal(a.per_trajectory["inserted"], b.per_trajectory["inserted"])
    np.testing.assert_allclose(
        a.per_trajectory["insertion_depth"], b.per_trajectory["insertion_depth"], atol=1e-6
    )
