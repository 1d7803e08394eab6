"""The sliding block against exact solutions and invariants."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from koopcli.systems.block import BlockConfig, SlidingBlock


def frictionless(**kw) -> SlidingBlock:
    return SlidingBlock(
        BlockConfig(breakaway_force=0.0, coulomb_force=0.0, viscous_coefficient=0.0, **kw)
    )


@pytest.mark.parametrize("integrator", ["LSODA", "Radau", "BDF"])
def test_frictionless_block_is_a_harmonic_oscillator(integrator: str) -> None:
    block = frictionless(mass=2.0, stiffness=8.0, duration=3.0, dt=0.01, integrator=integrator)
    x0 = np.array([[1.5, -0.7], [-0.2, 1.9]])
    t = block.config.time_grid()
    x = block.simulate(x0, t).x
    w = np.sqrt(8.0 / 2.0)
    exact_x = x0[:, :1] * np.cos(w * t) + x0[:, 1:] / w * np.sin(w * t)
    exact_v = -x0[:, :1] * w * np.sin(w * t) + x0[:, 1:] * np.cos(w * t)
    tol = 1e-5 if integrator == "LSODA" else 1e-4
    np.testing.assert_allclose(x[..., 0], exact_x, atol=tol)
    np.testing.assert_allclose(x[..., 1], exact_v, atol=tol)


def test_the_integrator_is_named_as_the_pegs_and_the_old_key_says_so() -> None:
    """Issue 33: the block's ``simulate.<entry>.method`` is ``integrator``, as the peg's."""
    assert BlockConfig(integrator="Radau").integrator == "Radau"
    assert "integrator" in BlockConfig.model_fields and "method" not in BlockConfig.model_fields
    with pytest.raises(ValidationError, match="unknown key 'method'; did you mean 'integrator'"):
        BlockConfig(method="Radau")
    with pytest.raises(ValidationError):
        BlockConfig(integrator="RK45")  # the allowed values are the stiff solvers, as before


def test_energy_never_increases_with_friction() -> None:
    block = SlidingBlock(BlockConfig(duration=3.0, dt=0.01))
    x0 = block.sample_initial_states(20, np.random.default_rng(3))
    x = block.simulate(x0, block.config.time_grid()).x
    energy = block.energy(x)
    assert np.all(np.diff(energy, axis=1) <= 1e-7 * energy[:, :1])
    assert np.all(energy[:, -1] < energy[:, 0])


def test_data_show_slide_stop_and_stick() -> None:
    block = SlidingBlock(BlockConfig())
    x0 = block.sample_initial_states(60, np.random.default_rng(0))
    x = block.simulate(x0, block.config.time_grid()).x
    stuck = np.abs(x[:, -1, 1]) < block.friction.coulomb_velocity
    assert 0.5 < stuck.mean() < 1.0
    # A stuck block stays where the spring cannot break it free: |k x| <= F_brk.
    assert np.all(np.abs(block.config.stiffness * x[stuck, -1, 0]) <= block.config.breakaway_force)


def test_initial_states_fill_the_box_repeatably() -> None:
    block = SlidingBlock(BlockConfig(position_range=(-1, 2), velocity_range=(0, 0.5)))
    a = block.sample_initial_states(500, np.random.default_rng(7))
    b = block.sample_initial_states(500, np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)
    assert a[:, 0].min() >= -1 and a[:, 0].max() <= 2
    assert a[:, 1].min() >= 0 and a[:, 1].max() <= 0.5


@pytest.mark.parametrize(
    "bad",
    [
        {"mass": -1.0},
        {"coulomb_force": 6.0, "breakaway_force": 5.0},
        {"position_range": (1.0, -1.0)},
        {"dt": 5.0, "duration": 1.0},
    ],
)
def test_bad_physics_refused(bad: dict) -> None:
    with pytest.raises(ValidationError):
        BlockConfig(**bad)


def test_focus_is_slower_than_the_stribeck_velocity_and_phases_split_at_v_c() -> None:
    block = SlidingBlock(BlockConfig())
    v_st, v_c = block.friction.stribeck_velocity, block.friction.coulomb_velocity
    v = np.array([0.0, 0.5 * v_c, 2 * v_c, 0.9 * v_st, 1.1 * v_st, -0.5 * v_c, -2.0])
    x = np.stack([np.zeros_like(v), v], axis=-1)[None]
    np.testing.assert_array_equal(block.focus_mask(x, {})[0], [1, 1, 1, 1, 0, 1, 0])
    phases = block.phase_masks(x, {})
    np.testing.assert_array_equal(phases["sticking"][0], [1, 1, 0, 0, 0, 1, 0])
    np.testing.assert_array_equal(phases["sliding"], ~phases["sticking"])
    # the whole trajectory is the block's task
    result = block.simulate(np.array([[1.0, 0.0]]), np.linspace(0.0, 0.1, 11))
    w = block.task_windows(result)
    assert (w["task_end"].tolist(), w["eval_end"].tolist()) == ([10], [10])
