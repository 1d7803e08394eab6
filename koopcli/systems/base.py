"""The interface every dynamical system implements.

A system module defines a pydantic ``Config`` (physics, initial-condition box and
sampling, validated once at the edge) and a ``System`` subclass holding only the
math: initial-condition sampling and batch simulation on a fixed output grid.
Systems never import typer, zarr or ``koopcli.params``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_serializer, model_validator

from koopcli.systems.excitation import ExcitationConfig

ProgressCallback = Callable[[int], None]
"""Called with the number of trajectories just finished."""


@dataclass(frozen=True)
class ReportedState:
    """A state shown in physical units in the report: index, display unit and scale."""

    index: int
    unit: str
    scale: float
    """Multiplies the SI value into the display unit (1e3 for m -> mm)."""


class SimulationConfig(BaseModel):
    """Sampling settings shared by every system (``simulate.<system>`` in params.yaml)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    n_train: int = Field(200, gt=0, description="training trajectories")
    n_val: int = Field(50, gt=0, description="held-out validation trajectories")
    duration: float = Field(3.0, gt=0, description="length of each trajectory, s")
    dt: float = Field(0.01, gt=0, description="output sample interval, s")
    rtol: float = Field(1e-8, gt=0, lt=1, description="integrator relative tolerance")
    atol: float = Field(1e-10, gt=0, description="integrator absolute tolerance")
    excitation: ExcitationConfig | None = Field(
        None,
        description="random piecewise-constant inputs recorded as u with the trajectories "
        "(systems that take an input); null: the autonomous system",
    )

    @model_serializer(mode="wrap")
    def _autonomous_as_before(self, handler: Any) -> dict[str, Any]:
        # an entry without inputs dumps (and fingerprints) exactly as before they existed
        out = handler(self)
        if out.get("excitation", 0) is None:
            out.pop("excitation")
        return out

    @model_validator(mode="after")
    def _dt_fits_duration(self) -> SimulationConfig:
        if self.dt > self.duration:
            raise ValueError(f"dt={self.dt} s is longer than duration={self.duration} s")
        return self

    @property
    def n_steps(self) -> int:
        """Samples per trajectory, the initial state included."""
        return int(round(self.duration / self.dt)) + 1

    def time_grid(self) -> np.ndarray:
        """Output times, s, shape (n_steps,)."""
        return np.arange(self.n_steps, dtype=np.float64) * self.dt


@dataclass(frozen=True)
class SimulationResult:
    """Trajectories on a fixed grid.

    ``x`` has shape (n_traj, n_steps, n_state). ``per_sample`` arrays have shape
    (n_traj, n_steps); ``per_trajectory`` arrays have shape (n_traj,).
    """

    t: np.ndarray
    x: np.ndarray
    per_sample: dict[str, np.ndarray] = field(default_factory=dict)
    per_trajectory: dict[str, np.ndarray] = field(default_factory=dict)


class System(ABC):
    """A dynamical system: sample initial states, simulate them on a grid."""

    name: ClassVar[str]
    state_names: ClassVar[tuple[str, ...]]
    state_units: ClassVar[tuple[str, ...]]
    Config: ClassVar[type[SimulationConfig]]

    input_names: ClassVar[tuple[str, ...]] = ()
    """Inputs the system takes (empty: autonomous only)."""
    input_units: ClassVar[tuple[str, ...]] = ()

    def __init__(self, config: SimulationConfig) -> None:
        self.config = config
        exc = config.excitation
        if exc is not None and len(exc.u_max) != len(self.input_names):
            takes = ", ".join(self.input_names) or "no input"
            raise ValueError(
                f"excitation.u_max has {len(exc.u_max)} bound(s) but the {self.name} system "
                f"takes {takes}"
            )

    @property
    def n_state(self) -> int:
        return len(self.state_names)

    @property
    def n_input(self) -> int:
        return len(self.input_names)

    def simulate_with_input(
        self,
        x0: np.ndarray,
        t: np.ndarray,
        u: np.ndarray,
        progress: ProgressCallback | None = None,
    ) -> SimulationResult:
        """Integrate each row of ``x0`` (n_traj, n_state) under the zero-order-hold inputs
        ``u`` (n_traj, n_steps - 1, n_input), ``u[i, j]`` acting on ``[t_j, t_{j+1})``; an
        all-zero ``u`` gives :meth:`simulate`'s bytes."""
        raise NotImplementedError(f"the {self.name} system takes no input")

    @abstractmethod
    def sample_initial_states(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Draw ``n`` initial states, shape (n, n_state), in state units."""

    @abstractmethod
    def simulate(
        self,
        x0: np.ndarray,
        t: np.ndarray,
        progress: ProgressCallback | None = None,
    ) -> SimulationResult:
        """Integrate each row of ``x0`` (n_traj, n_state) and sample it at ``t`` (s)."""

    pose: ClassVar[tuple[ReportedState, ...]] = ()
    """The states whose error the study reports in physical units (the pose of a body)."""

    def reported_pose(self) -> tuple[ReportedState, ...]:
        """``pose``, or every state in its SI unit when the system names none."""
        return self.pose or tuple(
            ReportedState(j, unit, 1.0) for j, unit in enumerate(self.state_units)
        )

    also_reported: ClassVar[tuple[ReportedState, ...]] = ()
    """States whose error the report also gives in physical units, beside the pose's (not
    part of the headline normalised error): the block's velocity."""

    def reported_states(self) -> tuple[ReportedState, ...]:
        """The states given in physical units: :meth:`reported_pose`, then
        :attr:`also_reported`."""
        return (*self.reported_pose(), *self.also_reported)

    def attrs(self) -> dict[str, Any]:
        """Extra JSON-plain attributes stored with the trajectories (geometry etc.)."""
        return {}

    def task_windows(self, result: SimulationResult) -> dict[str, np.ndarray]:
        """Per-trajectory windows of the study's task, sample indices (n_traj,) int64.

        ``task_end``: last sample models train on; ``eval_end``: last sample the headline
        error is scored on; ``left_domain``: bool, the trajectory left the study's domain
        (its window ends where it did). Default: the whole trajectory.
        """
        n_traj, n_steps = result.x.shape[:2]
        end = np.full(n_traj, n_steps - 1, dtype=np.int64)
        return {"task_end": end, "eval_end": end.copy(), "left_domain": np.zeros(n_traj, bool)}

    def focus_mask(self, x: np.ndarray, per_sample: dict[str, np.ndarray]) -> np.ndarray:
        """(n_traj, n_steps) bool: samples where the dynamics switch (contact placement)."""
        return np.zeros(x.shape[:2], dtype=bool)

    def phase_masks(
        self, x: np.ndarray, per_sample: dict[str, np.ndarray]
    ) -> dict[str, np.ndarray]:
        """Named boolean masks (n_traj, n_steps) splitting the samples of true states
        ``x`` (n_traj, n_steps, n_state) into phases for error break-downs."""
        return {}

    def outcome_metrics(
        self,
        x_pred: np.ndarray,
        x_true: np.ndarray,
        per_trajectory: dict[str, np.ndarray],
        dt: float,
    ) -> dict[str, Any]:
        """System-specific task metrics of predicted vs true trajectories (JSON-plain).

        ``x_pred`` (n_members, n_traj, n_steps, n_state): every member's predictions
        (one per training seed); ``x_true`` (n_traj, n_steps, n_state);
        ``per_trajectory`` holds ``task_end`` (n_traj,); ``dt`` is the sample interval,
        s. Default: ``{}``, a system without task outcomes.
        """
        return {}
