"""Chunks of drops and the work of one chunk, in whichever process runs it.

Drop ``i`` is numbered over train then val (``0 .. n_train + n_val - 1``) and draws its
initial state from ``rng_for(seed, "simulate", entry, f"drop{i}")`` and, when the entry
records inputs (``excitation``), its inputs from ``rng_for(seed, "simulate", entry,
f"drop{i}", "input")``. The streams are keyed by the study entry, not the system module,
so two entries of one module (``peg``, ``peg_u``, ``peg_wide``) draw independent drops and
no entry's validation drop is another entry's training drop (issue 21); an entry named
after its module (``peg``, ``block``) keeps the drops it had when streams were keyed by
module. A system integrates each row of ``x0`` on its own, so a chunk of drops gives the
same bytes as the whole batch.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from koopcli.errors import KoopError
from koopcli.io.store import rows_per_chunk, write_region
from koopcli.seeding import rng_for
from koopcli.systems import SimulationConfig, System, get_system
from koopcli.systems.excitation import excitation_inputs

DROPS_PER_CHUNK = 64
"""At most this many drops per zarr chunk (and per task): a chunk of peg drops (2001
samples) is 6 MiB and a second or two of one core, fine-grained enough for a cluster and few
enough files for DVC (a 2240-drop study is 36 chunks per array)."""

SPLITS = ("train", "val")


def chunk_rows(n_steps: int, n_state: int, limit: int = DROPS_PER_CHUNK) -> int:
    """Drops per chunk: at most ``limit`` and at most ``CHUNK_BYTES`` of ``x`` (float64).

    Depends only on the shape of a drop, never on the cluster, so every path writes the
    same chunks.
    """
    return rows_per_chunk((max(1, int(limit)), n_steps, n_state), 8)


@dataclass(frozen=True)
class Chunk:
    """Rows ``start:stop`` of split ``split``, whose row 0 is drop ``offset``."""

    split: str
    start: int
    stop: int
    offset: int

    @property
    def drops(self) -> range:
        """Global drop indices of the chunk (train then val)."""
        return range(self.offset + self.start, self.offset + self.stop)

    def __len__(self) -> int:
        return self.stop - self.start


def plan(n_train: int, n_val: int, rows: int) -> list[Chunk]:
    """Chunks of ``rows`` drops, each starting on a chunk boundary of its split."""
    chunks = []
    for split, n, offset in (("train", n_train, 0), ("val", n_val, n_train)):
        chunks += [Chunk(split, lo, min(n, lo + rows), offset) for lo in range(0, n, rows)]
    return chunks


def initial_states(sim: System, seed: int, entry: str, drops: range) -> np.ndarray:
    """Initial states of study entry ``entry``'s ``drops`` (global indices), one stream per
    entry and drop: (n, n_state)."""
    return np.concatenate([
        sim.sample_initial_states(1, rng_for(seed, "simulate", entry, f"drop{i}"))
        for i in drops
    ])


def drop_inputs(sim: System, seed: int, entry: str, drops: range, t: np.ndarray
                ) -> np.ndarray | None:
    """Excitation inputs of study entry ``entry``'s ``drops`` (n, n_steps - 1, n_input),
    one stream per entry and drop, or ``None`` when the system's config records none."""
    exc = sim.config.excitation
    if exc is None:
        return None
    n_int, dt = int(t.size) - 1, float(t[1] - t[0])
    return np.concatenate([
        excitation_inputs(exc, 1, n_int, dt,
                          rng_for(seed, "simulate", entry, f"drop{i}", "input"))
        for i in drops
    ])


def _simulate(sim: System, x0: np.ndarray, t: np.ndarray,
              progress: Callable[[int], None] | None = None,
              u: np.ndarray | None = None) -> Any:
    if u is None:
        result = sim.simulate(x0, t, progress=progress)
    else:
        result = sim.simulate_with_input(x0, t, u, progress=progress)
    return result, {**result.per_trajectory, **sim.task_windows(result)}


@dataclass(frozen=True)
class Schema:
    """Names and dtypes of the per-drop arrays a system writes (from :func:`probe`)."""

    n_state: int
    per_sample: dict[str, str]
    per_trajectory: dict[str, str]
    n_input: int = 0
    """Inputs recorded per interval as ``u`` (0: none)."""


