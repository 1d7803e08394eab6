"""Controller kinds, looked up by name in ``CONTROLLERS``, and the line-up of one task.

Each line names where a :class:`ControllerKind` lives; its module (and its solver) is imported
only when a stage builds a line-up. A kind says which controllers it offers a task: one per
model of the kind it plans with (Koopman MPC on linear models, the SQP MPC on bilinear
ones), or the task's own (its tuned feedback, its planner on the true model), or none. A new
controller is one module and one line here.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from koopcli.registry import Registry

CONTROLLERS: Registry[type[ControllerKind]] = Registry({
    "koopman_mpc": "koopcli.control.mpc:KoopmanMPCKind",
    "bilinear_mpc": "koopcli.control.mpc:BilinearMPCKind",
    "feedback": "koopcli.control.baselines:FeedbackKind",
    "ceiling": "koopcli.control.baselines:CeilingKind",
    "passive": "koopcli.control.passive:PassiveKind",
})
"""Controller kind -> its class: Koopman MPC (linear ``B``), bilinear MPC (``<base>_bl``),
the task's PID / compliant PD, the task's NMPC / MPPI on the true model, no input."""

MPC_PREFIX = "koopman_mpc_"


def mpc_name(model: str) -> str:
    """Artefact name of the Koopman MPC that plans with ``model``."""
    return f"{MPC_PREFIX}{model}"


@dataclass(frozen=True)
class ControllerSpec:
    """One controller of a line-up: artefact ``name``, its ``kind`` (a :data:`CONTROLLERS`
    key) and ``role`` (:data:`koopcli.control.task.ROLES` or the kind's own), report
    ``label`` and ``colour``, ``make()`` a fresh controller, the ``model`` it plans with
    (``None``: none), and the held-out task indices it runs on (``None``: all)."""

    name: str
    kind: str
    role: str
    label: str
    colour: str
    make: Callable[[], Any]
    model: str | None = None
    tasks: np.ndarray | None = None


class ControllerKind(ABC):
    """A kind of controller and the controllers it offers a task."""

    kind: ClassVar[str]
    """Registry key."""
    role: ClassVar[str]
    """Where its controllers stand in a task's order (``ControlTask.order``)."""
    colour: ClassVar[str] = "k"
    plans_with: ClassVar[str | None] = None
    """The fitted-model ``kind`` it plans with: one controller per such model of the task
    (``None``: it plans with no model)."""

    @classmethod
    @abstractmethod
    def offers(cls, task: Any, models: Mapping[str, Any]) -> list[ControllerSpec]:
        """The controllers of this kind on ``task`` with the entry's ``models`` (name ->
        fitted model), possibly none."""


def get_kind(name: str) -> type[ControllerKind]:
    """The controller kind registered as ``name``; the error lists the valid names."""
    try:
        return CONTROLLERS[name]
    except KeyError:
        raise KeyError(f"unknown controller kind {name!r}; choose one of "
                       f"{sorted(CONTROLLERS)}") from None


def planner_for(model_kind: str) -> type[ControllerKind]:
    """The kind that plans with fitted models of kind ``model_kind``."""
    kinds = [CONTROLLERS[k] for k in CONTROLLERS]
    for kind in kinds:
        if kind.plans_with == model_kind:
            return kind
    raise ValueError(f"no MPC plans with a {model_kind!r} model "
                     f"({', '.join(k.plans_with for k in kinds if k.plans_with)})")


def lineup(task: Any, models: Mapping[str, Any]) -> list[ControllerSpec]:
    """Every controller of every registered kind on ``task``, in the task's role order
    (``task.order``; roles it does not name after, in registry order), the Koopman MPCs in
    the order of ``models``. Each model must be planned by exactly one kind."""
    specs: list[ControllerSpec] = []
    for name in CONTROLLERS:
        specs += CONTROLLERS[name].offers(task, models)
    for model in models:
        planned = [s.name for s in specs if s.model == model]
        if not planned:
            planner_for(getattr(models[model], "kind", "linear"))  # raises: nobody plans it
        if len(planned) > 1:
            raise ValueError(f"model {model!r} is planned by several controllers: {planned}")
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise ValueError(f"controller names repeat in the line-up: {names}")
    kinds = list(CONTROLLERS)
    order = list(task.order)
    position = {m: i for i, m in enumerate(models)}

    def key(spec: ControllerSpec) -> tuple[int, int]:
        rank = (order.index(spec.role) if spec.role in order
                else len(order) + kinds.index(spec.kind))
        return rank, -1 if spec.model is None else position.get(spec.model, -1)

    return sorted(specs, key=key)
