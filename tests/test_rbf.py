"""Gaussian RBFs (eq. 2), k-means placement and the data-driven dilation rules."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from pydantic import ValidationError

from koopcli.observables.rbf import (
    Rbf,
    RbfConfig,
    RbfLift,
    default_eps,
    kmeans_centers,
    uniform_centers,
)
from koopcli.observables.scaling import StateScaling

finite = st.floats(-10, 10, allow_nan=False, allow_infinity=False)


@settings(max_examples=50, deadline=None)
@given(
    arrays(np.float64, (5, 3), elements=finite),
    arrays(np.float64, (4, 3), elements=finite),
    st.floats(0.05, 5.0),
)
def test_rbf_matches_eq2(x: np.ndarray, centers: np.ndarray, eps: float) -> None:
    scaling = StateScaling(mean=np.zeros(3), std=np.ones(3))
    got = RbfLift(centers, scaling, eps).transform(x)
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


# --- the Rbf dictionary: placements, dilation rules, replicates ----------------------


def two_blobs(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Samples in two far-apart blobs; ``focus`` marks the blob around (5, 5)."""
    rng = np.random.default_rng(seed)
    a = rng.normal(0.0, 0.1, size=(300, 2))
    b = rng.normal(5.0, 0.1, size=(100, 2))
    x = np.concatenate([a, b])
    focus = np.concatenate([np.zeros(300, bool), np.ones(100, bool)])
    return x, focus


def test_contact_placement_clusters_only_the_focus_samples() -> None:
    x, focus = two_blobs()
    lift = Rbf(RbfConfig(n_centers=5, eps=1.0, placement="contact", kmeans_n_init=1)).fit(
        x, np.random.default_rng(0), focus
    )
    assert isinstance(lift, RbfLift) and lift.n_rbf == 5
    assert np.all(np.linalg.norm(lift.centers - 5.0, axis=1) < 1.0)
    # ...while the scaling is fitted on every sample, not only the focus ones
    np.testing.assert_allclose(lift.scaling.mean, x.mean(0))
    kmeans = Rbf(RbfConfig(n_centers=5, eps=1.0, placement="kmeans", kmeans_n_init=1)).fit(
        x, np.random.default_rng(0), focus
    )
    assert np.sum(np.linalg.norm(kmeans.centers, axis=1) < 1.0) >= 2


@pytest.mark.parametrize("focus", [None, np.zeros(400, bool)])
def test_contact_placement_without_focus_samples_is_refused(focus) -> None:
    x, _ = two_blobs()
    with pytest.raises(ValueError, match="no samples in contact"):
        Rbf(RbfConfig(n_centers=3, eps=1.0, placement="contact")).fit(
            x, np.random.default_rng(0), focus
        )


def test_uniform_placement_stays_in_the_data_box() -> None:
    x, _ = two_blobs()
    lift = Rbf(RbfConfig(n_centers=50, eps=0.5, placement="uniform")).fit(
        x, np.random.default_rng(3)
    )
    assert lift.centers.shape == (50, 2) and lift.eps == 0.5
    assert np.all(lift.centers >= x.min(0)) and np.all(lift.centers <= x.max(0))


def test_fit_is_seeded_by_the_generator_and_replicates_differ() -> None:
    x, _ = two_blobs()
    cfg = RbfConfig(n_centers=8, eps="nearest", placement="kmeans", kmeans_n_init=1,
                    max_samples=200)
    a = Rbf(cfg).fit(x, np.random.default_rng(1))
    b = Rbf(cfg).fit(x, np.random.default_rng(1))
    c = Rbf(cfg).fit(x, np.random.default_rng(2))
    np.testing.assert_array_equal(a.centers, b.centers)
    assert a.eps == b.eps
    assert not np.array_equal(a.centers, c.centers)
    # the eps rule was applied to the fitted centres
    assert a.eps == default_eps(a.centers, a.scaling, "nearest")


def test_more_centres_than_samples_is_a_value_error() -> None:
    x = np.random.default_rng(0).normal(size=(5, 2))
    with pytest.raises(ValueError, match="more than the 5 samples"):
        Rbf(RbfConfig(n_centers=6, eps=1.0, placement="kmeans")).fit(
            x, np.random.default_rng(0)
        )


@pytest.mark.parametrize(
    "bad",
    [
        {"n_centers": 0},
        {"eps": -1.0},
        {"eps": "widest"},
        {"placement": "grid"},
        {"replicates": 0},
        {"n_center": 3},
    ],
)
def test_rbf_config_refuses_bad_settings(bad: dict) -> None:
    valid = {"n_centers": 4, "eps": 1.0, "placement": "kmeans"}
    RbfConfig(**valid)
    with pytest.raises(ValidationError):
        RbfConfig(**{**valid, **bad})


@pytest.mark.parametrize("missing", ["n_centers", "eps", "placement"])
def test_rbf_config_states_what_defines_the_set(missing: str) -> None:
    valid = {"n_centers": 4, "eps": 1.0, "placement": "kmeans"}
    valid.pop(missing)
    with pytest.raises(ValidationError, match=missing):
        RbfConfig(**valid)


def test_rbf_lift_refuses_inconsistent_arrays() -> None:
    scaling = StateScaling(mean=np.zeros(2), std=np.ones(2))
    with pytest.raises(ValueError, match="do not match"):
        RbfLift(np.zeros((3, 3)), scaling, 1.0)
    with pytest.raises(ValueError, match="eps"):
        RbfLift(np.zeros((3, 2)), scaling, 0.0)
    with pytest.raises(ValueError, match="positive"):
        RbfLift(np.zeros((3, 2)), StateScaling(np.zeros(2), np.array([1.0, 0.0])), 1.0)
