"""The peg insertion task's ``control_metrics.json`` (:class:`InsertionResults`): per-run
outcomes, time to insertion and peak contact force, summaries over every held-out task and
over the ceiling planner's subset (``ref``), the tuned compliant PD."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal, get_args

from koopcli.control.schema import (
    ControllerResult,
    ControlResults,
    Rate,
    Strict,
    Summary,
    solve_note,
)

Outcome = Literal["inserted", "wedged", "late", "missed"]
OUTCOMES: tuple[str, ...] = get_args(Outcome)
"""Closed-loop outcomes: ``inserted`` (the success), ``wedged`` (stalled on a two-point
contact), ``late`` (in the hole, still sliding, not deep enough at the time limit),
``missed`` (not in the hole at the time limit: on the top surface or the chamfer, toppled,
or the plant failed)."""


class InsertionRun(Strict):
    """One insertion run (SI units; ``None`` where undefined)."""

    outcome: Outcome
    success: bool
    time_to_insert_s: float | None
    peak_contact_force_n: float | None
    violations: int
    final_offset_m: float | None
    final_tilt_deg: float | None
    max_tilt_deg: float | None
    steps: int
    steps_not_solved: int
    failed: str
    task: int
    """Index of the held-out task."""


class Spread(Strict):
    """Median over the runs that define it, and with two or more the mean with its t
    interval."""

    median: float | None
    mean: float | None = None
    low: float | None = None
    high: float | None = None


class ForceSpread(Spread):
    max: float | None


class InsertionSummary(Summary):
    outcomes: dict[Outcome, int]
    wedged: Rate
    time_to_insert_s: Spread
    """Over the inserted runs, s."""
    peak_contact_force_n: ForceSpread
    violations: int
    steps_not_solved: int


class InsertionTaskRecord(Strict):
    start: list[float]
    """(x, y, theta, xdot, ydot, thetadot), SI."""


class PdTuning(Strict):
    kp: float
    kd: float
    k_theta: float
    fy: float
    n_inserted: int
    n_tasks: int
    mean_time_to_insert_s: float | None


class InsertionResults(ControlResults):
    task: Literal["peg"]
    u_max: list[float]
    """(|Fx|, |Fy|) bounds, N."""
    reference: list[float]
    """The output reference (6,) every planner steers to."""
    geometry: dict[str, Any]
    pd: PdTuning
    ref_tasks: list[int]
    """The held-out tasks the ceiling planner ran (subset ``ref``)."""
    tasks: list[InsertionTaskRecord]
    controllers: dict[str, ControllerResult[InsertionSummary, InsertionRun]]

    def headline_row(self, name: str, solve: Mapping[str, Any] | None) -> str:
        s = self.controllers[name].subsets["all"]
        return (f"{name} inserted {s.success.n}/{s.n_tasks}, wedged {s.wedged.n}"
                + solve_note(solve))
