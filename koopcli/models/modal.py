"""The modal (real block-diagonal) form of a Koopman matrix, and back.

``K = P D P^-1`` with ``P`` real (n, n) and ``D`` block-diagonal: one 1x1 block per real
eigenvalue ``lambda_k`` and one 2x2 block per complex pair ``rho e^{+-i phi}``. The columns of
``P`` are ordered ``[real modes (n_real) | a-columns (n_pair) | b-columns (n_pair)]``, where
``a + i b`` is the eigenvector of ``rho e^{i phi}``; on ``(r_a, r_b)`` the block acts as

    D [r_a, r_b] = rho [cos(phi) r_a + sin(phi) r_b, -sin(phi) r_a + cos(phi) r_b],

so ``D^t`` is known in closed form (``rho^t`` and ``t phi``) and a rollout ``z_t = P D^t P^-1
z_0`` costs O(n) per step and per start instead of O(n^2). With every ``|lambda| <= 1`` the
model is stable by construction, whatever the basis.

The eigenvectors of an EDMD ``K`` can be badly conditioned (clustered or defective
eigenvalues: free flight under gravity is a Jordan chain at 1 on ``[y, ydot, 1]``).
:func:`decompose` then *regularises* the basis: it separates eigenvalues closer than a
relative ``delta`` in the real Schur form of ``K`` (an orthogonal similarity, so the change of
``K`` is ``delta`` in norm) and decomposes that, raising ``delta`` by tens until the basis is
conditioned below ``cond_max``; the change is recorded. Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TAU_MIN = 1e-12
"""Smallest decay rate ``-log|lambda|`` a mode starts with: ``|lambda| <= exp(-1e-12) < 1``."""
TAU_MAX = 50.0
"""Largest decay rate a mode starts with (``|lambda| = 0`` becomes ``e^-50``)."""


@dataclass(frozen=True)
class ModalForm:
    """``K = P D P^-1`` (see the module docstring); shapes ``n = n_real + 2 n_pair``.

    ``sign`` (n_real,) +-1 and ``tau`` (n_real,) give the real eigenvalues
    ``sign * exp(-tau)``; ``tau_pair`` and ``phi`` (n_pair,) the pairs ``exp(-tau +- i phi)``,
    ``0 < phi < pi``. ``delta`` is the relative eigenvalue separation the basis needed (0:
    the plain eigendecomposition), ``change`` the relative change ``||K' - K|| / ||K||`` of the
    matrix this form represents (the separation, and the bound ``|lambda| < 1``).
    """

    P: np.ndarray
    sign: np.ndarray
    tau: np.ndarray
    tau_pair: np.ndarray
    phi: np.ndarray
    delta: float = 0.0
    change: float = 0.0

    @property
    def n(self) -> int:
        return int(self.P.shape[0])

    @property
    def n_real(self) -> int:
        return int(self.sign.size)

    @property
    def n_pair(self) -> int:
        return int(self.phi.size)

    def block(self) -> np.ndarray:
        """``D`` (n, n)."""
        return block_matrix(self.sign * np.exp(-self.tau), np.exp(-self.tau_pair), self.phi)

    def matrix(self) -> np.ndarray:
        """``K = P D P^-1`` (n, n)."""
        return assemble(self.P, self.block())

    def condition(self) -> float:
        """2-norm condition number of ``P``."""
        return float(np.linalg.cond(self.P))


def block_matrix(real: np.ndarray, rho: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """``D`` of real eigenvalues ``real`` (n_real,) and pairs ``rho e^{+-i phi}`` (n_pair,)."""
    nr, nc = real.size, phi.size
    n = nr + 2 * nc
    D = np.zeros((n, n))
    D[np.arange(nr), np.arange(nr)] = real
    a = nr + np.arange(nc)
    b = a + nc
    c, s = rho * np.cos(phi), rho * np.sin(phi)
    D[a, a], D[a, b], D[b, a], D[b, b] = c, s, -s, c
    return D


def assemble(P: np.ndarray, D: np.ndarray) -> np.ndarray:
    """``P D P^-1`` by a solve (no explicit inverse)."""
    return np.linalg.solve(P.T, (P @ D).T).T


def _plain(K: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Real basis, real eigenvalues, pair eigenvalues (upper half plane) of ``K``."""
    lam, V = np.linalg.eig(K)
    # LAPACK returns real eigenvalues with an imaginary part of exactly 0 and complex ones
    # in conjugate pairs (conjugate eigenvectors)
    real = np.flatnonzero(lam.imag == 0.0)
    upper = np.flatnonzero(lam.imag > 0.0)
    P = np.concatenate([V[:, real].real, V[:, upper].real, V[:, upper].imag], axis=1)
    return P, lam[real].real, lam[upper]


