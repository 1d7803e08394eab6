"""Multi-step prediction error with confidence intervals.

Shapes: predictions and truths are (n_traj, n_steps, n_state), step 0 the shared initial
state. The *normalised error* of trajectory i at step t is the RMS over states of
``(pred - true) / std``, with ``std`` the per-state standard deviation of the training
states. Intervals are Student-t intervals of the mean over trajectories (trajectories are
the independent units), at the requested confidence level.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats


@dataclass(frozen=True)
class Interval:
    """Mean and two-sided t-interval ``[low, high]``, elementwise over trailing axes."""

    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray
    n: int


def t_interval(samples: np.ndarray, confidence: float = 0.95) -> Interval:
    """t-interval of the mean of ``samples`` along axis 0 (n independent samples, ...).

    With one sample the interval is unbounded (NaN half-width).
    """
    samples = np.asarray(samples, dtype=np.float64)
    n = samples.shape[0]
    mean = samples.mean(axis=0)
    if n < 2:
        half = np.full_like(mean, np.nan)
    else:
        sem = samples.std(axis=0, ddof=1) / np.sqrt(n)
        half = stats.t.ppf(0.5 + confidence / 2.0, df=n - 1) * sem
    return Interval(mean=mean, low=mean - half, high=mean + half, n=n)


def normalised_error(pred: np.ndarray, true: np.ndarray, std: np.ndarray) -> np.ndarray:
    """RMS over states of ``(pred - true) / std``: shape (n_traj, n_steps)."""
    with np.errstate(over="ignore", invalid="ignore"):
        scaled = (pred - true) / std
        return np.sqrt(np.mean(scaled * scaled, axis=-1))


def rmse_per_state(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """RMSE over trajectories at each step, per state: shape (n_steps, n_state)."""
    with np.errstate(over="ignore", invalid="ignore"):
        err = pred - true
        return np.sqrt(np.mean(err * err, axis=0))


def horizon_rmse(nerr: np.ndarray, horizon: int) -> np.ndarray:
    """Per-trajectory RMS of the normalised error over steps 1..h: shape (n_traj,)."""
    h = min(horizon, nerr.shape[1] - 1)
    with np.errstate(over="ignore", invalid="ignore"):
        return np.sqrt(np.mean(nerr[:, 1 : h + 1] ** 2, axis=1))


def masked_rmse(nerr: np.ndarray, mask: np.ndarray) -> tuple[float, int]:
    """RMS of the normalised error over the samples where ``mask`` (n_traj, n_steps) holds,
    step 0 excluded; returns (value, sample count), value NaN when no sample qualifies."""
    mask = mask.copy()
    mask[:, 0] = False
    count = int(mask.sum())
    if count == 0:
        return float("nan"), 0
    with np.errstate(over="ignore", invalid="ignore"):
        return float(np.sqrt(np.mean(nerr[mask] ** 2))), count


def spectral_summary(eigenvalues: np.ndarray, tol: float = 1e-9) -> dict[str, float | int]:
    """Spectral radius and the count of eigenvalues outside the unit circle."""
    mod = np.abs(eigenvalues)
    return {
        "spectral_radius": float(mod.max()) if mod.size else 0.0,
        "n_eig_outside_unit_circle": int((mod > 1.0 + tol).sum()),
    }


def finite_or_none(value: float) -> float | None:
    """JSON has no inf/NaN: map them to null."""
    value = float(value)
    return value if np.isfinite(value) else None


def json_safe(value: object) -> object:
    """Recursively turn numpy scalars into Python ones and inf/NaN into None."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return finite_or_none(float(value))
    return value
