"""Simulation in chunks of drops: per-drop seeds, the chunk plan, and the task one chunk runs.

A trajectory set is simulated as chunks of drops that line up with the zarr chunks of its
arrays, so each chunk is written as soon as it finishes (memory of one chunk, whatever
``n_train``) and chunks can run anywhere: in this process (:mod:`.chunks`) or as tasks on a
``dask.distributed`` cluster (:mod:`.cluster`, imported only on that path). Drop ``i``
(over train then val) of a study entry draws its initial state from its own stream, keyed
by the entry and ``i``, so the bytes do not depend on the chunking or on the cluster, and
two entries of one system module never share a drop.
"""

from koopcli.simulation.chunks import (
    DROPS_PER_CHUNK,
    Chunk,
    ChunkJob,
    Schema,
    chunk_rows,
    estimate_bytes,
    initial_states,
    plan,
    probe,
    run_chunk,
    simulate_in_memory,
)

__all__ = [
    "DROPS_PER_CHUNK",
    "Chunk",
    "ChunkJob",
    "Schema",
    "chunk_rows",
    "estimate_bytes",
    "initial_states",
    "plan",
    "probe",
    "run_chunk",
    "simulate_in_memory",
]
