"""Closed-loop control of the systems through contact, task by task.

A control task (:class:`~koopcli.control.task.ControlTask`) is provided by its system
(``koopcli/systems/<name>/``, registered in :data:`koopcli.systems.TASKS`): its starts,
success rule, cost, plant, ceiling planner and report. The controllers are kinds in
:data:`~koopcli.control.controllers.CONTROLLERS`: Koopman MPC on a lifted linear model with
inputs (OSQP, :mod:`.mpc`), bilinear MPC, the task's tuned feedback and its planner on the
true model, no input. :func:`~koopcli.control.runner.run_task` runs every controller on the
same tasks; :mod:`.schema` is the shape of what it writes.

Pure functions and small classes on arrays: no typer, zarr, io, params or stages imports. The
names below load their module on first use (PEP 562), so ``koopcli.params``, which imports
``koopcli.control.config``, does not pay for osqp and scipy.optimize on every command.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from koopcli.control.closed_loop import ClosedLoopRun, Controller, run_closed_loop, run_many
    from koopcli.control.controllers import CONTROLLERS, ControllerKind, ControllerSpec, lineup
    from koopcli.control.cost import MPCSetup, MPCWeights
    from koopcli.control.metrics import TrackingMetrics, summarise, tracking_metrics
    from koopcli.control.mpc import BilinearMPC, KoopmanMPC, mpc_for
    from koopcli.control.pid import PID, PIDGains, tune_pid
    from koopcli.control.runner import run_task
    from koopcli.control.task import ControlTask

_WHERE = {
    "ClosedLoopRun": "closed_loop",
    "Controller": "closed_loop",
    "run_closed_loop": "closed_loop",
    "run_many": "closed_loop",
    "CONTROLLERS": "controllers",
    "ControllerKind": "controllers",
    "ControllerSpec": "controllers",
    "lineup": "controllers",
    "MPCSetup": "cost",
    "MPCWeights": "cost",
    "TrackingMetrics": "metrics",
    "summarise": "metrics",
    "tracking_metrics": "metrics",
    "KoopmanMPC": "mpc",
    "BilinearMPC": "mpc",
    "mpc_for": "mpc",
    "PID": "pid",
    "PIDGains": "pid",
    "tune_pid": "pid",
    "run_task": "runner",
    "ControlTask": "task",
}


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'koopcli.control' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"koopcli.control.{_WHERE[name]}"), name)
    globals()[name] = value
    return value


__all__ = [
    "CONTROLLERS",
    "PID",
    "BilinearMPC",
    "ClosedLoopRun",
    "ControlTask",
    "Controller",
    "ControllerKind",
    "ControllerSpec",
    "KoopmanMPC",
    "MPCSetup",
    "MPCWeights",
    "PIDGains",
    "TrackingMetrics",
    "lineup",
    "mpc_for",
    "run_closed_loop",
    "run_many",
    "run_task",
    "summarise",
    "tracking_metrics",
    "tune_pid",
]
