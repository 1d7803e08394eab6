"""Stage ``simulate``: draw initial states, integrate, mark the task windows, split
train/val by trajectory, streaming chunks of drops into the artefact as they finish.

Drop ``i`` (train then val) of entry ``e`` has its own random stream, keyed by ``e`` and
``i`` (not by the system module: ``peg_u`` and ``peg`` share no drop), and chunks line up
with the zarr chunks, so the artefact is byte-identical whether the chunks run in this process
(``scheduler=None, workers=0``), on a ``LocalCluster`` (``workers=N``) or on an existing
Dask cluster (``scheduler=ADDRESS``); see ``docs/scale.md``.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from koopcli.errors import ArtefactError
from koopcli.io.artefacts import trajectory_attrs, write_timing
from koopcli.io.store import open_writer
from koopcli.params import Params, dump
from koopcli.progress import progress_bar
from koopcli.simulation import (
    DROPS_PER_CHUNK,
    ChunkJob,
    chunk_rows,
    estimate_bytes,
    plan,
    probe,
    run_chunk,
)
from koopcli.stages.contract import takes_params
from koopcli.stages.freshness import simulation_fingerprint
from koopcli.systems import RECORDED, get_system

PARAMS_KEYS = ("seed", "systems.{entry}", "simulate.{entry}")
"""The params keys ``run`` reads (``koopcli.stages.contract``): an entry's physics and
sampling, under the root seed."""


class InProcess:
    """Runs the chunks one after another in this process (the system's own threads)."""

    describe = "in-process"
    n_workers = 0

    def probe(self, job: ChunkJob) -> Any:
        return probe(job)

    def run(self, job: ChunkJob, chunks: list[Any], advance: Any = None
            ) -> Iterator[tuple[Any, dict[str, np.ndarray]]]:
        """Yield ``(chunk, per-trajectory arrays)``; ``advance(n)`` per batch of drops."""
        for chunk in chunks:
            yield chunk, run_chunk(job, chunk, progress=advance)


@contextmanager
def _runner(scheduler: str | None, workers: int) -> Iterator[Any]:
    if not scheduler and workers <= 0:
        yield InProcess()
        return
    from koopcli.simulation.cluster import dask_runner  # dask only on this path

    with dask_runner(scheduler, workers) as runner:
        yield runner


def _existing_folder(path: Path) -> Path:
    folder = path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return folder


def check_disk(out: Path, nbytes: int) -> None:
    """Refuse, before simulating, a trajectory set that will not fit beside ``out``."""
    folder = _existing_folder(Path(out).absolute())
    free = shutil.disk_usage(folder).free
    if nbytes > free:
        raise ArtefactError(
            f"{out}: the trajectories need about {nbytes / 2**30:.2f} GiB (uncompressed), "
            f"but {folder} has {free / 2**30:.2f} GiB free; free disk space, choose another "
            "--out/--data-dir, or lower n_train/n_val"
        )


@takes_params(PARAMS_KEYS)
def run(
    params: Params,
    entry: str,
    out: Path,
    timing: Path | None = None,
    scheduler: str | None = None,
    workers: int = 0,
    *,
    drops_per_chunk: int | None = None,
) -> dict[str, Any]:
    """Simulate ``n_train + n_val`` trajectories of study entry ``entry`` into ``out``.

    ``scheduler``: address of a Dask scheduler whose workers run the chunks; ``workers``:
    else, start a ``LocalCluster`` of that many processes; neither: in this process.
    ``drops_per_chunk`` caps the drops per zarr chunk (default ``DROPS_PER_CHUNK``);
    the arrays do not depend on it, only their chunk files do.
    """
    config = params.simulation(entry)
    module = params.module(entry)
    if module in RECORDED:  # recorded trajectories are imported, not simulated
        from koopcli.stages.record_import import run as import_recorded

        return import_recorded(params, entry, out, timing)
    sim = get_system(module)(config)
    t = config.time_grid()
    n_train, n_val = config.n_train, config.n_val
    n_traj, n_steps, n_state = n_train + n_val, int(t.size), sim.n_state
    # x dominates; refuse what cannot fit before starting a cluster or compiling anything
    n_input = sim.n_input if config.excitation is not None else 0
    check_disk(out, estimate_bytes(n_traj, n_steps, n_state + n_input))
    rows = chunk_rows(n_steps, n_state, drops_per_chunk or DROPS_PER_CHUNK)
    chunks = plan(n_train, n_val, rows)
    job = ChunkJob(entry=entry, module=module, config=config, seed=params.seed, t=t)
    started = time.perf_counter()
    with _runner(scheduler, workers) as runner:
        schema = runner.probe(job)
        check_disk(out, estimate_bytes(n_traj, n_steps, n_state, schema))
        sizes = {"train": n_train, "val": n_val}
        per_traj = {
            split: {k: np.empty(n, dtype=d) for k, d in schema.per_trajectory.items()}
            for split, n in sizes.items()
        }
        with open_writer(out, "trajectories") as writer:
            for split, n in sizes.items():
                writer.put(f"{split}/t", t)
                writer.create(f"{split}/x", (n, n_steps, n_state), np.float64, chunk_rows=rows)
                if schema.n_input:
                    writer.create(f"{split}/u", (n, n_steps - 1, schema.n_input), np.float64,
                                  chunk_rows=rows)
                for name, dtype in schema.per_sample.items():
                    writer.create(f"{split}/{name}", (n, n_steps), dtype, finite=False,
                                  chunk_rows=rows)
            # absolute: remote workers resolve a relative path in their own folder
            job = ChunkJob(entry=entry, module=module, config=config, seed=params.seed, t=t,
                           group=str(writer.tmp.absolute()))
            with progress_bar(f"simulate {entry}", total=n_traj) as advance:
                for chunk, arrays in runner.run(job, chunks, advance):
                    for name, values in arrays.items():
                        per_traj[chunk.split][name][chunk.start:chunk.stop] = values
            for split in sizes:
                for name, values in per_traj[split].items():
                    writer.put(f"{split}/{name}", values, finite=False)
            writer.attrs.update(trajectory_attrs(
                {
                    "system": module,
                    "entry": entry,
                    "state_names": list(sim.state_names),
                    "state_units": list(sim.state_units),
                    "dt": float(config.dt),
                    "params": dump(config),
                    "seed": params.seed,
                    "system_attrs": sim.attrs(),
                    **({"input_names": list(sim.input_names),
                        "input_units": list(sim.input_units)} if schema.n_input else {}),
                    "fingerprint": simulation_fingerprint(params, entry),
                },
                per_sample=schema.per_sample, per_trajectory=schema.per_trajectory,
            ))
        seconds = time.perf_counter() - started
        describe, n_workers = runner.describe, runner.n_workers
    left = int(sum(per_traj[s]["left_domain"].sum() for s in sizes
                   if "left_domain" in per_traj[s]))
    if timing is not None:
        write_timing(timing, {"stage": f"simulate@{entry}", "simulate_seconds": seconds,
                              "trajectories_per_second": n_traj / max(seconds, 1e-9),
                              "runner": describe, "workers": n_workers,
                              "drops_per_chunk": rows, "chunks": len(chunks)})
    return {"n_train": n_train, "n_val": n_val, "n_steps": n_steps, "left_domain": left,
            "runner": describe, "workers": n_workers, "seconds": seconds}
