"""Run a controller in closed loop on a plant (the true simulator) and record it."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

PlantStep = Callable[[np.ndarray, float, float], np.ndarray]
"""``step(x, u, dt) -> x_next``: one zero-order-hold interval of the true system."""


class Controller(Protocol):
    def reset(self) -> None:
        """Forget the state of the last run (integrators, warm starts)."""

    def control(self, x: np.ndarray, target: float) -> float:
        """The input to hold over the next interval, from the measured state ``x``."""


@dataclass(frozen=True)
class ClosedLoopRun:
    """One closed-loop run: ``t`` (n+1,) s, ``x`` (n+1, n_state), ``u`` (n,) applied inputs,
    ``solve_s`` (n,) wall time of each ``control`` call, ``target`` the position, m."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    solve_s: np.ndarray
    target: float
    failed: str = ""
    """Why the run stopped early (the plant failed), empty if it ran to the end."""
    not_solved: int = 0
    """Steps whose controller did not report ``last_status == "solved"`` (a capped or failed
    QP, still applied); a controller without ``last_status`` always solves."""


def run_closed_loop(
    plant: PlantStep,
    controller: Controller,
    x0: np.ndarray,
    target: float,
    n_steps: int,
    dt: float,
) -> ClosedLoopRun:
    """``n_steps`` intervals from ``x0``: measure, ``u = controller.control(x, target)``,
    hold ``u`` for ``dt`` s on ``plant``. The input is applied as returned (a controller
    that breaks its bounds shows up in the constraint metrics, it is not clipped here)."""
    controller.reset()
    not_solved = 0
    x = np.empty((n_steps + 1, np.asarray(x0).size))
    u = np.full(n_steps, np.nan)
    solve = np.full(n_steps, np.nan)
    x[0] = x0
    failed = ""
    for k in range(n_steps):
        t0 = time.perf_counter()
        u[k] = float(controller.control(x[k], target))
        solve[k] = time.perf_counter() - t0
        if getattr(controller, "last_status", "solved") != "solved":
            not_solved += 1
        try:
            x[k + 1] = plant(x[k], u[k], dt)
        except Exception as err:  # the plant's error ends this run, not the benchmark
            failed = f"step {k}: {err}"
            x[k + 1 :] = np.nan
            break
    return ClosedLoopRun(np.arange(n_steps + 1) * dt, x, u, solve, float(target), failed,
                         not_solved)


def run_many(
    plant: PlantStep,
    controller: Controller,
    starts: np.ndarray,
    targets: Sequence[float],
    n_steps: int,
    dt: float,
) -> list[ClosedLoopRun]:
    """One run per start state (n_runs, n_state) and target (n_runs,)."""
    return [
        run_closed_loop(plant, controller, x0, r, n_steps, dt)
        for x0, r in zip(np.asarray(starts), targets, strict=True)
    ]
