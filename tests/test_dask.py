"""Simulation on Dask: chunks as tasks on a 2-worker LocalCluster give the bytes of the
in-process path, through an existing scheduler and through ``workers=N``; a cluster that
cannot see the artefact store, or no scheduler at the address, is one clear error."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from koopcli.errors import ArtefactError, KoopError
from koopcli.io.artefacts import read_trajectories
from koopcli.params import load_params
from koopcli.stages import simulate

from .test_cli import tree_digest
from .test_simulate_stream import block_params, two_entry_params

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
    ) as local:
        yield local


def test_two_worker_cluster_writes_the_local_bytes(cluster, tmp_path: Path) -> None:
    p = load_params(block_params(tmp_path, n_train=14, n_val=5))
    local, remote = tmp_path / "local.zarr", tmp_path / "remote.zarr"
    simulate.run(p, "block", local, drops_per_chunk=3)
    summary = simulate.run(p, "block", remote, scheduler=cluster.scheduler_address,
                           drops_per_chunk=3)
    assert summary["workers"] == 2 and summary["runner"].startswith("--scheduler")
    assert tree_digest(remote) == tree_digest(local)
    # and nothing but the artefact was left beside it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["local.zarr", "params.yaml",
                                                          "remote.zarr"]


def test_workers_draw_the_entrys_streams(cluster, tmp_path: Path) -> None:
    # entry `b` of the block module, with inputs: a worker keys each drop's initial state
    # and inputs by the entry the job names (issue 21), as the in-process path does
    p = load_params(two_entry_params(tmp_path, (5, 5), n_val=2, excitation=True))
    local, remote = tmp_path / "local.zarr", tmp_path / "remote.zarr"
    simulate.run(p, "b", local, drops_per_chunk=2)
    simulate.run(p, "b", remote, scheduler=cluster.scheduler_address, drops_per_chunk=2)
    assert tree_digest(remote) == tree_digest(local)
    other = tmp_path / "a.zarr"
    simulate.run(p, "a", other, scheduler=cluster.scheduler_address, drops_per_chunk=2)
    a, b = read_trajectories(other, "a"), read_trajectories(local, "b")
    assert not np.isin(a.train.x[:, 0], b.train.x[:, 0]).any()
    assert not np.array_equal(a.val.u, b.val.u)


@pytest.mark.slow
def test_workers_starts_a_local_cluster(tmp_path: Path) -> None:
    p = load_params(block_params(tmp_path, n_train=6, n_val=2))
    local, remote = tmp_path / "local.zarr", tmp_path / "remote.zarr"
    simulate.run(p, "block", local)
    summary = simulate.run(p, "block", remote, workers=2)
    assert summary["runner"] == "--workers 2" and summary["workers"] == 2
    assert tree_digest(remote) == tree_digest(local)


def test_workers_that_cannot_see_the_store_are_refused(cluster, tmp_path: Path) -> None:
    from koopcli.simulation.cluster import DaskRunner

    with distributed.Client(cluster) as client:
        with pytest.raises(ArtefactError, match="shared by this machine and every worker"):
            DaskRunner(client, "test").check_sees(str(tmp_path / "not-there"))


def test_no_scheduler_at_the_address_is_one_error(tmp_path: Path, monkeypatch) -> None:
    from koopcli.simulation import cluster as c

    monkeypatch.setattr(c, "CONNECT_TIMEOUT", "1s")
    p = load_params(block_params(tmp_path, n_train=2, n_val=1))
    with pytest.raises(KoopError, match="cannot reach a Dask scheduler"):
        simulate.run(p, "block", tmp_path / "t.zarr", scheduler="tcp://127.0.0.1:9")
    assert not (tmp_path / "t.zarr").exists()
