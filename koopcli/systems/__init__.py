"""Dynamical systems, one module each, looked up by name in ``SYSTEMS``, and the control
tasks they provide, in ``TASKS``.

Each line names where the system's class (or task's) lives; the module is imported on
lookup, so a stage of the block never loads the peg's compiled kernels. A new system is one
module and one line here; a new control task is a module in its system's folder and one
line in ``TASKS``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from koopcli.registry import Registry

if TYPE_CHECKING:
    from koopcli.control.task import ControlTask
    from koopcli.systems.base import System

SYSTEMS: Registry[type[System]] = Registry({
    "block": "koopcli.systems.block:SlidingBlock",
    "peg": "koopcli.systems.peg.system:Peg",
    "mujoco": "koopcli.systems.mujoco:MujocoScene",
})

RECORDED: Registry[type[System]] = Registry({"recorded": "koopcli.systems.recorded:Recorded"})
"""Systems whose trajectories are imported from files, not simulated: ``koop simulate``
imports them (``koopcli.systems.recorded.importer``); they draw no initial states."""

MODULES: Registry[type[System]] = SYSTEMS | RECORDED
"""Every module a study entry may name (``systems: {<entry>: <module>}``)."""

TASKS: Registry[type[ControlTask]] = Registry({
    "block": "koopcli.systems.block.tracking:TrackingTask",
    "peg": "koopcli.systems.peg.insertion:InsertionTask",
    "peg_contact": "koopcli.systems.peg.contact_task:ContactTask",
})
"""Control tasks by name (``control.<name>.task``); each class names the system module it
runs on (``ControlTask.system``). Its module is imported to validate the params, so it keeps
its plant and planners in modules it imports where it uses them."""

TASK_SYSTEMS: dict[str, str] = {"block": "block", "peg": "peg", "peg_contact": "peg"}
"""Control task -> the system module it runs on (its class's ``system``, which a test holds
to this), known without importing the task: a block without ``task`` takes its system's
first."""

_BASE = ("SimulationConfig", "SimulationResult", "System")


def get_system(name: str) -> type[System]:
    """The system class registered as ``name``; the error lists the valid names."""
    try:
        return MODULES[name]
    except KeyError:
        raise KeyError(f"unknown system {name!r}; choose one of {sorted(MODULES)}") from None


def get_task(name: str) -> type[ControlTask]:
    """The control task registered as ``name``; the error lists the valid names."""
    try:
        return TASKS[name]
    except KeyError:
        raise KeyError(f"unknown control task {name!r}; choose one of {sorted(TASKS)}"
                       ) from None


def __getattr__(name: str) -> Any:
    if name in _BASE:
        from koopcli.systems import base

        return getattr(base, name)
    raise AttributeError(f"module 'koopcli.systems' has no attribute {name!r}")


__all__ = ["MODULES", "RECORDED", "SYSTEMS", "TASKS", "TASK_SYSTEMS", "SimulationConfig",
           "SimulationResult",
           "System", "get_system", "get_task"]
