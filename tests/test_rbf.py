"""Gaussian RBFs (eq. 2), k-means placement and the data-driven dilation rules."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from koopcli.observables.rbf import (
    RbfFeatures,
    StateScaling,
    default_eps,
    kmeans_centers,
    uniform_centers,
)

finite = st.floats(-10, 10, allow_nan=False, allow_infinity=False)


@settings(max_examples=50, deadline=None)
@given(
    arrays(np.float64, (5, 3), elements=finite),
    arrays(np.float64, (4, 3), elements=finite),
    st.floats(0.05, 5.0),
)
def test_rbf_matches_eq2(x: np.ndarray, centers: np.ndarray, eps: float) -> None:
    scaling = StateScaling(mean=np.zeros(3), std=np.ones(3))
    got = RbfFeatures(centers, scaling, eps).transform(x)
    want = np.exp(-((x[:, None, :] - centers[None]) ** 2).sum(-1) / eps)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    assert np.all((got >= 0) & (got <= 1))


def test_kmeans_centres_are_deterministic_for_a_seed() -> None:
    rng = np.random.default_rng(0)
    samples = rng.normal(size=(2000, 2)) * [3.0, 0.1]
    scaling = StateScaling.fit(samples)
    a = kmeans_centers(samples, 12, scaling, seed=5, n_init=2)
    b = kmeans_centers(samples, 12, scaling, seed=5, n_init=2)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (12, 2)
    # centres come back in state units, inside the data
    assert np.all(a.min(0) >= samples.min(0)) and np.all(a.max(0) <= samples.max(0))


def test_kmeans_puts_centres_where_the_data_are_dense() -> None:
    rng = np.random.default_rng(1)
    dense = rng.normal(0.0, 0.05, size=(4000, 2))
    sparse = rng.uniform(-3, 3, size=(400, 2))
    samples = np.concatenate([dense, sparse])
    scaling = StateScaling.fit(samples)
    centres = kmeans_centers(samples, 20, scaling, seed=0, n_init=1)
    uniform = uniform_centers(samples, 20, np.random.default_rng(0))
    near = lambda c: (np.linalg.norm(c, axis=1) < 0.5).sum()  # noqa: E731
    assert near(centres) > near(uniform)


def test_default_eps_rules() -> None:
    centres = np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 0.0]])
    scaling = StateScaling(mean=np.zeros(2), std=np.ones(2))
    # nearest neighbour squared distances: 1, 1, 4 -> mean 2
    assert default_eps(centres, scaling, "nearest") == 2.0
    # pair squared distances: 1, 9, 4 -> median 4
    assert default_eps(centres, scaling, "median") == 4.0


def test_scaling_guards_constant_states() -> None:
    s = StateScaling.fit(np.array([[1.0, 2.0], [1.0, 4.0]]))
    np.testing.assert_array_equal(s.std, [1.0, 1.0])
    np.testing.assert_allclose(s.invert(s.apply(np.array([3.0, 5.0]))), [3.0, 5.0])
