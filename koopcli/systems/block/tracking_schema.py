"""The block tracking task's ``control_metrics.json`` (:class:`TrackingResults`): per-run
errors and settle times, summaries per target subset (all, inside and outside the sticking
band), the tuned PID."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

from koopcli.control.schema import (
    ControllerResult,
    ControlResults,
    MeanInterval,
    Strict,
    Summary,
    solve_note,
)


class TrackingRun(Strict):
    """One closed-loop run: errors in m, settle time in s (``None``: never settled)."""

    rms_error: float | None
    final_error: float | None
    settle_time: float | None
    violations: int
    success: bool
    failed: str
    steps_not_solved: int


class TrackingSummary(Summary):
    """Over the runs of a subset: mean RMS and final error (m) with t intervals, median
    settle time (s, ``None`` when half or more never settle), total input-bound violations."""

    rms_error: MeanInterval
    final_error: MeanInterval
    settle_time_median: float | None
    n_settled: int
    violations: int


class TrackingTaskRecord(Strict):
    start: list[float]
    """(x, xdot), m and m/s."""
    target: float
    """m."""
    inside: bool
    """The target lies inside the sticking band |r| <= F_brk / k."""


class PidTuning(Strict):
    kp: float
    ki: float
    kd: float
    score: float | None
    """Mean of RMS error + pid_final_weight x final error over the tuning tasks, m."""


class TrackingResults(ControlResults):
    task: Literal["block"] = "block"
    u_max: float
    """|u| <= u_max, N."""
    band: float
    """The sticking band F_brk / k, m."""
    pid: PidTuning
    tasks: list[TrackingTaskRecord]
    controllers: dict[str, ControllerResult[TrackingSummary, TrackingRun]]

    def headline_row(self, name: str, solve: Mapping[str, Any] | None) -> str:
        s = self.controllers[name].subsets["all"]
        final = s.final_error.mean
        error = "n/a" if final is None else f"{final * 1e3:.1f}"
        return (f"{name} success {s.success.n}/{s.n_tasks}, final error {error} mm"
                + solve_note(solve))
