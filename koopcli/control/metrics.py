"""Tracking metrics of closed-loop runs."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from koopcli.control.closed_loop import ClosedLoopRun


def rms_error(x: np.ndarray, target: float) -> float:
    """Root mean square of ``x - target`` over the samples of ``x`` (n,)."""
    return float(np.sqrt(np.mean((np.asarray(x, float) - target) ** 2)))


def settle_time(t: np.ndarray, x: np.ndarray, target: float, band: float) -> float:
    """First time after which ``|x - target| <= band`` holds to the end; ``inf`` if the last
    sample is outside the band (or a sample is NaN)."""
    err = np.abs(np.asarray(x, float) - target)
    outside = ~(err <= band)
    if outside[-1]:
        return float("inf")
    if not outside.any():
        return float(t[0])
    return float(t[np.flatnonzero(outside)[-1] + 1])


def constraint_violations(u: np.ndarray, u_max: float, tol: float = 1e-6) -> int:
    """Number of inputs with ``|u| > u_max + tol`` (a NaN input counts)."""
    return int(np.sum(~(np.abs(np.asarray(u, float)) <= u_max + tol)))


@dataclass(frozen=True)
class TrackingMetrics:
    rms_error: float
    """m, over the whole run."""
    final_error: float
    """|x_N - r|, m."""
    settle_time: float
    """s, ``inf`` if never settled."""
    violations: int
    success: bool
    """final error within ``tol`` and the run finished."""
    solve_median_s: float
    solve_p95_s: float


def tracking_metrics(
    run: ClosedLoopRun, u_max: float, band: float = 0.02, tol: float = 0.02
) -> TrackingMetrics:
    """Metrics of one run; ``band`` (m) for the settle time, ``tol`` (m) for success."""
    pos = run.x[:, 0]
    final = float(abs(pos[-1] - run.target))
    solve = run.solve_s[np.isfinite(run.solve_s)]
    return TrackingMetrics(
        rms_error=rms_error(pos, run.target),
        final_error=final,
        settle_time=settle_time(run.t, pos, run.target, band),
        violations=constraint_violations(run.u, u_max),
        success=bool(not run.failed and final <= tol),
        solve_median_s=float(np.median(solve)) if solve.size else float("nan"),
        solve_p95_s=float(np.percentile(solve, 95)) if solve.size else float("nan"),
    )


def summarise(
    runs: Sequence[ClosedLoopRun], u_max: float, band: float = 0.02, tol: float = 0.02
) -> dict[str, float]:
    """Over runs: mean RMS and final error, median settle time (``inf`` if half never
    settle), total violations, success rate, and solve-time median and p95 over every step
    of every run."""
    per = [tracking_metrics(r, u_max, band, tol) for r in runs]
    solve = np.concatenate([r.solve_s[np.isfinite(r.solve_s)] for r in runs])
    return {
        "rms_error": float(np.mean([m.rms_error for m in per])),
        "final_error": float(np.mean([m.final_error for m in per])),
        "settle_time_median": float(np.median([m.settle_time for m in per])),
        "violations": int(sum(m.violations for m in per)),
        "success_rate": float(np.mean([m.success for m in per])),
        "solve_median_s": float(np.median(solve)),
        "solve_p95_s": float(np.percentile(solve, 95)),
        "n_runs": len(per),
    }


def as_dict(m: TrackingMetrics) -> dict:
    return asdict(m)
