"""The nearest-trajectory yardstick: k=1 replays the nearest drop, k=N the mean of all."""

from __future__ import annotations

import numpy as np
import pytest

from koopcli.models import FitContext, TrainingSet
from koopcli.models.knn import Knn, KnnConfig, NearestTrajectories
from koopcli.observables.scaling import StateScaling


def trajectories(n_traj: int = 6, n_steps: int = 15, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(-1, 1, size=(n_traj, 2)) * [1.0, 100.0]  # very different units
    drift = rng.normal(size=(n_traj, 1, 2))
    return x0[:, None, :] + drift * np.arange(n_steps)[None, :, None]


def fitted(x: np.ndarray, k: int) -> NearestTrajectories:
    return Knn(KnnConfig(k=k)).fit(TrainingSet.full(x), FitContext(seed=0)).model


def test_k1_returns_the_nearest_training_trajectory_exactly() -> None:
    x = trajectories()
    model = fitted(x, 1)
    # from each training drop's own start: that drop
    np.testing.assert_array_equal(model.rollout(x[:, 0], 14), x)
    # from a point beside drop 3 (in standardised units): drop 3, any horizon up to stored
    near = x[3, 0] + 1e-3 * x[:, 0].std(0)
    np.testing.assert_array_equal(model.rollout(near[None], 9)[0], x[3, :10])
    assert model.neighbours(near[None]).tolist() == [[3]]


def test_neighbours_are_measured_in_standardised_units() -> None:
    x = np.zeros((2, 3, 2))
    x[0, 0] = [0.0, 0.0]
    x[1, 0] = [1.0, 100.0]
    x[:, 1:] = np.arange(2)[:, None, None]
    model = NearestTrajectories(x, StateScaling(np.zeros(2), np.array([1.0, 100.0])), 1)
    # in state units (0.95, 10) is far nearer drop 0; standardised it is nearer drop 1
    assert model.neighbours(np.array([[0.95, 10.0]])).tolist() == [[1]]
    assert model.neighbours(np.array([[0.4, 50.0]])).tolist() == [[0]]


def test_k_all_returns_the_mean_of_every_trajectory() -> None:
    x = trajectories()
    model = fitted(x, 6)
    probe = np.array([[0.1, -20.0], [5.0, 5.0]])
    pred = model.rollout(probe, 14)
    np.testing.assert_allclose(pred, np.repeat(x.mean(0)[None], 2, axis=0), rtol=1e-14)
    # k above the number of trajectories is capped at it
    np.testing.assert_allclose(fitted(x, 50).rollout(probe, 14), pred, rtol=1e-14)


def test_neighbours_are_ordered_nearest_first() -> None:
    x = trajectories(n_traj=8)
    model = fitted(x, 3)
    probe = x[5, 0][None]
    nb = model.neighbours(probe)[0]
    s = model.scaling.apply(x[:, 0])
    d = ((s - model.scaling.apply(probe)) ** 2).sum(-1)
    assert nb[0] == 5
    np.testing.assert_array_equal(nb, np.argsort(d, kind="stable")[:3])


def test_rollout_longer_than_the_stored_drops_is_refused() -> None:
    model = fitted(trajectories(n_steps=10), 2)
    with pytest.raises(ValueError, match="exceed the 9"):
        model.rollout(np.zeros((1, 2)), 10)
    with pytest.raises(ValueError, match="k=0"):
        NearestTrajectories(trajectories(), StateScaling(np.zeros(2), np.ones(2)), 0)
