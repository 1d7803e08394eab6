"""The shape of ``data/<entry>/control_metrics.json``: the parts every control task shares.

Each task's :attr:`~koopcli.control.task.ControlTask.Results` subclasses
:class:`ControlResults` with its own per-run records, summaries and top-level facts; the
report and the CLI read a task's metrics through it (:func:`koopcli.control_schema.
load_control_metrics`), never by string keys into a raw dict. Every model is
``extra="forbid"``, so drift is an error; every statistic that JSON may hold as null (an
interval over one task, a rate over none) is ``float | None``. Solve times are not here:
they are wall times, kept in the timing file.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Generic, Literal, TypeVar

from pydantic import BaseModel, ConfigDict


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Rate(Strict):
    """``n`` of the tasks, their fraction and its Wilson interval."""

    n: int
    rate: float | None
    low: float | None
    high: float | None


class MeanInterval(Strict):
    """Mean over tasks with its Student-t interval."""

    mean: float | None
    low: float | None
    high: float | None


class OpenLoop(Strict):
    """A model's error predicting the validation runs under their inputs (first state
    component, m)."""

    horizon_steps: int
    rms_x_to_horizon_m: float | None
    rms_x_at_horizon_m: float | None
    rms_x_to_end_m: float | None
    duration_s: float | None = None
    """Length of the validation runs, s (the block's)."""


class ModelInfo(Strict):
    controller: str
    """Artefact name of the Koopman MPC that plans with the model."""
    n_lift: int
    open_loop: OpenLoop


class PairedComparison(Strict):
    """Exact McNemar test of controllers ``a`` and ``b`` on the ``n`` tasks both ran."""

    a: str
    b: str
    contrast: Literal["vs ceiling", "vs best baseline", "yardstick vs best lifted", "pair"]
    n: int
    b01: int
    """Tasks where ``a`` failed and ``b`` succeeded."""
    b10: int
    """Tasks where ``a`` succeeded and ``b`` failed."""
    rate_diff: float | None
    """Success rate of ``a`` minus that of ``b`` on the shared tasks."""
    p_value: float
    p_holm: float
    family_size: int
    exploratory: bool
    verdict: Literal["a succeeds more", "b succeeds more", "not separated", "same outcomes"]


class Comparisons(Strict):
    test: str
    confidence: float
    family: list[PairedComparison]
    """The pre-declared headline family (:mod:`koopcli.control.comparisons`)."""
    all_pairs: list[PairedComparison]
    """Every pair, its own Holm family: secondary evidence."""


class Summary(Strict):
    """What every task's summary over runs holds."""

    n_tasks: int
    success: Rate


S = TypeVar("S", bound=Summary)
R = TypeVar("R", bound=BaseModel)


class ControllerResult(Strict, Generic[S, R]):
    """One controller on the held-out tasks: summaries per subset, one record per run."""

    label: str
    colour: str
    kind: str
    """Its :data:`~koopcli.control.controllers.CONTROLLERS` key."""
    role: str
    """``passive``, ``feedback``, ``model`` (a Koopman MPC), ``ceiling`` or a kind's own."""
    model: str | None
    """The model it plans with (``None``: none)."""
    subsets: dict[str, S]
    per_task: list[R]


class ControlResults(Strict):
    """What every task's ``control_metrics.json`` holds."""

    schema_version: Literal[1]
    entry: str
    task: str
    params: dict[str, Any]
    """``control.<name>`` as the stage ran it (compared with params.yaml by the report)."""
    seed: int
    inputs: dict[str, str]
    """Fingerprints of the trajectories and each model the stage read."""
    fingerprint: str
    dt: float
    """Control interval (the models' step), s."""
    n_steps: int
    confidence: float
    models: dict[str, ModelInfo]
    n_val_runs: int
    tasks: list[Any]
    order: list[str]
    """Controllers in run and report order."""
    controllers: dict[str, ControllerResult[Any, Any]]
    comparisons: Comparisons

    # -- views ---------------------------------------------------------------------------

    def names(self, role: str | None = None) -> list[str]:
        """Controllers in report order, those of ``role`` only if given."""
        return [n for n in self.order if role is None or self.controllers[n].role == role]

    def ceiling(self) -> str | None:
        """The task's planner on the true model, if it ran."""
        found = self.names("ceiling")
        return found[0] if found else None

    def labels(self) -> dict[str, str]:
        return {n: self.controllers[n].label for n in self.order}

    def colours(self) -> dict[str, str]:
        return {n: self.controllers[n].colour for n in self.order}

    def headline_row(self, name: str, solve: Mapping[str, Any] | None) -> str:
        """One controller's line of :meth:`headline`; tasks override it with their own
        metric."""
        s = self.controllers[name].subsets["all"]
        return f"{name} success {s.success.n}/{s.n_tasks}" + solve_note(solve)

    def headline(self, solve_times: Mapping[str, Mapping[str, Any]] | None = None
                 ) -> list[str]:
        """One line per controller (``koop control`` prints them): its success on every
        task, the task's headline metric and, given the timing file's ``solve_times``, the
        median solve time."""
        times = solve_times or {}
        return [self.headline_row(n, times.get(n)) for n in self.order]


def solve_note(solve: Mapping[str, Any] | None) -> str:
    if not solve or solve.get("median_s") is None:
        return ""
    return f", solve median {solve['median_s'] * 1e3:.3g} ms"
