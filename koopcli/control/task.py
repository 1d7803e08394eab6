"""The control-task interface: what a system provides so that one closed-loop stage can run
every controller on it.

A :class:`ControlTask` is one family of closed-loop tasks on one system (the block's
tracking, the peg's insertions): its params block (``control.<name>``, :attr:`Config`), the
held-out and tuning tasks drawn from named seed streams, the true plant and the loop on it,
the success rule and per-run metrics, the cost it hands to Koopman MPC, the controllers it
provides itself (a tuned hand-written feedback, its planner on the true model, the "ceiling"),
the typed ``control_metrics.json`` it writes (:attr:`Results`) and what its report section
draws. Tasks live in their system's folder and are registered in
:data:`koopcli.systems.TASKS`; controllers come from :data:`koopcli.control.controllers.
CONTROLLERS`.

A task's module is imported whenever ``params.yaml`` is validated (its ``Config`` is part of
the params schema), so it imports only numpy, pydantic and this package's light modules at
the top; its plant, planners and figures are imported where they are used.

Pure: no typer, zarr, io, params or stages imports.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol

import numpy as np
from pydantic import BaseModel

from koopcli.control.cost import MPCSetup
from koopcli.control.section import Item
from koopcli.seeding import int_seed_for, rng_for

ROLES = ("passive", "feedback", "model", "ceiling")
"""Controller roles a task orders: no input, the task's tuned hand-written feedback, one
Koopman MPC per model, the task's planner on the true model."""


class Controller(Protocol):
    def reset(self) -> None:
        """Forget the last run (integrators, warm starts, the last input)."""

    def control(self, x: np.ndarray, target: Any) -> Any:
        """The input to hold over the next interval from the measured state ``x``."""


@dataclass(frozen=True)
class Streams:
    """The named random streams of one control block's stage: every draw of a task comes
    from ``(seed, "control", entry, name)``, independent of the others; ``entry`` is the
    block's name (a block named after its study entry draws what it always drew)."""

    seed: int
    entry: str

    def rng(self, name: str) -> np.random.Generator:
        return rng_for(self.seed, "control", self.entry, name)

    def int_seed(self, name: str) -> int:
        return int_seed_for(self.seed, "control", self.entry, name)


@dataclass(frozen=True)
class TaskSet:
    """``n`` closed-loop tasks: start states ``starts`` (n, n_state), the controllers'
    targets ``targets`` (n, ...) in the task's units, one JSON-plain record per task for
    ``control_metrics.json`` (``records``) and the named subsets the metrics are summarised
    over (``subsets``: name -> (n,) bool, ``"all"`` first)."""

    starts: np.ndarray
    targets: np.ndarray
    records: list[dict[str, Any]]
    subsets: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.starts.shape[0])


@dataclass(frozen=True)
class Baseline:
    """A controller a task provides itself (its tuned feedback, its ceiling planner):
    artefact ``name``, report ``label``, ``make()`` a fresh controller, ``tasks`` the held-out
    task indices it runs on (``None``: all)."""

    name: str
    label: str
    make: Callable[[], Controller]
    tasks: np.ndarray | None = None


@dataclass(frozen=True)
class Tuning:
    """A task's tuning of its feedback: ``key`` names the record in the metrics (and the wall
    time ``<key>_tuning_s``), ``record`` is JSON-plain."""

    key: str
    record: dict[str, Any]


