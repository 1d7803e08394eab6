"""The peg's closed loop: many insertion runs stepped on the true plant in lock step, and the
metrics of one run."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from koopcli.systems.peg.insertion_rules import InsertionRules
from koopcli.systems.peg.plant import PegPlant


@dataclass(frozen=True)
class PegRun:
    """One closed-loop insertion: ``x`` (n + 1, 6) (NaN after the run stopped), ``u``
    (n, 2) N, ``force`` (n,) peak contact force per interval N, ``solve_s`` (n,) wall time
    of each ``control`` call, ``n_run`` intervals run (it stops once inserted), ``outcome``
    one of :data:`~koopcli.systems.peg.insertion_rules.OUTCOMES`, ``not_solved`` steps whose
    solver did not report solved."""

    x: np.ndarray
    u: np.ndarray
    force: np.ndarray
    solve_s: np.ndarray
    n_run: int
    outcome: str
    not_solved: int
    failed: str = ""


def run_lockstep(
    plant: PegPlant,
    controllers: Sequence[Any],
    starts: np.ndarray,
    task: InsertionRules,
    n_steps: int,
    stop_inserted: bool = True,
) -> list[PegRun]:
    """One run per start (n, 6), controller ``controllers[i]`` on start ``i`` (each a
    :class:`~koopcli.control.task.Controller`; they may be one object repeated when it keeps
    no state between calls), all stepped on the plant together. A run stops once inserted
    (``stop_inserted``) or at ``n_steps`` intervals; a plant failure ends its run as
    ``missed``."""
    n = starts.shape[0]
    ref = task.reference()
    x = np.full((n, n_steps + 1, 6), np.nan)
    u = np.full((n, n_steps, 2), np.nan)
    force = np.full((n, n_steps), np.nan)
    solve = np.full((n, n_steps), np.nan)
    x[:, 0] = starts
    active = np.ones(n, bool)
    n_run = np.zeros(n, int)
    not_solved = np.zeros(n, int)
    failed = [""] * n
    seen: set[int] = set()
    for c in controllers:
        if id(c) not in seen:
            c.reset()
            seen.add(id(c))
    for k in range(n_steps):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        for i in idx:
            t0 = time.perf_counter()
            u[i, k] = controllers[i].control(x[i, k], ref)
            solve[i, k] = time.perf_counter() - t0
            if getattr(controllers[i], "last_status", "solved") != "solved":
                not_solved[i] += 1
        xi = np.ascontiguousarray(x[idx, k])
        try:
            nxt, f = plant.step(xi, u[idx, k])
        except Exception:  # one failed drop: step the active runs one by one
            nxt, f = np.full((idx.size, 6), np.nan), np.full(idx.size, np.nan)
            for j, i in enumerate(idx):
                try:
                    a, b = plant.step(xi[j:j + 1], u[i:i + 1, k])
                    nxt[j], f[j] = a[0], b[0]
                except Exception as err:
                    failed[i] = f"step {k}: {err}"
        x[idx, k + 1] = nxt
        force[idx, k] = f
        n_run[idx] = k + 1
        done = task.inserted(nxt) if stop_inserted else np.zeros(idx.size, bool)
        for j, i in enumerate(idx):
            if failed[i] or done[j]:
                active[i] = False
    return [PegRun(x[i], u[i], force[i], solve[i], int(n_run[i]),
                   task.outcome(x[i, : n_run[i] + 1], bool(failed[i])), int(not_solved[i]),
                   failed[i]) for i in range(n)]


def tilt_limit_deg(x: np.ndarray) -> float:
    """Largest |tilt| of a run's finite states, deg."""
    th = x[np.isfinite(x[:, 2]), 2]
    return float(np.degrees(np.abs(th).max())) if th.size else float("nan")


def run_metrics(run: PegRun, dt: float, u_max: np.ndarray, tol: float = 1e-9
                ) -> dict[str, Any]:
    """Per-run metrics: outcome, time to insertion (s, None unless inserted), peak contact
    force (N), input bound violations (intervals with any ``|u_i| > u_max_i``), final
    lateral offset (m) and tilt (deg), steps run and steps not solved."""
    used = run.u[: run.n_run]
    viol = int(np.sum(np.any(~(np.abs(used) <= np.asarray(u_max) + tol), axis=1)))
    last = run.x[run.n_run]
    return {
        "outcome": run.outcome,
        "success": run.outcome == "inserted",
        "time_to_insert_s": run.n_run * dt if run.outcome == "inserted" else None,
        "peak_contact_force_n": float(np.nanmax(run.force[: run.n_run]))
        if run.n_run and np.isfinite(run.force[: run.n_run]).any() else None,
        "violations": viol,
        "final_offset_m": float(abs(last[0])) if np.isfinite(last[0]) else None,
        "final_tilt_deg": float(math.degrees(abs(last[2]))) if np.isfinite(last[2]) else None,
        "max_tilt_deg": tilt_limit_deg(run.x[: run.n_run + 1]),
        "steps": run.n_run,
        "steps_not_solved": run.not_solved,
        "failed": run.failed,
    }