@dataclass(frozen=True)
class ChunkJob:
    """What any process needs to simulate a chunk (picklable, small): the study entry
    (which keys the drops' streams), its system module and config, the root seed, the
    output grid and the temporary group the chunk is written into."""

    entry: str
    module: str
    config: SimulationConfig
    seed: int
    t: np.ndarray
    group: str = ""

    def system(self) -> System:
        key = (self.module, self.config.model_dump_json())
        sim = _SYSTEMS.get(key)
        if sim is None:
            sim = _SYSTEMS[key] = get_system(self.module)(self.config)
        return sim


_SYSTEMS: dict[tuple[str, str], System] = {}
"""Systems built in this process (a Dask worker runs many chunks of one system)."""


def probe(job: ChunkJob) -> Schema:
    """The per-drop arrays of ``job``'s system, from drop 0 over the first output interval
    (cheap; on a fresh worker it also compiles the system's kernels)."""
    sim = job.system()
    x0 = initial_states(sim, job.seed, job.entry, range(1))
    u = drop_inputs(sim, job.seed, job.entry, range(1), job.t[:2])
    result, per_traj = _simulate(sim, x0, job.t[:2], u=u)
    return Schema(
        n_state=int(result.x.shape[-1]),
        per_sample={k: np.asarray(v).dtype.str for k, v in result.per_sample.items()},
        per_trajectory={k: np.asarray(v).dtype.str for k, v in per_traj.items()},
        n_input=0 if u is None else int(u.shape[-1]),
    )


def run_chunk(job: ChunkJob, chunk: Chunk,
              progress: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
    """Simulate ``chunk``, write its ``x`` and per-sample rows into ``job.group`` and return
    its per-trajectory arrays (small; whoever collects them writes them)."""
    sim = job.system()
    try:
        x0 = initial_states(sim, job.seed, job.entry, chunk.drops)
        u = drop_inputs(sim, job.seed, job.entry, chunk.drops, job.t)
        result, per_traj = _simulate(sim, x0, job.t, progress, u)
    except KoopError as exc:
        raise type(exc)(
            f"{exc} (in drops {chunk.drops.start}-{chunk.drops.stop - 1}, the "
            f"{chunk.split} rows {chunk.start}-{chunk.stop - 1})"
        ) from None
    write_region(job.group, f"{chunk.split}/x", chunk.start, result.x)
    if u is not None:
        write_region(job.group, f"{chunk.split}/u", chunk.start, u)
    for name, values in result.per_sample.items():
        write_region(job.group, f"{chunk.split}/{name}", chunk.start, values)
    return {k: np.asarray(v) for k, v in per_traj.items()}


def estimate_bytes(n_traj: int, n_steps: int, n_state: int,
                   schema: Schema | None = None) -> int:
    """Uncompressed bytes of a trajectory set: ``x`` and ``t``, plus the per-sample and
    per-trajectory arrays when ``schema`` is known."""
    per_sample = per_traj = 0
    if schema is not None:
        per_sample = sum(np.dtype(d).itemsize for d in schema.per_sample.values())
        per_traj = sum(np.dtype(d).itemsize for d in schema.per_trajectory.values())
    return int(n_traj * (n_steps * (n_state * 8 + per_sample) + per_traj) + 2 * n_steps * 8)


def simulate_in_memory(
    sim: System, seed: int, entry: str, n_train: int, n_val: int, t: np.ndarray
) -> dict[str, dict[str, Any]]:
    """The reference path: every drop of study entry ``entry`` in one batch, in memory.
    Per split: ``x``, ``t`` and the per-sample and per-trajectory arrays (what a streamed
    artefact must hold)."""
    x0 = initial_states(sim, seed, entry, range(n_train + n_val))
    u = drop_inputs(sim, seed, entry, range(n_train + n_val), t)
    result, per_traj = _simulate(sim, x0, t, u=u)
    out = {}
    for split, rows in (("train", slice(0, n_train)), ("val", slice(n_train, None))):
        out[split] = {
            "t": result.t, "x": result.x[rows],
            **({} if u is None else {"u": u[rows]}),
            **{k: v[rows] for k, v in result.per_sample.items()},
            **{k: v[rows] for k, v in per_traj.items()},
        }
    return out
