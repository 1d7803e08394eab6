"""The measured-state yardsticks: constant velocity (``cv``) and the nearest training samples
followed from their own time (``knn_state``), on data where the answer is known."""

from __future__ import annotations

import json

import numpy as np
import pytest

from koopcli.models import FITTED, MODELS, FitContext, LinearKoopman, TrainingSet
from koopcli.models.constant_velocity import ConstantVelocityModel, constant_velocity_map
from koopcli.models.knn_state import NearestSamples
from koopcli.observables.scaling import StateScaling

DT = 0.005


def free_flight(n_traj: int, n_steps: int, n_pos: int, seed: int) -> np.ndarray:
    """``q(t) = q0 + t dt v``, ``qdot = v``: free flight without gravity, (n, T, 2 n_pos)."""
    rng = np.random.default_rng(seed)
    q0 = rng.uniform(-1, 1, size=(n_traj, n_pos))
    v = rng.uniform(-2, 2, size=(n_traj, n_pos))
    t = np.arange(n_steps) * DT
    q = q0[:, None] + t[None, :, None] * v[:, None]
    return np.concatenate([q, np.broadcast_to(v[:, None], q.shape)], axis=-1)


def fit(name: str, data: TrainingSet, dt: float | None = DT, **config):
    spec = MODELS[name]
    estimator = spec.estimator(spec.estimator.Config.model_validate(config))
    return estimator.fit(data, FitContext(seed=0, dt=dt)).model


# --- cv -------------------------------------------------------------------------------------


