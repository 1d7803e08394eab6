"""Closed-loop control of the systems through contact: Koopman MPC on a lifted linear (or
bilinear) model with inputs (OSQP), the block's PID and nonlinear MPC, the peg's insertion
task with its compliant PD and sampling MPC on the true simulator (:mod:`.peg`),
closed-loop runners on the true simulators and the metrics.

Pure functions and small classes on arrays: no typer, zarr or params imports. The names
below load their module on first use (PEP 562), so ``koopcli.params``, which imports
``koopcli.control.config``, does not pay for osqp and scipy.optimize on every command.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from koopcli.control.closed_loop import ClosedLoopRun, Controller, run_closed_loop, run_many
    from koopcli.control.metrics import TrackingMetrics, summarise, tracking_metrics
    from koopcli.control.mpc import BilinearMPC, KoopmanMPC, MPCWeights, mpc_for
    from koopcli.control.nmpc import BlockNMPC
    from koopcli.control.pid import PID, PIDGains, tune_pid

_WHERE = {
    "ClosedLoopRun": "closed_loop",
    "Controller": "closed_loop",
    "run_closed_loop": "closed_loop",
    "run_many": "closed_loop",
    "TrackingMetrics": "metrics",
    "summarise": "metrics",
    "tracking_metrics": "metrics",
    "KoopmanMPC": "mpc",
    "BilinearMPC": "mpc",
    "mpc_for": "mpc",
    "MPCWeights": "mpc",
    "BlockNMPC": "nmpc",
    "PID": "pid",
    "PIDGains": "pid",
    "tune_pid": "pid",
}


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'koopcli.control' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"koopcli.control.{_WHERE[name]}"), name)
    globals()[name] = value
    return value


__all__ = [
    "PID",
    "BilinearMPC",
    "BlockNMPC",
    "ClosedLoopRun",
    "Controller",
    "KoopmanMPC",
    "MPCWeights",
    "PIDGains",
    "TrackingMetrics",
    "run_closed_loop",
    "run_many",
    "summarise",
    "mpc_for",
    "tracking_metrics",
    "tune_pid",
]
