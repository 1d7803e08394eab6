"""The peg's hand-written baseline: a compliant PD on the lateral offset with a tilt term and
a constant vertical force, and its grid tuning on training tasks."""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from koopcli.systems.peg.closed_loop import run_lockstep, run_metrics
from koopcli.systems.peg.insertion_rules import InsertionRules
from koopcli.systems.peg.plant import PegPlant


@dataclass(frozen=True)
class PDGains:
    kp: float
    """N/m on the lateral offset x - x_ref."""
    kd: float
    """N s/m on xdot."""
    k_theta: float
    """N/rad on the tilt: a tilted peg is pushed the way its bottom leans out (the corner
    that hangs low is moved away from the wall it would catch), theta > 0 -> Fx > 0."""
    fy: float
    """N, constant vertical force (negative pushes down)."""


class CompliantPD:
    """A hand-written compliant strategy: PD on the lateral offset and a tilt term towards
    the hole axis, a constant vertical force, clipped to the bounds."""

    last_status = "solved"
    stateless = True
    """Keeps nothing between calls: one object runs many tasks in lock step."""

    def __init__(self, gains: PDGains, u_max: np.ndarray) -> None:
        self.gains = gains
        self.u_max = np.asarray(u_max, float)

    def reset(self) -> None:
        pass

    def control(self, x: np.ndarray, target: np.ndarray) -> np.ndarray:
        g = self.gains
        fx = -g.kp * (x[0] - target[0]) - g.kd * x[3] + g.k_theta * x[2]
        return np.clip(np.array([fx, g.fy]), -self.u_max, self.u_max)


def tune_pd(plant: PegPlant, rules: InsertionRules, starts: np.ndarray, n_steps: int,
            dt: float, u_max: np.ndarray, kp: Sequence[float], kd: Sequence[float],
            k_theta: Sequence[float], fy: Sequence[float]
            ) -> tuple[PDGains, dict[str, Any]]:
    """The grid point with the most insertions on the training ``starts`` (n, 6), ties broken
    by the shorter mean time to insertion, then grid order; and its record (insertions, tasks,
    mean time to insertion s). Every grid point on every start is stepped on the plant
    together (one run per pair, one parallel integration per step)."""
    grid = _grid(kp, kd, k_theta, fy)
    n = len(starts)
    controllers = [CompliantPD(g, u_max) for g in grid for _ in range(n)]
    runs = run_lockstep(plant, controllers, np.tile(starts, (len(grid), 1)), rules, n_steps)
    return choose(grid, [runs[j * n:(j + 1) * n] for j in range(len(grid))], dt, u_max)


def _grid(kp: Sequence[float], kd: Sequence[float], k_theta: Sequence[float],
          fy: Sequence[float]) -> list[PDGains]:
    return [PDGains(p, d, th, f) for p, d, th, f in itertools.product(kp, kd, k_theta, fy)]


def choose(grid: list[PDGains], runs: list[list[Any]], dt: float, u_max: np.ndarray
            ) -> tuple[PDGains, dict[str, Any]]:
    """The gains whose runs (``runs[j]``: grid point ``j`` on every start, any list of run
    records) insert most, ties
    by the shorter mean time to insertion, then grid order; and its record."""
    best: tuple[float, float] | None = None
    chosen = None
    for gains, per_gain in zip(grid, runs, strict=True):
        per = [run_metrics(r, dt, u_max) for r in per_gain]
        k = sum(m["success"] for m in per)
        tti = [m["time_to_insert_s"] for m in per if m["success"]]
        key = (-k, float(np.mean(tti)) if tti else math.inf)
        if best is None or key < best:
            best, chosen = key, gains
    assert chosen is not None and best is not None
    return chosen, {"n_inserted": -int(best[0]), "n_tasks": len(runs[0]),
                    "mean_time_to_insert_s": best[1] if math.isfinite(best[1]) else None}