def _separated_schur(K: np.ndarray, delta: float) -> np.ndarray:
    """``K`` with eigenvalues closer than ``delta * max(1, |lambda|)`` pulled apart, through its
    real Schur form ``K = Q T Q^T``: only the diagonal of ``T`` (1x1 blocks and the real part
    of 2x2 blocks) moves, towards 0, by ``delta`` per cluster member."""
    from scipy.linalg import schur

    T, Q = schur(K, output="real")
    n = T.shape[0]
    # the eigenvalue of each diagonal block, and where the block sits
    blocks: list[tuple[int, int, complex]] = []
    i = 0
    while i < n:
        if i + 1 < n and T[i + 1, i] != 0.0:
            lam = np.linalg.eigvals(T[i : i + 2, i : i + 2])
            blocks.append((i, 2, complex(lam[np.argmax(lam.imag)])))
            i += 2
        else:
            blocks.append((i, 1, complex(T[i, i])))
            i += 1
    lams = np.array([b[2] for b in blocks])
    # largest modulus first; each eigenvalue too close to one placed before it moves its real
    # part towards 0 (which lowers its modulus, so none leaves the unit disc) until it is
    # delta away from all of them
    order = np.argsort(-np.abs(lams), kind="stable")
    shift = np.zeros(len(blocks))
    placed: list[complex] = []
    for k in order:
        lam = lams[k]
        gap = delta * max(1.0, abs(lam))
        step = -gap if lam.real >= 0 else gap
        moved = lam
        while any(abs(p - moved) < gap for p in placed):
            moved += step
        shift[k] = moved.real - lam.real
        placed.append(moved)
    T = T.copy()
    for (start, size, _), s in zip(blocks, shift, strict=True):
        idx = np.arange(start, start + size)
        T[idx, idx] += s
    return Q @ T @ Q.T


def decompose(K: np.ndarray, cond_max: float = 1e8, delta_max: float = 1e-2) -> ModalForm:
    """The modal form of ``K`` (n, n), with every ``|lambda|`` capped just below 1.

    Plain eigendecomposition when its basis is conditioned below ``cond_max``; else the
    eigenvalues are separated by a relative ``delta`` of 1e-6, 1e-5, ... up to ``delta_max``
    (see the module docstring) until it is. Raises ``ValueError`` if no ``delta`` gets there.
    """
    K = np.asarray(K, dtype=np.float64)
    if K.ndim != 2 or K.shape[0] != K.shape[1] or not np.all(np.isfinite(K)):
        raise ValueError(f"K must be a finite square matrix, got shape {K.shape}")
    delta, target = 0.0, K
    P, real, pairs = _plain(K)
    cond = np.linalg.cond(P)
    while not cond <= cond_max:
        delta = 1e-6 if delta == 0.0 else delta * 10.0
        if delta > delta_max * (1 + 1e-12):
            raise ValueError(f"the eigenvectors of K stay conditioned above {cond_max:.1e} "
                             f"after separating its eigenvalues by {delta_max:g} (relative)")
        target = _separated_schur(K, delta)
        P, real, pairs = _plain(target)
        cond = np.linalg.cond(P)
    # numpy's eigenvectors have unit norm: each real column, and each pair's |a|^2 + |b|^2
    tau = np.clip(-np.log(np.maximum(np.abs(real), np.exp(-TAU_MAX))), TAU_MIN, TAU_MAX)
    tau_pair = np.clip(-np.log(np.maximum(np.abs(pairs), np.exp(-TAU_MAX))), TAU_MIN, TAU_MAX)
    form = ModalForm(P, np.where(real < 0, -1.0, 1.0), tau, tau_pair, np.angle(pairs))
    change = float(np.linalg.norm(form.matrix() - K) / max(np.linalg.norm(K), 1e-300))
    return ModalForm(form.P, form.sign, form.tau, form.tau_pair, form.phi, delta, change)
