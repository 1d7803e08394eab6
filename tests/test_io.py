"""Atomic zarr artefacts and the errors that come back from bad ones."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import zarr

from koopcli.errors import ArtefactError
from koopcli.io import artefacts as a
from koopcli.io import store
from koopcli.io.artefacts import Split, read_trajectories, write_trajectories
from koopcli.models import LinearKoopman
from koopcli.observables import state_lift
from koopcli.observables.rbf import RbfLift
from koopcli.observables.scaling import StateScaling

from .conftest import as_folder


def write_small(path: Path, value: float = 1.0) -> None:
    t = np.arange(5) * 0.1
    split = Split(t=t, x=np.full((2, 5, 2), value))
    attrs = {
        "system": "block",
        "entry": "block",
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

    original = store.GroupWriter.put_tree
    store.GroupWriter.put_tree = explode
    try:
        with pytest.raises(Boom):
            write_small(path, 9.0)
    finally:
        store.GroupWriter.put_tree = original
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
    # a group folder (what koop wrote before artefacts were packed) is read with the same
    # checks; changed in place here between reads
    path = tmp_path / "trajectories.zarr"
    write_small(path)
    group = zarr.open_group(str(as_folder(path)), mode="r+")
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
    rows = store.rows_per_chunk((1000, 4001, 6), 8)
    assert -(-1000 // rows) <= 8


def test_default_paths() -> None:
    d = Path("data")
    assert a.trajectories_path(d, "peg_wide") == d / "peg_wide" / "trajectories.zarr"
    assert a.rbf_path(d, "peg", "combined") == d / "peg" / "rbf" / "combined.zarr"
    assert a.model_path(d, "peg", "dkn") == d / "peg" / "models" / "dkn.zarr"
    assert a.eval_path(d, "block") == d / "block" / "eval.zarr"
    assert a.metrics_path(d, "block") == d / "block" / "metrics.json"
    assert a.plots_path(d, "block", "rbf") == d / "block" / "curves" / "rbf.csv"
    assert a.history_path(d, "block", "dkn") == d / "block" / "plots" / "dkn_train.csv"
    assert a.timing_path(d, "block", "evaluate") == d / "block" / "timing" / "evaluate.json"


def test_per_sample_and_per_trajectory_arrays_round_trip(tmp_path: Path) -> None:
    t = np.arange(6) * 0.1
    x = np.random.default_rng(0).normal(size=(3, 6, 2))
    split = Split(
        t=t,
        x=x,
        per_sample={"contact": np.zeros((3, 6), np.int8)},
        per_trajectory={"task_end": np.array([5, 3, 1]), "left_domain": np.array([0, 1, 0], bool)},
    )
    attrs = {
        "system": "block",
        "entry": "other",
        "state_names": ["x", "xdot"],
        "state_units": ["m", "m/s"],
        "dt": 0.1,
        "params": {},
        "fingerprint": "f",
    }
    path = tmp_path / "t.zarr"
    write_trajectories(path, split, split, attrs)
    data = read_trajectories(path, "other")
    assert data.params_fingerprint == "f" and data.fingerprint != "f"  # content-based
    np.testing.assert_array_equal(data.train.x, x)
    assert data.val.per_sample["contact"].dtype == np.int8
    np.testing.assert_array_equal(data.val.per_trajectory["task_end"], [5, 3, 1])
    assert data.val.per_trajectory["left_domain"].dtype == bool
    np.testing.assert_array_equal(data.train.length(), [6, 4, 2])
    with pytest.raises(ArtefactError, match="holds study entry 'other', not 'block'"):
        read_trajectories(path, "block")


def test_strided_split_divides_the_sample_indices() -> None:
    x = np.arange(2 * 11, dtype=float).reshape(2, 11, 1)
    split = Split(
        t=np.arange(11) * 0.1,
        x=x,
        per_sample={"contact": np.arange(22).reshape(2, 11)},
        per_trajectory={
            "task_end": np.array([10, 7]),
            "first_two_point": np.array([-1, 6]),
            "eval_end": np.array([10, 6]),
            "inserted": np.array([3, 4]),
        },
    )
    s = split.strided(5)
    np.testing.assert_array_equal(s.t, [0.0, 0.5, 1.0])
    np.testing.assert_array_equal(s.x[1, :, 0], [11, 16, 21])
    np.testing.assert_array_equal(s.per_sample["contact"][0], [0, 5, 10])
    # sample k of the strided grid is sample 5 k: indices floor-divide, -1 stays -1
    np.testing.assert_array_equal(s.per_trajectory["task_end"], [2, 1])
    np.testing.assert_array_equal(s.per_trajectory["first_two_point"], [-1, 1])
    np.testing.assert_array_equal(s.per_trajectory["eval_end"], [2, 1])
    np.testing.assert_array_equal(s.per_trajectory["inserted"], [3, 4])  # not an index
    np.testing.assert_array_equal(s.length(), [3, 2])
    # a task window's last sample stays inside the strided trajectory
    assert np.all(s.x[np.arange(2), s.length() - 1, 0] <= x[np.arange(2), [10, 7], 0])


def rbf_member(seed: int) -> RbfLift:
    rng = np.random.default_rng(seed)
    return RbfLift(rng.normal(size=(4, 2)), StateScaling(rng.normal(size=2), np.ones(2)), 0.5)


def test_rbf_set_round_trips_every_member(tmp_path: Path) -> None:
    path = tmp_path / "rbf.zarr"
    members = [rbf_member(0), rbf_member(1)]
    a.write_rbf(
        path,
        members,
        {"entry": "block", "model": "rbf", "fingerprint": "f", "inputs": {"trajectories": "t"}},
    )
    back = a.read_rbf(path, "block", "rbf")
    assert back.fingerprint == "f" and len(back.members) == 2
    x = np.random.default_rng(2).normal(size=(5, 2))
    for m, b in zip(members, back.members, strict=True):
        np.testing.assert_array_equal(b.transform(x), m.transform(x))
    with pytest.raises(ArtefactError, match="holds model 'rbf', not 'combined'"):
        a.read_rbf(path, "block", "combined")
    with pytest.raises(
        ArtefactError, match="run `koop cluster-rbf --system block --model rbf_large` first"
    ):
        a.read_rbf(tmp_path / "none.zarr", "block", "rbf_large")


def test_model_artefact_checks(tmp_path: Path) -> None:
    path = tmp_path / "m.zarr"
    model = LinearKoopman(np.eye(3), np.eye(2, 3), state_lift(2))
    attrs = {
        "entry": "block",
        "model": "dmd",
        "stride": 1,
        "dt_model": 0.01,
        "inputs": {"trajectories": "t"},
        "fingerprint": "f",
    }
    a.write_model(path, [model], attrs)
    assert len(a.read_model(path, "block", "dmd").members) == 1
    with pytest.raises(ArtefactError, match="holds model 'dmd', not 'poly'"):
        a.read_model(path, "block", "poly")
    group = zarr.open_group(str(as_folder(path)), mode="r+")
    group.attrs["members"] = [{"kind": "gaussian_process"}]
    with pytest.raises(ArtefactError, match="unknown model kind 'gaussian_process'"):
        a.read_model(path, "block", "dmd")
    group.attrs["members"] = [{"kind": "linear", "lift": {"kind": "identity", "n_state": 2}}]
    with pytest.raises(ArtefactError, match="cannot be rebuilt as a 'dmd' model"):
        a.read_model(path, "block", "dmd")
    group.attrs["members"] = []
    with pytest.raises(ArtefactError, match="holds no members"):
        a.read_model(path, "block", "dmd")
    a.write_model(path, [model], {**attrs, "inputs": {}})
    with pytest.raises(ArtefactError, match="does not name its trajectories"):
        a.read_model(path, "block", "dmd")
    with pytest.raises(ArtefactError, match="run `koop train --system block --model dmd`"):
        a.read_model(tmp_path / "none.zarr", "block", "dmd")


def test_trajectories_keep_nan_labels_and_read_lazily(tmp_path: Path) -> None:
    # a drop without a two-point contact has a NaN insertion depth: stored, not refused
    path = tmp_path / "trajectories.zarr"
    t = np.arange(5) * 0.1
    x = np.arange(3 * 5 * 2, dtype=np.float64).reshape(3, 5, 2)
    depth = np.array([0.01, np.nan, 0.02])
    split = Split(t=t, x=x, per_sample={"contact": np.zeros((3, 5), np.int8)},
                  per_trajectory={"insertion_depth": depth,
                                  "task_end": np.array([4, 2, 0], dtype=np.int64)})
    attrs = {"system": "block", "entry": "block", "state_names": ["x", "xdot"],
             "state_units": ["m", "m/s"], "dt": 0.1, "params": {}, "fingerprint": "abc"}
    write_trajectories(path, split, split, attrs)
    eager = read_trajectories(path, "block")
    assert np.array_equal(eager.train.per_trajectory["insertion_depth"], depth, equal_nan=True)
    lazy = read_trajectories(path, "block", lazy=True)
    assert lazy.train.shape == eager.train.shape == (3, 5, 2)
    assert np.array_equal(np.concatenate(list(lazy.train.blocks())), x)
    strided_lazy, strided = lazy.train.strided(2), eager.train.strided(2)
    assert np.array_equal(strided_lazy.length(), strided.length())
    assert np.array_equal(np.concatenate(list(strided_lazy.blocks())), strided.x)
    assert np.array_equal(lazy.train.per_sample["contact"][...], split.per_sample["contact"])
    with pytest.raises(ArtefactError, match="wrong_entry|holds study entry"):
        read_trajectories(path, "wrong_entry", lazy=True)


# --- packed artefacts: one zip file each ---------------------------------------------


def test_packed_artefact_is_one_byte_stable_file(tmp_path: Path, monkeypatch) -> None:
    import os
    import zipfile

    tree = {"member0": {"K": np.eye(3), "lift": {"c": np.arange(4.0)}}, "x": np.ones((2, 5))}
    first, second = tmp_path / "a.zarr", tmp_path / "b.zarr"
    store.write_group(first, "model", tree, {"entry": "block"})
    real_pack = store.pack

    def years_later(folder: Path, target: Path) -> None:  # other file times, other modes
        for file in folder.rglob("*"):
            os.utime(file, (1e9, 1e9))
            if file.is_file():
                file.chmod(0o600)
        real_pack(folder, target)

    monkeypatch.setattr(store, "pack", years_later)
    store.write_group(second, "model", tree, {"entry": "block"})
    assert first.is_file() and first.read_bytes() == second.read_bytes()
    with zipfile.ZipFile(first) as archive:
        names = archive.namelist()
        assert names == sorted(names) and "zarr.json" in names
        assert {info.date_time for info in archive.infolist()} == {store.PACKED_TIME}
    art = store.open_group(first, "model", "`make it`")
    assert np.array_equal(art.array("member0/K"), np.eye(3))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.zarr", "b.zarr"]


def test_arrays_whose_names_share_a_prefix_are_read_apart(tmp_path: Path) -> None:
    # zarr's ZipStore listed train/task_end's chunks as train/t's (PackedStore mends it)
    path = tmp_path / "t.zarr"
    store.write_group(path, "trajectories",
                      {"train": {"t": np.arange(3.0), "task_end": np.arange(5)}}, {})
    art = store.open_group(path, "trajectories", "`make it`")
    assert np.array_equal(art.array("train/t"), np.arange(3.0))
    assert np.array_equal(art.array("train/task_end"), np.arange(5))


def test_rewriting_a_folder_artefact_packs_it(tmp_path: Path) -> None:
    # an artefact koop wrote before packing (a group folder) is read, and replaced whole
    path = tmp_path / "m.zarr"
    store.write_group(path, "model", {"K": np.eye(2)}, {})
    as_folder(path)
    assert path.is_dir()
    assert np.array_equal(store.open_group(path, "model", "x").array("K"), np.eye(2))
    store.write_group(path, "model", {"K": 2 * np.eye(2)}, {})
    assert path.is_file()
    assert np.array_equal(store.open_group(path, "model", "x").array("K"), 2 * np.eye(2))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.zarr"]


# --- one staging helper for every output ---------------------------------------------


def test_every_writer_stages_through_one_helper(tmp_path: Path, monkeypatch) -> None:
    """Issue 33: artefacts, files and folders are written by ``koopcli.atomic.staged``: a
    failure keeps the previous output and names it, the temporaries go, a folder and a file
    replace each other."""
    import errno

    from koopcli import atomic

    seen: list[Path] = []
    real = atomic.staged

    def spy(path):
        seen.append(Path(path))
        return real(path)

    monkeypatch.setattr(store, "staged", spy)
    out = tmp_path / "out"
    store.write_file_atomic(out, "one\n")
    store.write_folder_atomic(out, {"a.txt": "a", "b.txt": "b"})   # a folder where a file was
    assert sorted(p.name for p in out.iterdir()) == ["a.txt", "b.txt"]
    store.write_file_atomic(out, b"two\n")                          # and back
    assert out.read_bytes() == b"two\n"
    store.write_group(tmp_path / "g.zarr", "x", {"a": np.zeros(2)}, {})
    assert seen == [out, out, out, tmp_path / "g.zarr"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.zarr", "out"]

    with pytest.raises(ArtefactError) as info, atomic.staged(out) as stage:
        stage.tmp.write_text("half")
        stage.result = stage.sibling(".zip")
        stage.result.write_text("half a zip")
        raise OSError(errno.ENOSPC, "No space left on device", str(stage.result))
    message = str(info.value)
    assert message.startswith(f"{out}: cannot be written (No space left on device)")
    assert ".tmp-" not in message and "free disk space and rerun" in message
    assert out.read_bytes() == b"two\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.zarr", "out"]
    with pytest.raises(KeyError), atomic.staged(out) as stage:   # not an OSError: as it is
        stage.tmp.write_text("three\n")
        raise KeyError("x")
    assert out.read_bytes() == b"two\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.zarr", "out"]
