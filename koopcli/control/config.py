"""``control.<name>``: the params block of the entry's control task, picked by its ``task`` key.

Every task registered in :data:`koopcli.systems.TASKS` brings its ``Config``
(``ControlTask.Config``) and names the system it runs on in
:data:`koopcli.systems.TASK_SYSTEMS`; a block without a ``task`` key takes its system's first
task. Only the named task's module is imported (a stage that reads no control block imports
none), so a new task adds its params without editing this file or ``koopcli.params``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from koopcli.errors import did_you_mean
from koopcli.systems import TASK_SYSTEMS


def tasks_of(module: str) -> list[str]:
    """The control tasks system module ``module`` provides, in registry order."""
    return [task for task, system in TASK_SYSTEMS.items() if system == module]


def task_name(block: Mapping[str, Any], module: str) -> str:
    """The task a ``control.<name>`` block names (``task``), or the first task of the entry's
    system ``module``; ``ValueError`` when the task is unknown or runs on another system."""
    offered = tasks_of(module)
    task = block.get("task") if isinstance(block, Mapping) else None
    if task is None:
        if not offered:
            raise ValueError(f"system {module!r} has no control task (tasks: "
                             f"{', '.join(sorted(TASK_SYSTEMS))})")
        return offered[0]
    if task not in TASK_SYSTEMS:
        raise ValueError(f"task {task!r} is unknown{did_you_mean(str(task), TASK_SYSTEMS)}; "
                         f"{module!r} offers {', '.join(offered) or 'none'}")
    if TASK_SYSTEMS[task] != module:
        raise ValueError(f"task {task!r} does not run on system {module!r}; set task to one "
                         f"of {', '.join(offered) or 'none (it has no control task)'}")
    return str(task)


def __getattr__(name: str) -> Any:
    # the tasks' Configs under their historical names, imported on first use
    if name == "ControlConfig":
        from koopcli.systems.block.tracking import TrackingConfig

        return TrackingConfig
    if name == "PegControlConfig":
        from koopcli.systems.peg.insertion import InsertionConfig

        return InsertionConfig
    raise AttributeError(f"module 'koopcli.control.config' has no attribute {name!r}")


__all__ = ["task_name", "tasks_of"]
