"""No input: the unguided system (the peg's passive drop), where a task runs it."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from koopcli.control.controllers import ControllerKind, ControllerSpec


class Passive:
    """Zero input of ``n_input`` components (a float for one)."""

    last_status = "solved"
    stateless = True
    """Keeps nothing between calls: one object may run many tasks in lock step."""

    def __init__(self, n_input: int) -> None:
        self.n_input = int(n_input)

    def reset(self) -> None:
        pass

    def control(self, x: np.ndarray, target: Any) -> float | np.ndarray:
        return 0.0 if self.n_input == 1 else np.zeros(self.n_input)


class PassiveKind(ControllerKind):
    """Offered where the task names a label for it (``ControlTask.passive_label``)."""

    kind = "passive"
    role = "passive"
    colour = "0.45"

    @classmethod
    def offers(cls, task: Any, models: Mapping[str, Any]) -> list[ControllerSpec]:
        if task.passive_label is None:
            return []
        n = task.n_input
        return [ControllerSpec("passive", cls.kind, cls.role, task.passive_label, cls.colour,
                               lambda: Passive(n))]
