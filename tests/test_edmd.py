"""EDMD recovers linear maps exactly when the dictionary contains them."""

from __future__ import annotations

import numpy as np
import pytest

from koopcli.models import MODELS
from koopcli.models.base import FitContext
from koopcli.models.edmd import EdmdConfig, EdmdRbf, EdmdRbfModel, consecutive_pairs, fit_linear_map
from koopcli.observables.rbf import RbfFeatures, StateScaling, kmeans_centers


def linear_trajectories(A: np.ndarray, n_traj: int, n_steps: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.empty((n_traj, n_steps, A.shape[0]))
    x[:, 0] = rng.uniform(-1, 1, size=(n_traj, A.shape[0]))
    for t in range(1, n_steps):
        x[:, t] = x[:, t - 1] @ A.T
    return x


A = np.array([[0.99, 0.05], [-0.05, 0.97]])


def test_fit_linear_map_recovers_known_matrix() -> None:
    rng = np.random.default_rng(1)
    K = rng.normal(size=(6, 6)) / 3
    z = rng.normal(size=(200, 6))
    np.testing.assert_allclose(fit_linear_map(z, z @ K.T), K, atol=1e-10)


def test_edmd_recovers_linear_system_in_the_state_rows() -> None:
    x = linear_trajectories(A, 20, 40, seed=0)
    samples = x.reshape(-1, 2)
    scaling = StateScaling.fit(samples)
    rbf = RbfFeatures(kmeans_centers(samples, 10, scaling, seed=0, n_init=1), scaling, eps=1.0)
    model = EdmdRbf(EdmdConfig(ridge=0.0)).fit(x, FitContext(seed=0, rbf=rbf)).model
    np.testing.assert_allclose(model.K[:2, :2], A, atol=1e-10)
    np.testing.assert_allclose(model.K[:2, 2:], 0.0, atol=1e-10)
    np.testing.assert_array_equal(model.C, np.eye(2, 12))
    x0 = np.array([[0.3, -0.8]])
    pred = model.rollout(x0, 25)[0]
    exact = np.stack([x0[0] @ np.linalg.matrix_power(A, t).T for t in range(26)])
    np.testing.assert_allclose(pred, exact, atol=1e-10)


def test_consecutive_pairs_do_not_cross_trajectories() -> None:
    x = np.arange(2 * 3 * 1, dtype=float).reshape(2, 3, 1)
    now, nxt = consecutive_pairs(x)
    np.testing.assert_array_equal(now[:, 0], [0, 1, 3, 4])
    np.testing.assert_array_equal(nxt[:, 0], [1, 2, 4, 5])


@pytest.mark.parametrize("name", sorted(MODELS))
def test_every_registered_model_round_trips_through_arrays(name: str) -> None:
    """Contract over the whole registry: fit, export, rebuild, identical rollouts."""
    spec = MODELS[name]
    x = linear_trajectories(A, 8, 30, seed=2)
    samples = x.reshape(-1, 2)
    scaling = StateScaling.fit(samples)
    rbf = RbfFeatures(kmeans_centers(samples, 6, scaling, seed=0, n_init=1), scaling, eps=1.0)
    config = spec.estimator.Config.model_validate(tiny_config(name))
    fitted = spec.estimator(config).fit(x, FitContext(seed=0, rbf=rbf)).model
    arrays = fitted.to_arrays()
    assert {"K", "C"} <= set(arrays)
    rebuilt = spec.fitted.from_arrays(arrays, fitted.attrs())
    assert fitted.K.shape == (fitted.n_lift, fitted.n_lift)
    assert fitted.C.shape == (2, fitted.n_lift)
    np.testing.assert_array_equal(rebuilt.rollout(x[:, 0], 20), fitted.rollout(x[:, 0], 20))
    assert np.all(np.isfinite(fitted.rollout(x[:, 0], 20)))


def tiny_config(name: str) -> dict:
    """Smallest settings of each family (deep models: a few epochs)."""
    if name in ("rbf", "rbf_uniform"):
        return {}
    return {
        "n_observables": 4,
        "hidden_widths": [8],
        "k": 3,
        "max_epochs": 2,
        "windows_per_epoch": 64,
        "batch_size": 32,
    }


def test_edmd_model_exports_its_rbfs() -> None:
    x = linear_trajectories(A, 4, 10, seed=3)
    scaling = StateScaling.fit(x.reshape(-1, 2))
    rbf = RbfFeatures(np.array([[0.0, 0.0], [0.5, 0.5]]), scaling, eps=0.7)
    model = EdmdRbf(EdmdConfig()).fit(x, FitContext(seed=0, rbf=rbf)).model
    assert isinstance(model, EdmdRbfModel)
    assert model.attrs() == {"eps": 0.7, "n_rbf": 2}


def test_ridge_path_matches_least_squares_when_well_conditioned() -> None:
    rng = np.random.default_rng(4)
    z = rng.normal(size=(500, 8))
    z_next = rng.normal(size=(500, 8))
    exact = fit_linear_map(z, z_next, 0.0)
    np.testing.assert_allclose(fit_linear_map(z, z_next, 1e-12), exact, atol=1e-9)
    # a large ridge shrinks K towards zero
    assert np.linalg.norm(fit_linear_map(z, z_next, 10.0)) < 0.2 * np.linalg.norm(exact)


def test_round_off_ridge_is_refused() -> None:
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="at least 1e-12"):
        EdmdConfig(ridge=1e-15)
