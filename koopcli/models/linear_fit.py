"""The shared least-squares fit of a Koopman matrix on a fixed lift (EDMD).

``K`` minimises ``sum ||z_{t+1} - K z_t||^2 + ridge * ||K D||^2`` over the consecutive pairs
of the training windows, with ``z = lift(x)``; with inputs, ``[K B]`` minimises
``sum ||z_{t+1} - K z_t - B u_t||^2`` plus the same relative ridge (EDMDc). The Gram
matrices ``G = Z^T Z`` and ``A = Z^T Z'`` are accumulated over chunks of trajectories, so
memory is of the lift size, not of the data (which may itself be read from zarr chunk by chunk, a
:class:`ChunkedTrainingSet`), and the result is the same as the one-shot product to
rounding. Columns are scaled to unit Gram diagonal (``D = sqrt(diag G)``) before the solve,
so ``ridge`` is relative and does not depend on the units of the observables, and
``G_s + ridge I`` is inverted through its eigen-decomposition.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from koopcli.models.base import (
    ChunkedTrainingSet,
    LinearKoopman,
    TrainingSet,
    state_output_map,
)
from koopcli.observables import Lift

MIN_RIDGE = 1e-14
"""Smallest useful relative ridge: below it the scaled Gram route is round-off."""


def check_ridge(value: float) -> float:
    """A params validator: 0 or at least ``MIN_RIDGE`` (smaller is round-off)."""
    if 0.0 < value < MIN_RIDGE:
        raise ValueError(f"must be 0 or at least {MIN_RIDGE}; smaller is round-off")
    return value


TrainingData = TrainingSet | ChunkedTrainingSet


def _has_inputs(data: TrainingData) -> bool:
    return data.u is not None or data.n_input > 0


def accumulate_gram(
    lift: Lift, data: TrainingData, max_pairs: int = 100_000,
    features: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, int]:
    """``G = W^T W``, ``A = W^T Z'`` over all pairs, and the pair count, with ``W = Z``
    (n_lift columns) or, when ``data`` carries inputs, ``W = [Z U]`` (n_lift + n_input
    columns: EDMDc), or ``W = features(Z, U)`` when given (the bilinear fit); ``A`` is
    (columns of W, n_lift).

    Each chunk of whole trajectories is lifted once; its pairs are rows ``t`` and ``t + 1``
    of the same window, and its inputs the window's ``u[:length - 1]``. ``data`` in memory
    or read chunk by chunk gives the same chunks, so the same bits.
    """
    n = lift.n_out
    with_u = _has_inputs(data)
    if features is not None and not with_u:
        raise ValueError("input features need a training set with inputs")
    G = A = None
    count = 0
    inputs = data.input_chunks(max_pairs) if with_u else None
    for windows in data.window_chunks(max_pairs):
        z = lift.transform(np.concatenate(windows))
        ends = np.cumsum([w.shape[0] for w in windows])
        is_now = np.ones(z.shape[0], dtype=bool)
        is_now[ends - 1] = False
        z_now = z[is_now]
        z_next = z[np.flatnonzero(is_now) + 1]
        if inputs is not None:
            u_now = np.concatenate(next(inputs))
            if u_now.shape[0] != z_now.shape[0]:
                raise ValueError(f"{u_now.shape[0]} inputs for {z_now.shape[0]} pairs")
            z_now = (np.concatenate([z_now, u_now], axis=1) if features is None
                     else features(z_now, u_now))
        if G is None:
            G = np.zeros((z_now.shape[1], z_now.shape[1]))
            A = np.zeros((z_now.shape[1], n))
        G += z_now.T @ z_now
        A += z_now.T @ z_next
        count += z_now.shape[0]
    if G is None:  # no pairs: the Gram of the plain lift, all zeros
        m = data.n_input if with_u else 0
        G, A = np.zeros((n + m, n + m)), np.zeros((n + m, n))
    return G, A, count


def solve_koopman(G: np.ndarray, A: np.ndarray, ridge: float) -> np.ndarray:
    """``K`` (or ``[K B]``, n_lift x columns of ``G``) from the Gram matrices, with the
    relative Tikhonov weight ``ridge``.

    ``ridge == 0`` gives the minimum-norm least-squares solution (eigenvalues of the scaled
    Gram below ``n * eps * max`` are dropped, as ``lstsq`` does with its default cut-off).
    """
    if ridge != 0.0 and ridge < MIN_RIDGE:
        raise ValueError(f"ridge={ridge} is below {MIN_RIDGE} (use 0 for exact least squares)")
    d = np.sqrt(np.diag(G))
    d = np.where(d > 0, d, 1.0)
    Gs = G / d[:, None] / d[None, :]
    w, V = np.linalg.eigh(0.5 * (Gs + Gs.T))
    if ridge == 0.0:
        keep = w > w.max() * G.shape[0] * np.finfo(float).eps
        inv = np.where(keep, 1.0 / np.where(keep, w, 1.0), 0.0)
    else:
        inv = 1.0 / (np.maximum(w, 0.0) + ridge)
    kt = (V * inv) @ (V.T @ (A / d[:, None]))
    return (kt / d[:, None]).T


def fit_edmd(lift: Lift, data: TrainingData, ridge: float) -> LinearKoopman:
    """EDMD on ``lift`` over the pairs of ``data`` (EDMDc, with ``B``, when it carries
    inputs); ``lift`` must start with the state."""
    if data.n_pairs() == 0:
        raise ValueError("the training windows hold no consecutive pairs")
    G, A, _ = accumulate_gram(lift, data)
    M = solve_koopman(G, A, ridge)
    if not np.all(np.isfinite(M)):
        raise ValueError("the least-squares solve gave a non-finite K (non-finite lifted "
                         "training states?); check the data and the lift")
    n = lift.n_out
    B = M[:, n:] if M.shape[1] > n else None
    return LinearKoopman(M[:, :n], state_output_map(data.n_state, n), lift, B)
