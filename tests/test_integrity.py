"""Nothing silent: every damaged, stale or unwritable artefact is one ``error:`` line, exit 2,
and the artefacts that were there before are left as they were.

Each test is one row of the fault table of the integrity issue, run through the real CLI on
a copy of the tiny block study.
"""

from __future__ import annotations

import errno
import os
import re
import signal
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest
import zarr

from koopcli.io import store

from .conftest import Study, file_digest, koop, tiny_params_dict, unpacked, write_params
from .test_cli import common, copy_study, one_error_line


def chunk_files(array_dir: Path) -> list[Path]:
    """The chunk files of one zarr v3 array (flat keys ``c.0.0``), in a stable order."""
    return sorted(p for p in array_dir.iterdir() if p.is_file() and p.name.startswith("c."))


def hidden_leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def poison(array_dir: Path, value: float) -> None:
    """Write ``value`` into the first element of a stored array and refresh its digest, as a
    buggy writer would: the digest then matches and only the finiteness check is left."""
    array = zarr.open_array(store=str(array_dir), mode="r+")
    data = np.asarray(array[...])
    data.flat[0] = value
    array[...] = data
    digest, finite = store._scan(array)
    array.attrs.update({"digest": digest, "finite": True})


@pytest.fixture
def study(tiny_study: Study, tmp_path: Path) -> Study:
    return copy_study(tiny_study, tmp_path)


# --- integrity on read ---------------------------------------------------------------


