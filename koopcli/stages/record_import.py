"""``koop simulate`` for a recorded entry: import its trajectories into the study's artefact.

The stage ``simulate`` hands a recorded entry here (``koopcli.stages.simulate``); the pure
readers it uses (the sources, the config, the cleaning of one trajectory) live with the
system in ``koopcli.systems.recorded``. The code digest of an entry's ``simulate`` stage
follows the imports, so a change here reruns the recorded entries.

The trajectory set is the one a simulated entry writes (``t`` on a uniform grid from 0,
``x``, ``u`` when the params name inputs, the task windows: each whole trajectory), so
every later stage runs on it unchanged. Trajectories are read, checked and written a chunk
at a time (``rows_per_chunk``), so memory is of one chunk whatever the size of the set.
Trajectory ``i`` (in file order; a CSV folder sorted by file name) goes to validation when
``i % val_every == val_every - 1``. Its recorded start time is kept as ``t0`` (s).

The artefact records the source's content digest, never its path (``RecordedConfig``): a
renamed source with the same bytes gives the same bytes here. Any bad trajectory stops the
import with one error naming the file and row (nothing is written or replaced).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from koopcli.io.artefacts import trajectory_attrs, write_timing
from koopcli.io.store import PackedStore, open_writer
from koopcli.params import Params, dump
from koopcli.progress import progress_bar
from koopcli.simulation import chunk_rows
from koopcli.stages.contract import takes_params
from koopcli.stages.freshness import simulation_fingerprint
from koopcli.systems.base import SimulationResult
from koopcli.systems.recorded import Recorded, RecordedDataError, open_source, source_digest
from koopcli.systems.recorded.config import RecordedConfig
from koopcli.systems.recorded.sources import clean

PARAMS_KEYS = ("seed", "systems.{entry}", "simulate.{entry}")
"""The params keys ``run`` reads (``koopcli.stages.contract``): those of the ``simulate``
stage that hands a recorded entry here."""

SPLITS = ("train", "val")


def split_of(i: int, val_every: int) -> str:
    """The split of trajectory ``i``: every ``val_every``-th is validation."""
    return "val" if i % val_every == val_every - 1 else "train"


def check_pin(config: RecordedConfig, entry: str) -> str:
    """The source's digest, refused when ``source_sha256`` pins another."""
    digest = source_digest(str(config.path), config.source_format())
    if config.source_sha256 is not None and config.source_sha256 != digest:
        raise RecordedDataError(
            f"{config.path}: its bytes have digest {digest}, but simulate.{entry}.source_sha256 "
            f"pins {config.source_sha256}; update the pin if the new data are meant")
    return digest


class _Split:
    """Rows of one split buffered up to a chunk, then written where they belong."""

    def __init__(self, writer: Any, name: str, rows: int, with_inputs: bool) -> None:
        self.writer, self.name, self.rows, self.with_inputs = writer, name, rows, with_inputs
        self.start = 0
        self.x: list[np.ndarray] = []
        self.u: list[np.ndarray] = []
        self.t0: list[float] = []
        self.windows: dict[str, list[np.ndarray]] = {}

    def add(self, x: np.ndarray, u: np.ndarray | None, t0: float, sim: Recorded) -> None:
        self.x.append(x)
        if u is not None:
            self.u.append(u)
        self.t0.append(t0)
        if len(self.x) == self.rows:
            self.flush(sim)

    def flush(self, sim: Recorded) -> None:
        if not self.x:
            return
        block = np.stack(self.x)
        self.writer.write(f"{self.name}/x", self.start, block)
        if self.with_inputs:
            self.writer.write(f"{self.name}/u", self.start, np.stack(self.u))
        t = np.arange(block.shape[1], dtype=np.float64)
        for key, value in sim.task_windows(SimulationResult(t, block)).items():
            self.windows.setdefault(key, []).append(np.asarray(value))
        self.start += block.shape[0]
        self.x, self.u = [], []

    def per_trajectory(self) -> dict[str, np.ndarray]:
        out = {k: np.concatenate(v) for k, v in self.windows.items()}
        out["t0"] = np.asarray(self.t0, dtype=np.float64)
        return out


@takes_params(PARAMS_KEYS)
def run(params: Params, entry: str, out: Path, timing: Path | None = None) -> dict[str, Any]:
    """Import the recorded trajectories of study entry ``entry`` into ``out``."""
    config: RecordedConfig = params.simulation(entry)
    sim = Recorded(config)
    started = time.perf_counter()
    try:
        source = open_source(config, PackedStore)
        digest = check_pin(config, entry)
        n_traj = source.n_traj
        sizes = {s: sum(split_of(i, config.val_every) == s for i in range(n_traj))
                 for s in SPLITS}
        if min(sizes.values()) == 0:
            raise RecordedDataError(
                f"{config.path}: {n_traj} trajectories leave no validation (or training) "
                f"trajectory with val_every={config.val_every}; record more or lower "
                f"simulate.{entry}.val_every")
        stream = source.trajectories()
        first = next(stream)
        grid, x, u = clean(first, config, None)
        n_state, n_input = len(config.states), len(config.inputs)
        rows = chunk_rows(grid.n_steps, n_state, config.rows_per_chunk)
        with open_writer(out, "trajectories") as writer:
            splits = {}
            for name, n in sizes.items():
                writer.put(f"{name}/t", np.arange(grid.n_steps, dtype=np.float64) * grid.dt)
                writer.create(f"{name}/x", (n, grid.n_steps, n_state), np.float64,
                              chunk_rows=rows)
                if n_input:
                    writer.create(f"{name}/u", (n, grid.n_steps - 1, n_input), np.float64,
                                  chunk_rows=rows)
                splits[name] = _Split(writer, name, rows, bool(n_input))
            with progress_bar(f"import {entry}", total=n_traj) as advance:
                splits[split_of(0, config.val_every)].add(x, u, float(first.t[0]), sim)
                advance(1)
                for i, raw in enumerate(stream, start=1):
                    _, x, u = clean(raw, config, grid)
                    splits[split_of(i, config.val_every)].add(x, u, float(raw.t[0]), sim)
                    advance(1)
            per_traj = {}
            for name, split in splits.items():
                split.flush(sim)
                per_traj[name] = split.per_trajectory()
                writer.put_tree(per_traj[name], prefix=f"{name}/", finite=False)
            writer.attrs.update(trajectory_attrs(
                {
                    "system": params.module(entry),
                    "entry": entry,
                    "state_names": list(sim.state_names),
                    "state_units": list(sim.state_units),
                    "dt": float(grid.dt),
                    "params": dump(config),
                    "seed": params.seed,
                    "system_attrs": {**sim.attrs(), "source_sha256": digest,
                                     "source_format": config.source_format()},
                    **({"input_names": list(sim.input_names),
                        "input_units": list(sim.input_units)} if n_input else {}),
                    "fingerprint": simulation_fingerprint(params, entry),
                },
                per_sample={}, per_trajectory=per_traj["train"],
            ))
    except StopIteration:
        raise RecordedDataError(f"{config.path}: holds no trajectory") from None
    seconds = time.perf_counter() - started
    if timing is not None:
        write_timing(timing, {"stage": f"simulate@{entry}", "import_seconds": seconds,
                              "trajectories_per_second": n_traj / max(seconds, 1e-9),
                              "runner": "import", "drops_per_chunk": rows})
    return {"n_train": sizes["train"], "n_val": sizes["val"], "n_steps": grid.n_steps,
            "left_domain": 0, "runner": f"imported from {config.path}, {digest}",
            "workers": 0, "seconds": seconds, "digest": digest, "dt": grid.dt}
