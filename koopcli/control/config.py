"""``control.<entry>``: the params block of the entry's control task, picked by its ``task`` key.

Every task registered in :data:`koopcli.systems.TASKS` brings its ``Config``
(``ControlTask.Config``); :data:`AnyControlConfig` is their discriminated union, so a new task
adds its params here without editing this file or ``koopcli.params``. An absent ``task`` key
picks the task whose ``task`` field has a default (the block's tracking task).

Importing this module imports every task's module, which is light by contract (numpy and
pydantic at the top, the plants and solvers where they are used).
"""

from __future__ import annotations

from typing import Annotated, Any, Union

from pydantic import Discriminator, Tag

from koopcli.systems import TASKS
from koopcli.systems.block.tracking import TrackingConfig as ControlConfig
from koopcli.systems.peg.insertion import InsertionConfig as PegControlConfig

_TASKS = {name: TASKS[name] for name in TASKS}

TASK_SYSTEMS: dict[str, str] = {name: task.system for name, task in _TASKS.items()}
"""Control task -> the system module it runs on."""

CONTROL_TASKS: dict[str, str] = {}
"""System module -> the control task it provides (``control.<entry>.task``): the first
registered where a system provides several (:data:`TASK_SYSTEMS` holds them all)."""
for _name, _system in TASK_SYSTEMS.items():
    CONTROL_TASKS.setdefault(_system, _name)

DEFAULT_TASK: str = next(name for name, task in _TASKS.items()
                         if not task.Config.model_fields["task"].is_required())
"""The task of a ``control.<entry>`` block without a ``task`` key."""


def _task_of(value: Any) -> str:
    if isinstance(value, dict):
        return str(value.get("task", DEFAULT_TASK))
    return str(getattr(value, "task", DEFAULT_TASK))


AnyControlConfig = Annotated[
    Union[tuple(Annotated[task.Config, Tag(name)] for name, task in _TASKS.items())],  # noqa: UP007
    Discriminator(_task_of),
]
"""``control.<entry>``: picked by its ``task`` key (absent: :data:`DEFAULT_TASK`'s)."""

__all__ = ["CONTROL_TASKS", "DEFAULT_TASK", "TASK_SYSTEMS", "AnyControlConfig", "ControlConfig",
           "PegControlConfig"]