def test_flipped_byte_in_a_trajectory_chunk(study: Study) -> None:
    # packed again after the flip: the zip's own CRC agrees, zarr's CRC32C must catch it
    with unpacked(study.data / "block" / "trajectories.zarr") as group:
        chunk = chunk_files(group / "train" / "x")[0]
        raw = bytearray(chunk.read_bytes())
        raw[len(raw) // 2] ^= 0x10
        chunk.write_bytes(bytes(raw))
    rbf = study.data / "block" / "rbf" / "rbf.zarr"
    before = file_digest(rbf)
    one_error_line(
        koop("cluster-rbf", "--model", "rbf", *common(study)),
        "trajectories.zarr: array 'train/x' has a corrupt chunk",
        "rerun `koop simulate --system block --params",
    )
    assert file_digest(rbf) == before


def test_flipped_byte_in_the_packed_file(study: Study) -> None:
    # a byte flipped on disk inside a chunk of the zip: its member CRC no longer matches
    path = study.data / "block" / "trajectories.zarr"
    with zipfile.ZipFile(path) as archive:
        info = archive.getinfo("train/x/c.0.0.0")
    raw = bytearray(path.read_bytes())
    raw[info.header_offset + 30 + len(info.filename) + info.compress_size // 2] ^= 0x10
    path.write_bytes(bytes(raw))
    one_error_line(
        koop("cluster-rbf", "--model", "rbf", *common(study)),
        "trajectories.zarr: array 'train/x' has a corrupt chunk",
        "rerun `koop simulate --system block --params",
    )


@pytest.mark.parametrize("keep", [0.0, 0.5, 0.999])
def test_truncated_packed_artefact(study: Study, keep: float) -> None:
    # a killed copy: the zip loses its end, where its directory of members is
    path = study.data / "block" / "models" / "dmd.zarr"
    raw = path.read_bytes()
    path.write_bytes(raw[: int(len(raw) * keep)])
    metrics = study.data / "block" / "metrics.json"
    before = metrics.read_bytes()
    one_error_line(
        koop("evaluate", *common(study)),
        f"{path}: not a packed zarr artefact (not a readable zip: truncated or overwritten)",
        "rerun `koop train --system block --model dmd --params",
    )
    assert metrics.read_bytes() == before


def test_artefacts_are_one_file_each(study: Study) -> None:
    # what DVC hashes and walks per stage (issue 20): one file per artefact
    block = study.data / "block"
    for path in (block / "trajectories.zarr", block / "rbf" / "rbf.zarr",
                 block / "models" / "dmd.zarr", block / "eval.zarr"):
        assert path.is_file() and zipfile.is_zipfile(path), path


def test_missing_trajectory_chunk(study: Study) -> None:
    with unpacked(study.data / "block" / "trajectories.zarr") as group:
        chunk_files(group / "train" / "x")[0].unlink()
    one_error_line(
        koop("cluster-rbf", "--model", "rbf", *common(study)),
        "array 'train/x' is missing 1 of 1 chunks",
        "rerun `koop simulate --system block --params",
    )


def test_missing_chunk_of_a_model(study: Study) -> None:
    with unpacked(study.data / "block" / "models" / "rbf.zarr") as group:
        chunk_files(group / "member0" / "K")[0].unlink()
    metrics = study.data / "block" / "metrics.json"
    before = metrics.read_bytes()
    one_error_line(
        koop("evaluate", *common(study)),
        "rbf.zarr: array 'member0/K' is missing",
        "rerun `koop train --system block --model rbf --params",
    )
    assert metrics.read_bytes() == before


def test_changed_values_do_not_match_the_digest(study: Study) -> None:
    with unpacked(study.data / "block" / "models" / "dmd.zarr") as group:
        array = zarr.open_array(store=str(group / "member0" / "K"), mode="r+")
        array[0, 0] = float(array[0, 0]) + 1e-9
    one_error_line(koop("evaluate", *common(study)), "'member0/K' differs from its digest")


def test_nan_in_K_is_refused_at_load(study: Study) -> None:
    with unpacked(study.data / "block" / "models" / "dmd.zarr") as group:
        poison(group / "member0" / "K", np.nan)
    one_error_line(
        koop("evaluate", *common(study)),
        "dmd.zarr: array 'member0/K' holds non-finite values",
        "rerun `koop train --system block --model dmd --params",
    )


def test_nan_in_training_trajectories_names_the_array(study: Study) -> None:
    with unpacked(study.data / "block" / "trajectories.zarr") as group:
        poison(group / "train" / "x", np.nan)
    for stage in (["cluster-rbf", "--model", "rbf"], ["train", "--model", "rbf"]):
        one_error_line(
            koop(*stage, *common(study)),
            "trajectories.zarr: array 'train/x' holds non-finite values",
        )


def test_nan_in_rbf_centres_names_the_array(study: Study) -> None:
    with unpacked(study.data / "block" / "rbf" / "rbf.zarr") as group:
        centres = [p.parent for p in group.rglob("zarr.json") if p.parent.name == "centers"]
        assert centres, "the RBF artefact stores its centres as 'centers'"
        poison(centres[0], np.inf)
    one_error_line(koop("train", "--model", "rbf", *common(study)), "holds non-finite values")


def test_writer_refuses_non_finite_values(tmp_path: Path) -> None:
    path = tmp_path / "m.zarr"
    store.write_group(path, "model", {"K": np.eye(2)}, {})
    with pytest.raises(store.ArtefactError, match="array 'K' holds non-finite values"):
        store.write_group(path, "model", {"K": np.full((2, 2), np.nan)}, {})
    assert np.array_equal(store.open_group(path, "model", "x").array("K"), np.eye(2))
    store.write_group(tmp_path / "e.zarr", "eval", {"x": np.array([np.inf])}, {}, finite=False)


def test_too_big_for_memory_is_refused_before_loading(study: Study, monkeypatch) -> None:
    monkeypatch.setattr(store, "available_memory", lambda: 4000)
    one_error_line(
        koop("cluster-rbf", "--model", "rbf", *common(study)),
        "array 'train/x' needs 15.8 KiB of memory, more than 80% of the 3.9 KiB free",
    )


# --- damaged metadata: a zarr.json anywhere in an artefact ----------------------------

DAMAGES = {
    "truncated": lambda raw: raw[: len(raw) // 2],
    "empty": lambda raw: b"",
    "not_json": lambda raw: b"<html>503 Service Unavailable</html>\n",
}
"""What a killed copy, a full disk or a proxy's error page leaves of a zarr.json."""

METADATA = {
    # artefact -> (its path under data/block, the command that reads it, what remakes it,
    # the zarr.json of its root group, of a nested group and of an array)
    "trajectories": ("trajectories.zarr", ["cluster-rbf", "--model", "rbf"],
                     "`koop simulate --system block --params",
                     {"root": "zarr.json", "nested": "train/zarr.json",
                      "array": "val/x/zarr.json"}),
    "rbf": ("rbf/rbf.zarr", ["train", "--model", "rbf"],
            "`koop cluster-rbf --system block --model rbf --params",
            {"root": "zarr.json", "nested": "member0/zarr.json",
             "array": "member0/centers/zarr.json"}),
    "model": ("models/dmd.zarr", ["evaluate"], "`koop train --system block --model dmd --params",
              {"root": "zarr.json", "nested": "member0/lift/zarr.json",
               "array": "member0/K/zarr.json"}),
}


@pytest.mark.parametrize("damage", sorted(DAMAGES))
@pytest.mark.parametrize("where", ["root", "nested", "array"])
@pytest.mark.parametrize("artefact", sorted(METADATA))
def test_damaged_metadata_is_one_error_line(study: Study, artefact: str, where: str,
                                            damage: str) -> None:
    # issue 20: a truncated zarr.json ended `koop evaluate` in a JSONDecodeError traceback
    folder, command, remake, files = METADATA[artefact]
    path = study.data / "block" / folder
    with unpacked(path) as group:
        meta = group / files[where]
        assert meta.is_file(), f"the {artefact} artefact has no {files[where]}"
        meta.write_bytes(DAMAGES[damage](meta.read_bytes()))
    metrics = study.data / "block" / "metrics.json"
    before = metrics.read_bytes()
    one_error_line(
        koop(*command, *common(study)),
        f"{path}: metadata file {files[where]!r}", f"rerun {remake} {study.params} --data-dir "
        f"{study.data}` to remake it",
    )
    assert metrics.read_bytes() == before


@pytest.mark.parametrize("damage", sorted(DAMAGES))
@pytest.mark.parametrize("name", ["zarr.json", "rbf/zarr.json", "rbf/x_pred/zarr.json"])
def test_damaged_evaluation_metadata_names_it_and_its_command(study: Study, name: str,
                                                              damage: str) -> None:
    # the report reads eval.zarr and shows a reader's error in the document, not as exit 2
    from koopcli.io.artefacts import read_eval

    path = study.data / "block" / "eval.zarr"
    with unpacked(path) as group:
        (group / name).write_bytes(DAMAGES[damage]((group / name).read_bytes()))
    with pytest.raises(store.ArtefactError) as caught:
        read_eval(path, "block")
    message = str(caught.value)
    assert message.startswith(f"{path}: metadata file {name!r}") and "\n" not in message
    assert message.endswith("rerun `koop evaluate --system block` to remake it")


@pytest.mark.parametrize(("raw", "fault"), [
    (b"", "is empty"),
    (b"  \n", "is empty"),
    (b'{"zarr_format": 3, "node_type": "gro', "is not valid JSON (truncated"),
    (b"\x00\xff\xfe", "is not UTF-8 text"),
    (b"[1, 2]", "is JSON but not an object"),
    (b'{"zarr_format": 2}', "is not zarr v3 metadata"),
])
def test_every_metadata_fault_is_named(tmp_path: Path, raw: bytes, fault: str) -> None:
    path = tmp_path / "m.zarr"
    store.write_group(path, "model", {"member0": {"K": np.eye(2)}}, {})
    with unpacked(path) as group:
        (group / "member0" / "K" / "zarr.json").write_bytes(raw)
    with pytest.raises(store.ArtefactError, match="metadata file 'member0/K/zarr.json' "
                       + re.escape(fault)):
        store.open_group(path, "model", "`make it`")


# --- staleness by own params ---------------------------------------------------------


def test_rbf_set_of_other_params_is_stale(study: Study) -> None:
    raw = tiny_params_dict()
    raw["cluster_rbf"]["block"]["rbf"]["eps"] = 0.7
    write_params(study.params, raw)
    one_error_line(
        koop("train", "--model", "rbf", *common(study)),
        "rbf.zarr: stale, it was fitted with other cluster_rbf.block.rbf params",
        "rerun `koop cluster-rbf --system block --model rbf --params",
    )


def test_trajectories_of_other_params_are_stale(study: Study) -> None:
    raw = tiny_params_dict()
    raw["simulate"]["block"]["n_val"] = 5
    write_params(study.params, raw)
    for stage in (["cluster-rbf", "--model", "rbf"], ["train", "--model", "dmd"], ["evaluate"]):
        one_error_line(
            koop(*stage, *common(study)),
            "trajectories.zarr: stale, it was simulated with other simulate.block params",
        )


def test_models_of_other_trajectories_with_the_same_params_are_stale(study: Study) -> None:
    """Freshness follows the data, not only the params: a set re-simulated by other code
    with the same params has other digests, so the models made from the old one are stale."""
    from koopcli.io.artefacts import Split, read_trajectories, write_trajectories

    path = study.data / "block" / "trajectories.zarr"
    data = read_trajectories(path, "block")
    moved = Split(data.train.t, data.train.x * (1 + 1e-9), data.train.per_sample,
                  data.train.per_trajectory)
    write_trajectories(path, moved, data.val, dict(data.attrs))
    one_error_line(
        koop("evaluate", *common(study)),
        "stale, it was made from another trajectory set than the one on disk",
        "rerun `koop train --system block --model",
    )


# --- resources: full disk, read-only folders -----------------------------------------


def test_full_disk_while_writing_an_artefact(study: Study, monkeypatch) -> None:
    rbf = study.data / "block" / "rbf" / "rbf.zarr"
    before = file_digest(rbf)

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(store.GroupWriter, "put_tree", full)
    err = one_error_line(
        koop("cluster-rbf", "--model", "rbf", *common(study)),
        "rbf.zarr: cannot be written (No space left on device); free disk space and rerun",
    )
    assert ".tmp-" not in err
    assert file_digest(rbf) == before
    assert hidden_leftovers(rbf.parent) == []


def test_full_disk_while_writing_metrics(study: Study, monkeypatch) -> None:
    metrics = study.data / "block" / "metrics.json"
    before = metrics.read_bytes()
    real_write_text = Path.write_text

    def full(self: Path, *args, **kwargs):
        if self.name.startswith(".metrics.json.tmp-"):
            raise OSError(errno.ENOSPC, "No space left on device", str(self))
        return real_write_text(self, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", full)
    one_error_line(
        koop("evaluate", *common(study)),
        "metrics.json: cannot be written (No space left on device)",
    )
    assert metrics.read_bytes() == before
    assert hidden_leftovers(metrics.parent) == []


def test_unwritable_folder_names_the_artefact(study: Study, monkeypatch) -> None:
    def denied(self, path, tmp, kind):
        raise PermissionError(errno.EACCES, "Permission denied", str(tmp))

    monkeypatch.setattr(store.GroupWriter, "__init__", denied)
    err = one_error_line(
        koop("cluster-rbf", "--model", "rbf", *common(study)),
        "rbf.zarr: cannot be written (Permission denied); the folder is not writable",
    )
    assert ".tmp-" not in err


def test_os_errors_outside_writes_name_the_artefact_not_its_temp_sibling() -> None:
    from koopcli.cli import _os_error_line

    exc = OSError(errno.EIO, "Input/output error", "data/peg/.rbf.zarr.tmp-0123abcd/zarr.json")
    assert _os_error_line(exc) == "data/peg/rbf.zarr: Input/output error"
    packing = OSError(errno.EIO, "Input/output error", "data/peg/.rbf.zarr.tmp-0123abcd.zip")
    assert _os_error_line(packing) == "data/peg/rbf.zarr: Input/output error"
    assert "is a directory" in _os_error_line(IsADirectoryError(errno.EISDIR, "x", "a/b"))


# --- clean-up and locking ------------------------------------------------------------


def test_leftovers_of_killed_runs_are_removed(study: Study) -> None:
    folder = study.data / "block" / "rbf"
    for name in (".rbf.zarr.tmp-0badf00d", ".rbf.zarr.old-0badf00d"):
        (folder / name).mkdir()
        (folder / name / "zarr.json").write_text("{}")
    (folder / ".rbf_uniform.zarr.tmp-0badf00d").mkdir()  # another output's: left alone
    assert koop("cluster-rbf", "--model", "rbf", *common(study)).exit_code == 0
    assert hidden_leftovers(folder) == [".rbf_uniform.zarr.tmp-0badf00d"]


HOLD_LOCK = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from koopcli.io.store import output_lock
    with output_lock(Path(sys.argv[1])):
        print("locked", flush=True)
        time.sleep(60)
""")


def test_a_second_writer_of_one_output_is_refused(study: Study) -> None:
    out = study.data / "block" / "models" / "dmd.zarr"
    before = file_digest(out)
    holder = subprocess.Popen([sys.executable, "-c", HOLD_LOCK, str(out)],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        one_error_line(
            koop("train", "--model", "dmd", *common(study)),
            "dmd.zarr: another koop process is writing it",
        )
    finally:
        holder.kill()
        holder.wait()
    assert file_digest(out) == before
    assert koop("train", "--model", "dmd", *common(study)).exit_code == 0  # lock released


def test_lock_is_reentrant_and_removed_after(tmp_path: Path) -> None:
    out = tmp_path / "a.zarr"
    with store.output_lock(out), store.output_lock(out):
        assert store.lock_path(out).exists()
        store.write_group(out, "x", {"a": np.zeros(2)}, {})
    assert not store.lock_path(out).exists()


KILLED_MID_WRITE = textwrap.dedent("""
    import sys, time
    import numpy as np
    from koopcli.io import store
    real_seal = store.GroupWriter._seal
    def slow_seal(self):
        print("writing", flush=True)
        time.sleep(60)
        real_seal(self)
    store.GroupWriter._seal = slow_seal
    store.write_group(sys.argv[1], "x", {"a": np.full(1000, 2.0)}, {})
""")


def test_kill_9_during_a_write_keeps_the_previous_artefact(tmp_path: Path) -> None:
    out = tmp_path / "a.zarr"
    store.write_group(out, "x", {"a": np.full(1000, 1.0)}, {})
    writer = subprocess.Popen([sys.executable, "-c", KILLED_MID_WRITE, str(out)],
                              stdout=subprocess.PIPE, text=True)
    assert writer.stdout.readline().strip() == "writing"
    os.kill(writer.pid, signal.SIGKILL)
    writer.wait()
    assert any(".tmp-" in name for name in hidden_leftovers(tmp_path))
    assert np.all(store.open_group(out, "x", "x").array("a") == 1.0)
    store.write_group(out, "x", {"a": np.full(1000, 3.0)}, {})
    assert hidden_leftovers(tmp_path) == []
    assert np.all(store.open_group(out, "x", "x").array("a") == 3.0)


def test_killed_between_the_two_renames_puts_the_old_artefact_back(tmp_path: Path) -> None:
    out = tmp_path / "a.zarr"
    store.write_group(out, "x", {"a": np.full(10, 1.0)}, {})
    out.rename(tmp_path / ".a.zarr.old-0123abcd")  # the new one never arrived
    with store.output_lock(out):
        assert np.all(store.open_group(out, "x", "x").array("a") == 1.0)
    assert hidden_leftovers(tmp_path) == []


# --- determinism ---------------------------------------------------------------------

FIT_TWICE = textwrap.dedent("""
    import sys
    import numpy as np
    from koopcli.models import TrainingSet
    from koopcli.models.linear_fit import fit_edmd
    from koopcli.observables import state_lift
    from koopcli.observables.rbf import Rbf, RbfConfig
    rng = np.random.default_rng(0)
    x = rng.normal(size=(40, 60, 2)).cumsum(axis=1) * 0.05
    rbf = Rbf(RbfConfig(n_centers=40, eps=0.6, placement="kmeans", kmeans_n_init=2)).fit(
        x.reshape(-1, 2), np.random.default_rng(1))
    lifted = state_lift(2, rbf)
    model = fit_edmd(lifted, TrainingSet(x, np.full(40, 60)), 1e-10)
    np.savez(sys.argv[1], centres=rbf.to_arrays()["centers"], K=model.K)
""")


@pytest.mark.parametrize("threads", ["1", "2"])
def test_results_do_not_depend_on_the_thread_count(tmp_path: Path, threads: str) -> None:
    """Bit-identical for one thread count. Across thread counts the k-means centres are
    bit-identical here and K agrees to 1e-10 of its largest entry: the multi-threaded BLAS
    and LAPACK calls of the solve sum in another order (measured: 4e-12)."""
    outs = []
    for n in ("1", threads):
        env = {**os.environ, "OMP_NUM_THREADS": n, "OPENBLAS_NUM_THREADS": n,
               "MKL_NUM_THREADS": n}
        out = tmp_path / f"c{n}-{len(outs)}.npz"
        subprocess.run([sys.executable, "-c", FIT_TWICE, str(out)], env=env, check=True)
        outs.append(np.load(out))
    for name in ("centres", "K"):
        if threads == "1":
            assert np.array_equal(outs[0][name], outs[1][name]), name
        else:
            scale = np.abs(outs[0][name]).max()
            np.testing.assert_allclose(outs[0][name], outs[1][name], rtol=0, atol=1e-10 * scale)
