"""EDMD (``linear_fit``) recovers linear and affine maps exactly when the lift holds them;
the linear yardsticks; the training windows."""

from __future__ import annotations

import numpy as np
import pytest

from koopcli.models.base import FitContext, LinearKoopman, TrainingSet
from koopcli.models.edmd import Dmd, EdmdConfig, EdmdRbf, Freeze, FreezeConfig
from koopcli.models.linear_fit import MIN_RIDGE, accumulate_gram, fit_edmd, solve_koopman
from koopcli.observables import state_lift
from koopcli.observables.rbf import RbfLift, kmeans_centers
from koopcli.observables.scaling import StateScaling

A = np.array([[0.99, 0.05], [-0.05, 0.97]])
B = np.array([0.02, -0.01])


def affine_trajectories(
    A: np.ndarray, b: np.ndarray, n_traj: int, n_steps: int, seed: int
) -> np.ndarray:
    """``x_{t+1} = A x_t + b`` from uniform initial states, (n_traj, n_steps, n_state)."""
    rng = np.random.default_rng(seed)
    x = np.empty((n_traj, n_steps, A.shape[0]))
    x[:, 0] = rng.uniform(-1, 1, size=(n_traj, A.shape[0]))
    for t in range(1, n_steps):
        x[:, t] = x[:, t - 1] @ A.T + b
    return x


def linear_trajectories(A: np.ndarray, n_traj: int, n_steps: int, seed: int) -> np.ndarray:
    return affine_trajectories(A, np.zeros(A.shape[0]), n_traj, n_steps, seed)


def small_rbf(x: np.ndarray, n: int = 10) -> RbfLift:
    samples = x.reshape(-1, x.shape[-1])
    scaling = StateScaling.fit(samples)
    return RbfLift(kmeans_centers(samples, n, scaling, seed=0, n_init=1), scaling, eps=1.0)


def test_solve_koopman_recovers_a_known_matrix() -> None:
    rng = np.random.default_rng(1)
    K = rng.normal(size=(6, 6)) / 3
    z = rng.normal(size=(200, 6))
    G, A_ = z.T @ z, z.T @ (z @ K.T)
    np.testing.assert_allclose(solve_koopman(G, A_, 0.0), K, atol=1e-10)


def test_edmd_rbf_recovers_a_linear_system_in_the_state_rows() -> None:
    x = linear_trajectories(A, 20, 40, seed=0)
    rbf = small_rbf(x)
    model = EdmdRbf(EdmdConfig(ridge=0.0)).fit(TrainingSet.full(x), FitContext(0, rbf=rbf)).model
    assert isinstance(model, LinearKoopman) and model.n_lift == 2 + 1 + 10
    np.testing.assert_allclose(model.K[:2, :2], A, atol=1e-10)
    np.testing.assert_allclose(model.K[:2, 2:], 0.0, atol=1e-10)
    np.testing.assert_array_equal(model.C, np.eye(2, 13))
    x0 = np.array([[0.3, -0.8]])
    pred = model.rollout(x0, 25)[0]
    exact = np.stack([x0[0] @ np.linalg.matrix_power(A, t).T for t in range(26)])
    np.testing.assert_allclose(pred, exact, atol=1e-10)
    with pytest.raises(ValueError, match="RBF set"):
        EdmdRbf(EdmdConfig()).fit(TrainingSet.full(x), FitContext(seed=0))


