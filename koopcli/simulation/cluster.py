"""Chunks of drops as tasks on a ``dask.distributed`` cluster (imported only on this path).

``--scheduler ADDRESS`` joins an existing cluster; ``--workers N`` starts a ``LocalCluster``
of N single-threaded worker processes on this machine. Each task simulates one chunk and
writes its rows into the artefact's temporary group itself (``write_region``), so the
client holds only the small per-trajectory arrays; the group must therefore lie on a path
every worker sees (a shared filesystem), which is checked before any task runs. The job a
task gets names the study entry, so a worker draws the same per-entry, per-drop streams as
the in-process path.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from koopcli.errors import ArtefactError, KoopError
from koopcli.simulation.chunks import Chunk, ChunkJob, Schema, probe, run_chunk

CONNECT_TIMEOUT = "20s"


class DaskRunner:
    """Runs chunk jobs on the workers of ``client``."""

    def __init__(self, client: Any, describe: str) -> None:
        self.client = client
        self.describe = describe

    @property
    def n_workers(self) -> int:
        return len(self.client.nthreads())

    def probe(self, job: ChunkJob) -> Schema:
        """The schema, probed on every worker at once (which also warms each worker's
        kernels in parallel, instead of inside its first task)."""
        schemas = list(self.client.run(probe, job).values())
        if not schemas:
            raise KoopError(f"{self.describe}: the cluster has no workers; start some")
        return schemas[0]

    def check_sees(self, group: str) -> None:
        seen = self.client.run(os.path.isdir, group)
        blind = sorted(w for w, ok in seen.items() if not ok)
        if blind:
            raise ArtefactError(
                f"{group}: {len(blind)} of {len(seen)} Dask workers cannot see it (first: "
                f"{blind[0]}); the artefact store must be a path shared by this machine and "
                "every worker (a network filesystem mounted at the same path)"
            )

    def run(self, job: ChunkJob, chunks: list[Chunk], advance: Any = None
            ) -> Iterator[tuple[Chunk, dict[str, np.ndarray]]]:
        """Submit every chunk; yield ``(chunk, per-trajectory arrays)`` as tasks finish,
        calling ``advance(n_drops)`` for each."""
        from distributed import as_completed

        self.check_sees(job.group)
        [job_future] = self.client.scatter([job], broadcast=True, hash=False)
        run_id = uuid.uuid4().hex[:8]
        futures = {
            self.client.submit(run_chunk, job_future, chunk, pure=False,
                               key=f"simulate-{chunk.split}-{chunk.start}-{run_id}"): chunk
            for chunk in chunks
        }
        try:
            for future, per_traj in as_completed(futures, with_results=True):
                chunk = futures.pop(future)
                if advance is not None:
                    advance(len(chunk))
                yield chunk, per_traj
        finally:
            if futures:
                self.client.cancel(list(futures))


def _connect_error(address: str, exc: BaseException) -> KoopError:
    return KoopError(
        f"--scheduler {address}: cannot reach a Dask scheduler ({type(exc).__name__}: "
        f"{exc}); start one with `dask scheduler` there, or check the address and port"
    )


@contextmanager
def dask_runner(scheduler: str | None, workers: int) -> Iterator[DaskRunner]:
    """A runner on the cluster at ``scheduler``, or on a new ``LocalCluster`` of
    ``workers`` single-threaded processes (closed on exit)."""
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError) as exc:
            raise _connect_error(scheduler, exc) from None
        with client:
            yield DaskRunner(client, f"--scheduler {scheduler}")
        return
    if workers < 1:
        raise KoopError(f"--workers {workers}: give at least 1 worker")
    # One thread per worker process, and numba (the peg's kernels) told so too, or every
    # worker would start a thread per core.
    env = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      dashboard_address=":0", env=env) as cluster, Client(cluster) as client:
        yield DaskRunner(client, f"--workers {workers}")