class ControlTask(ABC):
    """One closed-loop task family on one system; one instance per control block and run."""

    name: ClassVar[str]
    """Registry key: ``control.<name>.task``."""
    system: ClassVar[str]
    """The system module the task runs on (a :data:`koopcli.systems.SYSTEMS` key)."""
    Config: ClassVar[type[BaseModel]]
    """``control.<name>``: pydantic, ``extra="forbid"``, with a ``task: Literal[name]`` field
    and at least ``models``, ``horizon``, ``run_duration`` and ``confidence``."""
    Results: ClassVar[type[BaseModel]]
    """The typed ``control_metrics.json`` (a :class:`koopcli.control.schema.ControlResults`)."""
    order: ClassVar[tuple[str, ...]] = ROLES
    """Controller roles in run and report order; roles it does not name come last."""
    tuning_stream: ClassVar[str] = "tuning-tasks"
    """The seed stream of the tuning tasks (the held-out ones draw from ``"tasks"``)."""
    passive_label: ClassVar[str | None] = None
    """The report label of the no-input controller, or ``None`` where the task runs none."""
    run_keys: ClassVar[tuple[str, ...]] = ("states",)
    """Arrays of each controller artefact that the report section reads."""

    def __init__(self, cfg: Any, system: Any, *, dt: float, entry: str, streams: Streams,
                 stride: int = 1) -> None:
        """``cfg``: a :attr:`Config`; ``system``: the entry's system (a
        :class:`~koopcli.systems.base.System` of module :attr:`system`); ``dt``: the control
        interval (the models' step), s, ``stride`` output intervals of the simulation;
        ``entry`` names the control block in messages (``control.<entry>``); ``streams``
        its random streams."""
        self.cfg, self.system, self.dt = cfg, system, float(dt)
        self.entry, self.streams, self.stride = entry, streams, int(stride)
        self.n_steps = int(round(cfg.run_duration / self.dt))

    @property
    def n_input(self) -> int:
        return int(self.system.n_input)

    # -- params the task cannot run ---------------------------------------------------

    @classmethod
    def check(cls, cfg: Any, system: Any, entry: str) -> None:
        """Refuse params the task cannot run before any data is read: a
        :class:`~koopcli.errors.ParamsError` that names the key (``control.<name>.<key>``).
        By default the task runs whatever its ``Config`` accepts."""
        return None

    # -- tasks ------------------------------------------------------------------------

    @abstractmethod
    def held_out(self) -> TaskSet:
        """The held-out tasks every controller is scored on (stream ``"tasks"``)."""

    @abstractmethod
    def tuning(self) -> TaskSet:
        """The tasks the feedback is tuned on (stream :attr:`tuning_stream`)."""

    # -- the controllers --------------------------------------------------------------

    @abstractmethod
    def mpc(self) -> MPCSetup:
        """The cost, horizon and bounds every Koopman MPC of the task plans with."""

    def tuning_note(self) -> str | None:
        """What :meth:`tune` tunes, for the progress line ("the PID on 4 training tasks
        (96 gains)"); ``None``: nothing to tune."""
        return None

    def tune(self, tasks: TaskSet) -> Tuning | None:
        """Tune the feedback on ``tasks`` (never the held-out ones)."""
        return None

    def feedback(self) -> Baseline | None:
        """The tuned hand-written feedback (after :meth:`tune`), or ``None``."""
        return None

    def ceiling(self) -> Baseline | None:
        """The planner on the true model, or ``None``."""
        return None

    # -- the closed loop and its scores -----------------------------------------------

    @abstractmethod
    def run(self, controller: Controller, tasks: TaskSet, idx: np.ndarray) -> list[Any]:
        """Run ``controller`` on the tasks ``idx`` on the true plant, one run record each
        (with ``solve_s`` (n_steps,), the wall time of each control call, NaN where none)."""

    def run_fresh(self, make: Callable[[], Controller], tasks: TaskSet, idx: np.ndarray
                  ) -> list[Any]:
        """:meth:`run` with controllers made by ``make`` (a fresh controller per call): by
        default one controller for the tasks ``idx``; a task may make one per task to step
        them on its plant together."""
        return self.run(make(), tasks, idx)

    @abstractmethod
    def score(self, run: Any, task: int) -> dict[str, Any]:
        """The per-run metrics of one run on held-out task ``task`` (JSON-plain)."""

    @abstractmethod
    def summarise(self, records: Sequence[dict[str, Any]]) -> dict[str, Any]:
        """Metrics over runs (with a ``success`` rate and its interval)."""

    @abstractmethod
    def arrays(self, runs: Sequence[Any], tasks: TaskSet, idx: np.ndarray
               ) -> dict[str, np.ndarray]:
        """The arrays of one controller's artefact ``control/<name>.zarr``."""

    def artefact_attrs(self) -> dict[str, Any]:
        """Attributes of every controller artefact beyond the provenance."""
        return {"dt": self.dt}

    def metrics_extra(self) -> dict[str, Any]:
        """Top-level facts of ``control_metrics.json`` beyond the shared ones."""
        return {}

    def open_loop(self, model: Any, x: np.ndarray, u: np.ndarray, t: np.ndarray
                  ) -> dict[str, Any]:
        """The model's open-loop error on validation runs ``x`` (n, n_steps, n_state) under
        their inputs ``u`` over the MPC horizon: RMS of the first state component, m."""
        return open_loop_error(model, x, u, int(self.cfg.horizon))

    # -- the report -------------------------------------------------------------------

    @classmethod
    @abstractmethod
    def section(cls, results: Any, runs: Mapping[str, Mapping[str, np.ndarray]],
                times: Mapping[str, Mapping[str, Any]]) -> list[Item]:
        """The task's report section from its typed ``results``, each controller's artefact
        arrays :attr:`run_keys` (``runs``) and the recorded solve times (``times``, possibly
        empty)."""


    @classmethod
    def contrast(cls, results: Any, runs: Mapping[str, Mapping[str, np.ndarray]],
                 better: str, worse: str, tasks: Sequence[int]) -> list[Item]:
        """Why controller ``better`` (a Koopman MPC on a more accurate model) fails the
        held-out ``tasks`` that controller ``worse`` (on a less accurate one) succeeds on:
        what the report shows under the accuracy-against-control table. By default the
        tasks named; a task draws them (the peg: traces over the geometry)."""
        from koopcli.control.section import Paragraph

        labels = results.labels()
        return [Paragraph(f"{labels[better]} fails {len(tasks)} task(s) that "
                          f"{labels[worse]} succeeds on: {', '.join(map(str, tasks[:12]))}"
                          f"{' ...' if len(tasks) > 12 else ''}.")]


def open_loop_error(model: Any, x: np.ndarray, u: np.ndarray, horizon: int) -> dict[str, Any]:
    """RMS error (m) of the first state component of the model's prediction from each
    trajectory's first state: over steps 1..horizon, at the horizon, and over the whole
    trajectory."""
    err = model.rollout(x[:, 0], x.shape[1] - 1, u)[..., 0] - x[..., 0]
    h = min(horizon, err.shape[1] - 1)
    return {
        "horizon_steps": h,
        "rms_x_to_horizon_m": float(np.sqrt(np.mean(err[:, 1:h + 1] ** 2))),
        "rms_x_at_horizon_m": float(np.sqrt(np.mean(err[:, h] ** 2))),
        "rms_x_to_end_m": float(np.sqrt(np.mean(err[:, 1:] ** 2))),
    }