def test_chunked_gram_equals_the_one_shot_product() -> None:
    x = affine_trajectories(A, B, 9, 30, seed=2)
    length = np.array([30, 2, 17, 1, 30, 25, 9, 30, 4])
    data = TrainingSet(x, length)
    lift = state_lift(2, small_rbf(x, 5))
    now = np.concatenate([x[i, : n - 1] for i, n in enumerate(length)])
    nxt = np.concatenate([x[i, 1:n] for i, n in enumerate(length)])
    z, z_next = lift.transform(now), lift.transform(nxt)
    G1, A1, n1 = accumulate_gram(lift, data, max_pairs=10**9)
    for max_pairs in (1, 7, 40):
        G, A_, n = accumulate_gram(lift, data, max_pairs=max_pairs)
        assert n == n1 == data.n_pairs() == now.shape[0]
        np.testing.assert_allclose(G, z.T @ z, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(A_, z.T @ z_next, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(G, G1, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(A_, A1, rtol=1e-12, atol=1e-12)


def test_ridge_zero_recovers_an_affine_map_through_the_constant() -> None:
    x = affine_trajectories(A, B, 15, 30, seed=3)
    lift = state_lift(2)
    G, A_, _ = accumulate_gram(lift, TrainingSet.full(x), max_pairs=50)
    K = solve_koopman(G, A_, 0.0)
    want = np.zeros((3, 3))
    want[:2, :2], want[:2, 2], want[2, 2] = A, B, 1.0
    np.testing.assert_allclose(K, want, atol=1e-9)


def test_dmd_is_exact_on_an_affine_system() -> None:
    x = affine_trajectories(A, B, 10, 30, seed=4)
    model = Dmd(EdmdConfig(ridge=0.0)).fit(TrainingSet.full(x), FitContext(seed=0)).model
    assert model.n_lift == 3
    test = affine_trajectories(A, B, 4, 80, seed=5)
    np.testing.assert_allclose(model.rollout(test[:, 0], 79), test, atol=1e-9)


def test_freeze_holds_the_initial_state() -> None:
    x = affine_trajectories(A, B, 3, 10, seed=6)
    model = Freeze(FreezeConfig()).fit(TrainingSet.full(x), FitContext(seed=0)).model
    x0 = np.array([[0.5, -2.0], [3.0, 1e3]])
    pred = model.rollout(x0, 12)
    assert pred.shape == (2, 13, 2)
    np.testing.assert_array_equal(pred, np.repeat(x0[:, None], 13, axis=1))
    np.testing.assert_array_equal(model.spectrum(), [1.0, 1.0])


def test_edmd_uses_only_the_task_windows() -> None:
    # samples past each window are garbage; the fit must not read them
    x = affine_trajectories(A, B, 12, 40, seed=7)
    length = np.random.default_rng(0).integers(5, 41, size=12)
    garbage = x.copy()
    for i, n in enumerate(length):
        garbage[i, n:] = 1e6 * (i + 1)
    model = fit_edmd(state_lift(2), TrainingSet(garbage, length), 0.0)
    np.testing.assert_allclose(model.K[:2, :2], A, atol=1e-9)
    np.testing.assert_allclose(model.K[:2, 2], B, atol=1e-9)


def test_pair_chunks_respect_each_window() -> None:
    x = np.arange(3 * 6, dtype=float).reshape(3, 6, 1)
    data = TrainingSet(x, np.array([3, 1, 5]))
    assert data.n_pairs() == 2 + 0 + 4
    now, nxt = next(data.pair_chunks())
    np.testing.assert_array_equal(now[:, 0], [0, 1, 12, 13, 14, 15])
    np.testing.assert_array_equal(nxt[:, 0], [1, 2, 13, 14, 15, 16])
    # chunks hold whole trajectories: max_pairs=1 gives one chunk per usable trajectory
    chunks = list(data.pair_chunks(max_pairs=1))
    assert len(chunks) == 2
    np.testing.assert_array_equal(chunks[0][1][:, 0], [1, 2])
    np.testing.assert_array_equal(chunks[1][0][:, 0], [12, 13, 14, 15])
    for a, b in chunks:  # every pair is one step of one trajectory
        np.testing.assert_array_equal(b - a, 1.0)
    np.testing.assert_array_equal(
        data.sample_mask(), [[1, 1, 1, 0, 0, 0], [1, 0, 0, 0, 0, 0], [1, 1, 1, 1, 1, 0]]
    )
    np.testing.assert_array_equal(data.samples()[:, 0], [0, 1, 2, 6, 12, 13, 14, 15, 16])
    assert data.focus_samples() is None
    full = TrainingSet.full(x)
    assert full.length.tolist() == [6, 6, 6] and full.n_pairs() == 15


def test_no_pairs_is_an_error() -> None:
    x = np.zeros((2, 5, 2))
    with pytest.raises(ValueError, match="no consecutive pairs"):
        fit_edmd(state_lift(2), TrainingSet(x, np.array([1, 1])), 0.0)


def test_ridge_path_matches_least_squares_when_well_conditioned() -> None:
    rng = np.random.default_rng(4)
    z = rng.normal(size=(500, 8))
    z_next = rng.normal(size=(500, 8))
    G, A_ = z.T @ z, z.T @ z_next
    exact = solve_koopman(G, A_, 0.0)
    np.testing.assert_allclose(exact, np.linalg.lstsq(z, z_next, rcond=None)[0].T, atol=1e-10)
    np.testing.assert_allclose(solve_koopman(G, A_, 1e-12), exact, atol=1e-9)
    # a large ridge shrinks K towards zero
    assert np.linalg.norm(solve_koopman(G, A_, 10.0)) < 0.2 * np.linalg.norm(exact)


def test_ridge_is_relative_to_the_scale_of_the_observables() -> None:
    rng = np.random.default_rng(5)
    z = rng.normal(size=(300, 4))
    z_next = z @ rng.normal(size=(4, 4)) + 0.1 * rng.normal(size=(300, 4))
    d = np.array([1e-3, 1.0, 1e3, 1e5])
    K = solve_koopman(z.T @ z, z.T @ z_next, 1e-2)
    # the same data in other units: K transforms by the similarity, the ridge does not bite
    zs, zs_next = z * d, z_next * d
    Ks = solve_koopman(zs.T @ zs, zs.T @ zs_next, 1e-2)
    np.testing.assert_allclose(Ks, d[:, None] * K / d[None, :], rtol=1e-8, atol=1e-12)


def test_round_off_ridge_is_refused() -> None:
    G = np.eye(3)
    with pytest.raises(ValueError, match="below"):
        solve_koopman(G, G, MIN_RIDGE / 10)


def test_spectral_bound_of_the_linear_fits() -> None:
    unstable = np.array([[1.05, 0.0], [0.0, 0.5]])
    x = linear_trajectories(unstable, 6, 20, seed=8)
    data = TrainingSet.full(x)
    free = Dmd(EdmdConfig(ridge=0.0, spectral_radius_max=None)).fit(data, FitContext(0)).model
    np.testing.assert_allclose(free.K[:2, :2], unstable, atol=1e-9)
    bounded = Dmd(EdmdConfig(ridge=0.0)).fit(data, FitContext(0)).model
    assert np.max(np.abs(bounded.spectrum())) <= 1.0 + 1e-9
    # only the unstable mode moved
    lam = np.sort(np.abs(bounded.spectrum()))
    np.testing.assert_allclose(lam, [0.5, 1.0, 1.0], atol=1e-9)


def test_one_window_iterator_serves_memory_and_blocks_alike() -> None:
    """Issue 33: the windows (and inputs) of a training set in memory and of the same set
    read in uneven row blocks are one iterator's, in the same groups, bit for bit."""
    from koopcli.models.base import ChunkedTrainingSet, pair_groups, window_groups

    rng = np.random.default_rng(2)
    x = rng.normal(size=(7, 6, 2))
    u = rng.normal(size=(7, 5, 1))
    length = np.array([6, 1, 4, 2, 0, 6, 3])
    memory = TrainingSet(x, length, u=u)
    cuts = [0, 2, 3, 7]  # blocks of 2, 1 and 4 rows

    def blocks(a):
        return lambda: (a[lo:hi] for lo, hi in zip(cuts[:-1], cuts[1:], strict=True))

    chunked = ChunkedTrainingSet(blocks(x), length, 2, input_blocks=blocks(u), n_input=1)
    for max_pairs in (1, 4, 7, 10**6):
        groups = list(pair_groups(length, max_pairs))
        assert [r for g in groups for r in g] == [0, 2, 3, 5, 6]
        mem_w, blk_w = list(memory.window_chunks(max_pairs)), list(chunked.window_chunks(max_pairs))
        mem_u, blk_u = list(memory.input_chunks(max_pairs)), list(chunked.input_chunks(max_pairs))
        assert [len(g) for g in mem_w] == [len(g) for g in groups] == [len(g) for g in blk_w]
        assert [len(g) for g in mem_u] == [len(g) for g in blk_u] == [len(g) for g in groups]
        for group, ws, wb, us, ub in zip(groups, mem_w, blk_w, mem_u, blk_u, strict=True):
            for i, a, b, c, d in zip(group, ws, wb, us, ub, strict=True):
                assert a.tobytes() == b.tobytes() == x[i, : length[i]].tobytes()
                assert c.tobytes() == d.tobytes() == u[i, : length[i] - 1].tobytes()
                assert np.shares_memory(a, x) and not np.shares_memory(b, x)
    with pytest.raises(ValueError, match="the blocks held 3 trajectories, the lengths 7"):
        list(window_groups([x[:3]], length))
    with pytest.raises(ValueError, match="more trajectories than the 7 lengths"):
        list(window_groups([x, x[:1]], length))
