"""Spectral bounds of a Koopman matrix and the diagonal similarity of the deep models.

The deep models train on ``[x / std, 1, g, RBF]`` and store ``K`` on ``[x, 1, g, RBF]``:
``K = T K_s T^-1`` with ``T = diag(std, 1, ..., 1)``, which keeps ``z_{t+1} = K z_t`` linear
and leaves the spectrum unchanged.
"""

from __future__ import annotations

import numpy as np


def spectral_radius(K: np.ndarray) -> float:
    """Largest eigenvalue modulus of ``K``."""
    return float(np.max(np.abs(np.linalg.eigvals(K)))) if K.size else 0.0


def clip_spectral_radius(K: np.ndarray, rho_max: float) -> np.ndarray:
    """``K`` with every eigenvalue outside the disc ``|lambda| <= rho_max`` pulled onto it.

    Each offending eigenvalue ``lambda_i`` (right/left eigenvectors ``v_i``, ``w_i``)
    moves radially to ``rho_max * lambda_i / |lambda_i|`` by the rank-one update
    ``(lambda_i' - lambda_i) v_i w_i^H``; conjugate pairs move together so ``K`` stays
    real and the other modes are untouched. If the eigenvector basis is too
    ill-conditioned for that to land (a defective ``K``), the eigenvalues are moved in the
    real Schur form instead (:func:`_clip_schur`), which always lands and, unlike scaling the
    whole matrix, keeps every eigenvalue inside the disc (the constant observable's 1).
    """
    K = np.asarray(K, dtype=np.float64)
    lam, V = np.linalg.eig(K)
    bad = np.abs(lam) > rho_max
    if not bad.any():
        return K.copy()
    try:
        W = np.linalg.inv(V)
    except np.linalg.LinAlgError:
        W = None
    out = K.copy()
    if W is not None:
        shift = (rho_max * lam[bad] / np.abs(lam[bad])) - lam[bad]
        out = K + np.real((V[:, bad] * shift) @ W[bad, :])
        # An ill-conditioned basis can land the eigenvalues while wrecking K (entries
        # amplified by cond(V)): a change far beyond the eigenvalue shifts is refused.
        change = np.linalg.norm(out - K) / max(np.linalg.norm(K), 1e-300)
        if change > 100.0 * float(np.max(np.abs(shift))) * np.sqrt(K.shape[0]):
            return _clip_schur(K, rho_max)
    rho = spectral_radius(out)
    if not np.isfinite(rho) or rho > rho_max * (1.0 + 1e-9):
        out = _clip_schur(K if not np.isfinite(rho) else out, rho_max)
    return out


def _clip_schur(K: np.ndarray, rho_max: float) -> np.ndarray:
    """Fallback of :func:`clip_spectral_radius` for a defective ``K``.

    Through the real Schur form ``K = Q T Q^T`` (an orthogonal similarity, stable even for
    the defective eigenvalue-1 chains of free flight under gravity): a 1x1 diagonal block
    beyond ``rho_max`` is set to ``+-rho_max``, a 2x2 block (a complex pair of modulus
    ``sqrt(det)``) is scaled onto the circle. Eigenvalues inside the disc and the
    off-diagonal coupling are untouched, so a K already inside the disc comes back as is.
    """
    from scipy.linalg import schur

    K = np.asarray(K, dtype=np.float64)
    if K.size == 0 or spectral_radius(K) <= rho_max:
        return K.copy()
    T, Q = schur(K, output="real")
    n = T.shape[0]
    i = 0
    while i < n:
        if i + 1 < n and T[i + 1, i] != 0.0:
            block = T[i : i + 2, i : i + 2]
            modulus = float(np.sqrt(abs(np.linalg.det(block))))
            if modulus > rho_max:
                T[i : i + 2, i : i + 2] = block * (rho_max / modulus)
            i += 2
        else:
            if abs(T[i, i]) > rho_max:
                T[i, i] = np.copysign(rho_max, T[i, i])
            i += 1
    return Q @ T @ Q.T


def scaled_to_state_units(K_scaled: np.ndarray, std: np.ndarray) -> np.ndarray:
    """``T K_s T^-1``, ``T = diag(std, 1, ..)``: K on ``[x, ..]`` from K on ``[x/std, ..]``."""
    t = np.ones(K_scaled.shape[0])
    t[: std.size] = std
    return K_scaled * t[:, None] / t[None, :]


def state_units_to_scaled(K: np.ndarray, std: np.ndarray) -> np.ndarray:
    """Inverse of :func:`scaled_to_state_units`."""
    t = np.ones(K.shape[0])
    t[: std.size] = std
    return K * t[None, :] / t[:, None]
