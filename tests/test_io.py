"""Atomic zarr artefacts and the errors that come back from bad ones."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import zarr

from koopcli.errors import ArtefactError
from koopcli.io import store
from koopcli.io.artefacts import Split, read_trajectories, write_trajectories


def write_small(path: Path, value: float = 1.0) -> None:
    t = np.arange(5) * 0.1
    split = Split(t=t, x=np.full((2, 5, 2), value))
    attrs = {
        "system": "block",
        "state_names": ["x", "xdot"],
        "state_units": ["m", "m/s"],
        "dt": 0.1,
        "params": {},
        "fingerprint": "abc",
    }
    write_trajectories(path, split, split, attrs)


def test_round_trip_and_attributes(tmp_path: Path) -> None:
    path = tmp_path / "trajectories.zarr"
    write_small(path, 2.5)
    data = read_trajectories(path, "block")
    assert data.train.x.shape == (2, 5, 2) and np.all(data.val.x == 2.5)
    assert data.attrs["schema_version"] == store.SCHEMA_VERSION
    assert data.attrs["koopcli_version"]
    json.dumps(data.attrs)  # plain JSON


def test_failed_write_leaves_previous_artefact(tmp_path: Path) -> None:
    path = tmp_path / "trajectories.zarr"
    write_small(path, 1.0)
    with pytest.raises(TypeError):
        store.write_group(path, "trajectories", {"x": np.zeros(3)}, {"bad": np.int64(1)})

    class Boom(Exception):
        pass

    def explode(*args, **kwargs):
        raise Boom

    original = store._write_tree
    store._write_tree = explode
    try:
        with pytest.raises(Boom):
            write_small(path, 9.0)
    finally:
        store._write_tree = original
    assert np.all(read_trajectories(path, "block").train.x == 1.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["trajectories.zarr"]


def test_overwrite_replaces_a_non_empty_directory(tmp_path: Path) -> None:
    path = tmp_path / "trajectories.zarr"
    write_small(path, 1.0)
    write_small(path, 3.0)
    assert np.all(read_trajectories(path, "block").train.x == 3.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["trajectories.zarr"]


def test_missing_artefact_names_path_and_stage(tmp_path: Path) -> None:
    with pytest.raises(ArtefactError) as info:
        read_trajectories(tmp_path / "nope.zarr", "block")
    assert "nope.zarr: not found; run `koop simulate --system block` first" in str(info.value)


def test_wrong_kind_schema_and_shape_are_reported(tmp_path: Path) -> None:
    path = tmp_path / "trajectories.zarr"
    write_small(path)
    group = zarr.open_group(str(path), mode="r+")
    group.attrs["schema_version"] = 99
    with pytest.raises(ArtefactError, match="schema_version 99"):
        read_trajectories(path, "block")
    group.attrs["schema_version"] = store.SCHEMA_VERSION
    group.attrs["kind"] = "rbf"
    with pytest.raises(ArtefactError, match="is a 'rbf' artefact"):
        read_trajectories(path, "block")
    group.attrs["kind"] = "trajectories"
    with pytest.raises(ArtefactError, match="not 'peg'"):
        read_trajectories(path, "peg")
    del group["val/x"]
    with pytest.raises(ArtefactError, match="has no array 'val/x'"):
        read_trajectories(path, "block")


def test_garbage_directory_is_not_a_zarr_group(tmp_path: Path) -> None:
    path = tmp_path / "trajectories.zarr"
    path.mkdir()
    (path / "zarr.json").write_text("{not json")
    with pytest.raises(ArtefactError, match="trajectories.zarr"):
        read_trajectories(path, "block")


def test_chunks_stay_few_for_big_arrays() -> None:
    big = np.zeros((1000, 4001, 6))
    chunks = store._chunks(big)
    n_chunks = np.prod([-(-s // c) for s, c in zip(big.shape, chunks, strict=True)])
    assert n_chunks <= 8
