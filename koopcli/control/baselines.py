"""The controllers a task provides itself: its tuned hand-written feedback (the block's PID,
the peg's compliant PD) and its planner on the true model, the "ceiling" (the block's NMPC,
the peg's MPPI). The kinds only ask the task (:meth:`ControlTask.feedback`,
:meth:`ControlTask.ceiling`)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from koopcli.control.controllers import ControllerKind, ControllerSpec


def _spec(kind: type[ControllerKind], baseline: Any) -> list[ControllerSpec]:
    if baseline is None:
        return []
    return [ControllerSpec(baseline.name, kind.kind, kind.role, baseline.label, kind.colour,
                           baseline.make, tasks=baseline.tasks)]


class FeedbackKind(ControllerKind):
    """The task's tuned feedback (grid-tuned on the tuning tasks)."""

    kind = "feedback"
    role = "feedback"
    colour = "black"

    @classmethod
    def offers(cls, task: Any, models: Mapping[str, Any]) -> list[ControllerSpec]:
        return _spec(cls, task.feedback())


class CeilingKind(ControllerKind):
    """The task's planner on the true model, with the Koopman MPCs' cost."""

    kind = "ceiling"
    role = "ceiling"
    colour = "tab:green"

    @classmethod
    def offers(cls, task: Any, models: Mapping[str, Any]) -> list[ControllerSpec]:
        return _spec(cls, task.ceiling())