@pytest.mark.parametrize("n_pos", [1, 3])
def test_cv_is_exact_on_free_flight(n_pos: int) -> None:
    x = free_flight(5, 60, n_pos, seed=n_pos)
    model = fit("cv", TrainingSet.full(x))
    assert isinstance(model, LinearKoopman) and FITTED[model.kind] is ConstantVelocityModel
    assert model.B is None and model.n_lift == 2 * n_pos
    np.testing.assert_array_equal(model.K, constant_velocity_map(DT, n_pos))
    np.testing.assert_array_equal(model.C, np.eye(2 * n_pos))
    np.testing.assert_allclose(model.rollout(x[:, 0], 59), x, rtol=0, atol=1e-12)
    # from a mid-drop state too, and it ignores an input
    u = np.ones((5, 30, 1))
    np.testing.assert_allclose(model.rollout(x[:, 20], 30, u), x[:, 20:51], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(model.spectrum(), np.ones(2 * n_pos))  # a Jordan block


def test_cv_round_trips_its_step_and_refuses_a_changed_K() -> None:
    model = fit("cv", TrainingSet.full(free_flight(2, 5, 3, seed=0)))
    attrs = json.loads(json.dumps(model.attrs()))
    assert attrs["dt"] == DT and attrs["n_pos"] == 3
    back = ConstantVelocityModel.from_arrays(model.to_arrays(), attrs)
    np.testing.assert_array_equal(back.K, model.K)
    arrays = model.to_arrays()
    arrays["K"] = arrays["K"] * 1.01
    with pytest.raises(ValueError, match="not the constant-velocity map"):
        ConstantVelocityModel.from_arrays(arrays, attrs)


def test_cv_needs_positions_and_velocities_and_the_step() -> None:
    with pytest.raises(ValueError, match="even number of components; this system has 3"):
        fit("cv", TrainingSet.full(np.zeros((2, 4, 3))))
    with pytest.raises(ValueError, match=r"model step dt \(FitContext.dt\)"):
        fit("cv", TrainingSet.full(np.zeros((2, 4, 2))), dt=None)
    with pytest.raises(ValueError, match="positive model step"):
        fit("cv", TrainingSet.full(np.zeros((2, 4, 2))), dt=0.0)


# --- knn_state --------------------------------------------------------------------------------


def wobbly(n_traj: int = 12, n_steps: int = 40, seed: int = 0) -> TrainingSet:
    """Distinct smooth trajectories with windows of different lengths."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_steps) * 0.05
    a = rng.uniform(0.5, 2.0, size=(n_traj, 1))
    phase = rng.uniform(0, 2 * np.pi, size=(n_traj, 1))
    x = np.stack([a * np.sin(t + phase), a * np.cos(1.3 * t + phase), 0.1 * t + a], axis=-1)
    length = rng.integers(15, n_steps + 1, size=n_traj)
    length[0] = n_steps
    return TrainingSet(x, length)


@pytest.fixture(scope="module")
def training() -> TrainingSet:
    return wobbly()


def test_knn_state_k1_follows_the_training_sample_it_is_given(training: TrainingSet) -> None:
    model = fit("knn_state", training, k=1)
    assert isinstance(model, NearestSamples) and model.n_samples == int(training.length.sum())
    n = 12
    rows, cols = np.nonzero(training.sample_mask())
    keep = cols + n <= training.length[rows] - 1  # the samples with n steps of future
    rows, cols = rows[keep], cols[keep]
    pred = model.rollout(training.x[rows, cols], n)
    want = training.x[rows[:, None], cols[:, None] + np.arange(n + 1)]
    np.testing.assert_allclose(pred, want, rtol=0, atol=1e-14)


def test_knn_state_is_the_shifted_mean_of_the_k_nearest_eligible_samples(
    training: TrainingSet,
) -> None:
    k, n = 3, 10
    model = fit("knn_state", training, k=k)
    rng = np.random.default_rng(1)
    x0 = training.samples()[rng.choice(training.length.sum(), 7)] + rng.normal(0, 0.05, (7, 3))
    # brute force: standardised distances to every sample with n steps of future
    scaling = StateScaling.fit(training.samples())
    rows, cols = np.nonzero(training.sample_mask())
    ok = training.length[rows] - 1 - cols >= n
    rows, cols = rows[ok], cols[ok]
    d = ((scaling.apply(x0)[:, None] - scaling.apply(training.x[rows, cols])[None]) ** 2).sum(-1)
    nb = np.argsort(d, axis=1)[:, :k]
    r, c = rows[nb], cols[nb]
    steps = c[..., None] + np.arange(n + 1)
    want = x0[:, None] + (training.x[r[..., None], steps] - training.x[r, c][..., None, :]
                          ).mean(axis=1)
    np.testing.assert_allclose(model.rollout(x0, n), want, rtol=0, atol=1e-13)
    # shift: a query moved by delta (same neighbours) predicts the same path moved by delta
    delta = np.array([1e-7, -2e-7, 3e-7])
    traj, t0 = model.neighbours(x0, n)
    traj2, t02 = model.neighbours(x0 + delta, n)
    assert np.array_equal(traj, traj2) and np.array_equal(t0, t02)
    np.testing.assert_allclose(model.rollout(x0 + delta, n) - model.rollout(x0, n),
                               np.broadcast_to(delta, (7, n + 1, 3)), rtol=0, atol=1e-13)


def test_knn_state_holds_the_last_increment_past_the_longest_futures(
    training: TrainingSet,
) -> None:
    model = fit("knn_state", training, k=2)
    longest = np.sort(training.length - 1)[::-1]
    assert model.served_steps(5) == 5
    assert model.served_steps(100) == longest[1]  # the 2nd-longest future from a start
    x0 = training.x[:2, 0]
    pred = model.rollout(x0, 60)
    served = model.served_steps(60)
    assert pred.shape == (2, 61, 3) and np.all(np.isfinite(pred))
    np.testing.assert_array_equal(pred[:, served:], np.broadcast_to(pred[:, served : served + 1],
                                                                     pred[:, served:].shape))
    u = np.zeros((2, 60, 1))
    np.testing.assert_array_equal(model.rollout(x0, 60, u), pred)  # inputs are ignored


def test_knn_state_stores_the_windows_once_and_round_trips(training: TrainingSet) -> None:
    model = fit("knn_state", training, k=4)
    arrays = model.to_arrays()
    assert set(arrays) == {"windows", "length", "scale_mean", "scale_std"}
    assert arrays["windows"].shape == (12, int(training.length.max()), 3)
    back = NearestSamples.from_arrays(arrays, json.loads(json.dumps(model.attrs())))
    x0 = training.x[3:6, 4] + 0.01
    np.testing.assert_array_equal(back.rollout(x0, 9), model.rollout(x0, 9))
    assert MODELS["knn_state"].role == MODELS["cv"].role == "yardstick"
    with pytest.raises(ValueError, match="k=99 must be between 1 and the 5 samples"):
        NearestSamples(np.zeros((1, 5, 2)), np.array([5]), StateScaling.fit(np.zeros((5, 2))),
                       99)
