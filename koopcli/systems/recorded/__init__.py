"""Recorded trajectories as a study entry: your own system, from files.

``systems: {<entry>: recorded}`` and ``simulate.<entry>`` (:class:`RecordedConfig`) name a
source (a CSV folder, an NPZ, zarr or HDF5 file), its state and input columns and units,
the pose and the train/validation split. ``koop simulate --system <entry>`` is then the
import step (the stage ``koopcli.stages.record_import``): it writes the same trajectory set a
simulated entry has, so every later stage runs unchanged. This package holds the pure readers
only (no artefact I/O, no params). Each trajectory is one task window from its
first to its last sample.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from koopcli.systems.base import ProgressCallback, ReportedState, SimulationResult, System
from koopcli.systems.recorded.config import RecordedConfig, source_digest
from koopcli.systems.recorded.sources import RecordedDataError, open_source


class Recorded(System):
    """Trajectories imported from files (CSV folder, NPZ, zarr, HDF5), not simulated."""

    name: ClassVar[str] = "recorded"
    state_names: ClassVar[tuple[str, ...]] = ()
    state_units: ClassVar[tuple[str, ...]] = ()
    Config: ClassVar[type[RecordedConfig]] = RecordedConfig  # type: ignore[assignment]

    def __init__(self, config: RecordedConfig) -> None:  # type: ignore[override]
        self.config = config  # type: ignore[assignment]
        # the names are the params', per instance (the class knows none)
        self.state_names = tuple(config.states)  # type: ignore[misc]
        self.state_units = tuple(config.units)  # type: ignore[misc]
        self.input_names = tuple(config.inputs)  # type: ignore[misc]
        self.input_units = tuple(config.input_units)  # type: ignore[misc]

    def reported_pose(self) -> tuple[ReportedState, ...]:
        """The ``pose`` states (every state when it is empty), each in its own unit."""
        names = self.config.pose or self.config.states
        return tuple(ReportedState(self.config.states.index(n),
                                   self.config.units[self.config.states.index(n)], 1.0)
                     for n in names)

    def attrs(self) -> dict[str, Any]:
        return {"pose": list(self.config.pose or self.config.states)}

    def sample_initial_states(self, n: int, rng: np.random.Generator) -> np.ndarray:
        raise NotImplementedError("recorded trajectories are imported, not drawn; "
                                  "`koop simulate` imports them")

    def simulate(self, x0: np.ndarray, t: np.ndarray,
                 progress: ProgressCallback | None = None) -> SimulationResult:
        raise NotImplementedError("recorded trajectories are imported, not simulated; "
                                  "`koop simulate` imports them")


__all__ = ["Recorded", "RecordedConfig", "RecordedDataError", "open_source", "source_digest"]
