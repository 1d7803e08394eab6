"""Contract of every system in ``SYSTEMS``: its config validates, it samples and simulates
with the documented shapes, and its task windows, focus and phase masks and reported pose
fit the trajectories it makes."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydantic import ValidationError

from koopcli.systems import SYSTEMS, SimulationResult, System, get_system
from koopcli.systems.base import ReportedState

N_TRAJ = 3
N_STEPS = 41


def tiny(name: str) -> System:
    """The system with its default physics and a short grid of ``N_STEPS`` samples."""
    cls = SYSTEMS[name]
    dt = cls.Config().dt
    config = cls.Config.model_validate(
        {"n_train": 2, "n_val": 1, "dt": dt, "duration": (N_STEPS - 1) * dt}
    )
    return cls(config)


@pytest.fixture(scope="module", params=sorted(SYSTEMS))
def simulated(request) -> tuple[System, np.ndarray, SimulationResult]:
    sim = tiny(request.param)
    x0 = sim.sample_initial_states(N_TRAJ, np.random.default_rng(0))
    return sim, x0, sim.simulate(x0, sim.config.time_grid())


@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_registry_and_config(name: str) -> None:
    cls = SYSTEMS[name]
    assert issubclass(cls, System) and cls.name == name and get_system(name) is cls
    config = cls.Config()  # the defaults validate
    assert config.n_steps == int(round(config.duration / config.dt)) + 1
    np.testing.assert_allclose(np.diff(config.time_grid()), config.dt)
    assert len(cls.state_names) == len(cls.state_units) >= 1
    assert len(set(cls.state_names)) == len(cls.state_names)
    with pytest.raises(ValidationError, match="Extra inputs"):
        cls.Config.model_validate({"no_such_setting": 1})
    with pytest.raises(ValidationError):
        cls.Config(dt=2.0, duration=1.0)
    with pytest.raises(KeyError, match="unknown system 'cube'"):
        get_system("cube")


def test_sample_initial_states(simulated) -> None:
    sim, x0, _ = simulated
    assert x0.shape == (N_TRAJ, sim.n_state) and x0.dtype == np.float64
    assert np.all(np.isfinite(x0))
    np.testing.assert_array_equal(sim.sample_initial_states(N_TRAJ, np.random.default_rng(0)), x0)
    assert not np.array_equal(sim.sample_initial_states(N_TRAJ, np.random.default_rng(1)), x0)


def test_simulate_shapes(simulated) -> None:
    sim, x0, result = simulated
    assert isinstance(result, SimulationResult)
    assert result.x.shape == (N_TRAJ, N_STEPS, sim.n_state) and result.x.dtype == np.float64
    assert np.all(np.isfinite(result.x))
    np.testing.assert_array_equal(result.t, sim.config.time_grid())
    np.testing.assert_allclose(result.x[:, 0], x0, rtol=0, atol=1e-12)
    for key, value in result.per_sample.items():
        assert value.shape == (N_TRAJ, N_STEPS), key
    for key, value in result.per_trajectory.items():
        assert value.shape == (N_TRAJ,), key
    calls: list[int] = []
    sim.simulate(x0[:2], result.t, progress=calls.append)
    assert sum(calls) == 2


def test_task_windows(simulated) -> None:
    sim, _, result = simulated
    windows = sim.task_windows(result)
    assert {"task_end", "eval_end", "left_domain"} <= set(windows)
    for key in ("task_end", "eval_end"):
        value = windows[key]
        assert value.shape == (N_TRAJ,) and value.dtype == np.int64, key
    assert windows["left_domain"].shape == (N_TRAJ,)
    assert windows["left_domain"].dtype == bool
    end, ev = windows["task_end"], windows["eval_end"]
    assert np.all((1 <= ev) & (ev <= end) & (end <= N_STEPS - 1))
    for key, value in windows.items():  # what simulate stores per trajectory
        assert np.asarray(value).shape == (N_TRAJ,), key


def test_focus_and_phase_masks(simulated) -> None:
    sim, _, result = simulated
    focus = sim.focus_mask(result.x, result.per_sample)
    assert focus.shape == (N_TRAJ, N_STEPS) and focus.dtype == bool
    for phase, mask in sim.phase_masks(result.x, result.per_sample).items():
        assert mask.shape == (N_TRAJ, N_STEPS) and mask.dtype == bool, phase


def test_reported_pose_indexes_the_state(simulated) -> None:
    sim, _, _ = simulated
    pose = sim.reported_pose()
    assert pose and all(isinstance(p, ReportedState) for p in pose)
    indices = [p.index for p in pose]
    assert len(set(indices)) == len(indices)
    assert all(0 <= i < sim.n_state for i in indices)
    assert all(p.unit and p.scale > 0 for p in pose)


def test_attrs_and_outcomes_are_plain_json(simulated) -> None:
    sim, _, result = simulated
    attrs = sim.attrs()
    assert json.loads(json.dumps(attrs)) == attrs
    windows = sim.task_windows(result)
    out = sim.outcome_metrics(result.x, result.x, windows, sim.config.dt)
    json.dumps(out, allow_nan=False)


def test_the_default_pose_is_every_state() -> None:
    class Bare(System):
        name = "bare"
        state_names = ("a", "b")
        state_units = ("m", "s")

        def sample_initial_states(self, n, rng):
            return np.zeros((n, 2))

        def simulate(self, x0, t, progress=None):
            return SimulationResult(t, np.repeat(x0[:, None], t.size, axis=1))

    from koopcli.systems.base import SimulationConfig

    sim = Bare(SimulationConfig(duration=0.1, dt=0.01))
    assert sim.reported_pose() == (ReportedState(0, "m", 1.0), ReportedState(1, "s", 1.0))
    result = sim.simulate(np.zeros((2, 2)), sim.config.time_grid())
    w = sim.task_windows(result)
    np.testing.assert_array_equal(w["task_end"], 10)
    np.testing.assert_array_equal(w["eval_end"], 10)
    assert not w["left_domain"].any()
    assert not sim.focus_mask(result.x, {}).any() and sim.phase_masks(result.x, {}) == {}
