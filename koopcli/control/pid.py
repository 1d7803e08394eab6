"""PID position control with an output clamp and anti-windup, and its grid-search tuning."""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PIDGains:
    """``u = kp e + ki int(e) dt - kd xdot`` (N per m, N per m s, N s per m)."""

    kp: float
    ki: float
    kd: float


class PID:
    """Discrete PID on the position error ``e = r - x`` of a state ``(x, xdot, ...)``.

    Derivative on the measured velocity (no kick when the target jumps). Output clamped to
    ``|u| <= u_max``; anti-windup by conditional integration: the integral stops growing
    while the output is saturated in the direction the error pushes it.
    """

    def __init__(self, gains: PIDGains, dt: float, u_max: float) -> None:
        self.gains, self.dt, self.u_max = gains, float(dt), float(u_max)
        self.reset()

    def reset(self) -> None:
        self.integral = 0.0
        self.last_solve_s = float("nan")

    def control(self, x: np.ndarray, target: float) -> float:
        t0 = time.perf_counter()
        g = self.gains
        e = float(target) - float(x[0])
        unclamped = g.kp * e + g.ki * (self.integral + e * self.dt) - g.kd * float(x[1])
        u = min(max(unclamped, -self.u_max), self.u_max)
        if u == unclamped or np.sign(e) != np.sign(unclamped):
            self.integral += e * self.dt
        self.last_solve_s = time.perf_counter() - t0
        return u


def tune_pid(
    score: Callable[[PID], float],
    dt: float,
    u_max: float,
    kp: Sequence[float],
    ki: Sequence[float],
    kd: Sequence[float],
) -> tuple[PIDGains, float, list[tuple[PIDGains, float]]]:
    """Exhaustive grid search: the gains with the lowest ``score(pid)`` (the caller runs
    the training start states and targets, never the test ones).

    Returns the best gains, their score, and every ``(gains, score)`` tried.
    """
    tried = []
    for p, i, d in itertools.product(kp, ki, kd):
        gains = PIDGains(float(p), float(i), float(d))
        tried.append((gains, float(score(PID(gains, dt, u_max)))))
    # a diverged trial scores NaN: rank it last, never first
    best = min(tried, key=lambda gs: gs[1] if np.isfinite(gs[1]) else np.inf)
    return best[0], best[1], tried
