"""Recorded trajectories as a study entry (``systems: {<entry>: recorded}``).

The tests make their recordings: a linear oscillator with an input, whose one-step map DMD
must recover, written as a CSV folder and as NPZ, zarr and HDF5 files. Every bad-input case
is its own test: exit 2, one ``error:`` line naming the file, the row or the column, and an
existing trajectory set left as it was.
"""

from __future__ import annotations

import json
import re
import shutil
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from koopcli.io.artefacts import read_trajectories
from koopcli.params import parse_params
from koopcli.systems import MODULES, RECORDED, SYSTEMS
from koopcli.systems.recorded import Recorded, RecordedConfig
from koopcli.systems.recorded.sources import Raw, RecordedDataError, clean

from .conftest import file_digest, koop, write_params

ROOT = Path(__file__).resolve().parents[1]
DT = 0.01
A = np.array([[1.0, DT], [-DT, 1.0 - 0.002]])
BU = np.array([0.0, DT])


def oscillator(n_traj: int, n_steps: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """States (n_traj, n_steps, 2) of ``x+ = A x + b u`` and inputs (n_traj, n_steps)."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1, 1, size=(n_traj, n_steps))
    x = np.empty((n_traj, n_steps, 2))
    x[:, 0] = rng.uniform(-1, 1, size=(n_traj, 2))
    for k in range(n_steps - 1):
        x[:, k + 1] = x[:, k] @ A.T + u[:, k, None] * BU
    return x, u


HEADER = "time [s],pos [m],vel [m/s],force [N]"


def csv_text(t: np.ndarray, x: np.ndarray, u: np.ndarray, header: str = HEADER) -> str:
    t, x, u = (np.asarray(a, dtype=np.float64) for a in (t, x, u))
    rows = [header] + [",".join(repr(float(v)) for v in (t[k], x[k, 0], x[k, 1], u[k]))
                       for k in range(len(t))]
    return "\n".join(rows) + "\n"


def write_csv_folder(folder: Path, n_traj: int = 12, n_steps: int = 61, t0: float = 2.0
                     ) -> tuple[np.ndarray, np.ndarray]:
    folder.mkdir(parents=True, exist_ok=True)
    x, u = oscillator(n_traj, n_steps)
    t = t0 + np.arange(n_steps) * DT
    for i in range(n_traj):
        (folder / f"run{i:03d}.csv").write_text(csv_text(t, x[i], u[i]))
    return x, u


def entry_block(path: str, **over: Any) -> dict[str, Any]:
    return {"path": path, "time": "time", "states": ["pos", "vel"], "units": ["m", "m/s"],
            "pose": ["pos"], "inputs": ["force"], "input_units": ["N"], "val_every": 4,
            **over}


def params_dict(block: dict[str, Any]) -> dict[str, Any]:
    return {
        "seed": 0,
        "systems": {"osc": "recorded"},
        "models": ["freeze", "dmd"],
        "rbf_models": ["rbf"],
        "simulate": {"osc": block},
        "cluster_rbf": {"osc": {"rbf": {"n_centers": 8, "eps": 0.6, "placement": "kmeans",
                                        "kmeans_n_init": 1}}},
        "train": {"osc": {"freeze": {}, "dmd": {}, "rbf": {"ridge": 1e-8}}},
        "evaluate": {"horizons": [10, 30], "n_boot": 200,
                     "measured": {"horizons": [5, 10], "starts_per_drop": 2}},
    }


@pytest.fixture
def here(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Run in ``tmp_path``: the params name the source relative to it."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


def simulate(params: Path, entry: str = "osc"):
    return koop("simulate", "--system", entry, "--params", params, "--data-dir", "data")


def one_error(result, *needles: str) -> str:
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    errors = [line for line in result.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1, result.stderr
    for needle in needles:
        assert needle in errors[0], (needle, errors[0])
    return errors[0]


# --- the registry and the params ---------------------------------------------------------


def test_recorded_is_a_module_but_not_a_simulated_system() -> None:
    assert MODULES["recorded"] is Recorded and "recorded" in RECORDED
    assert "recorded" not in SYSTEMS  # the simulated-system contract does not apply


def test_params_validate_and_name_each_bad_field() -> None:
    params = parse_params(params_dict(entry_block("csv")))
    config = params.simulation("osc")
    assert isinstance(config, RecordedConfig) and config.excitation is None
    sim = Recorded(config)
    assert sim.state_names == ("pos", "vel") and sim.input_names == ("force",)
    assert [(p.index, p.unit) for p in sim.reported_pose()] == [(0, "m")]
    for bad, needle in [({"units": ["m"]}, "units: 1 given for 2 states"),
                        ({"pose": ["angle"]}, "pose: ['angle'] are not states"),
                        ({"val_every": 1}, "val_every"),
                        ({"colour": "red"}, "colour"),
                        ({"states": ["pos", "time"]}, "named more than once")]:
        with pytest.raises(Exception, match=re.escape(needle)):
            parse_params(params_dict(entry_block("csv", **bad)))
    with pytest.raises(Exception, match="path: required"):
        parse_params(params_dict({k: v for k, v in entry_block("csv").items() if k != "path"}))


def test_the_example_study_file_validates() -> None:
    raw = yaml.safe_load((ROOT / "studies" / "recorded_example.yaml").read_text())
    params = parse_params(raw, "studies/recorded_example.yaml")
    assert params.module("oscillator") == "recorded"


# --- the import -----------------------------------------------------------------------------


def test_csv_folder_imports_as_a_trajectory_set(here: Path) -> None:
    x, u = write_csv_folder(here / "csv")
    params = write_params(here / "params.yaml", params_dict(entry_block("csv")))
    result = simulate(params)
    assert result.exit_code == 0, result.output
    assert "9 train + 3 val trajectories, 61 samples each" in result.stdout
    assert "sha256:" in result.stdout
    data = read_trajectories(here / "data" / "osc" / "trajectories.zarr", "osc")
    val = [3, 7, 11]  # every 4th file, sorted by name
    train = [i for i in range(12) if i not in val]
    np.testing.assert_array_equal(data.train.x, x[train])
    np.testing.assert_array_equal(data.val.x, x[val])
    np.testing.assert_array_equal(data.train.u, u[train, :-1, None])
    np.testing.assert_allclose(data.train.t, np.arange(61) * DT, rtol=0, atol=1e-12)
    np.testing.assert_allclose(data.val.per_trajectory["t0"], 2.0)
    np.testing.assert_array_equal(data.val.per_trajectory["task_end"], 60)
    assert data.attrs["state_names"] == ["pos", "vel"]
    assert data.attrs["state_units"] == ["m", "m/s"]
    assert data.attrs["input_names"] == ["force"] and data.attrs["system"] == "recorded"
    assert data.attrs["dt"] == pytest.approx(DT)
    # the artefact holds the source's digest, not its path
    assert "path" not in data.attrs["params"]
    assert data.attrs["params"]["source_sha256"].startswith("sha256:")


def test_the_whole_study_runs_and_dmd_recovers_the_recorded_map(here: Path) -> None:
    write_csv_folder(here / "csv", n_traj=12, n_steps=61)
    params = write_params(here / "params.yaml", params_dict(entry_block("csv")))
    common = ["--system", "osc", "--params", params, "--data-dir", "data"]
    for step in (["simulate", *common], ["cluster-rbf", *common, "--model", "rbf"],
                 ["train", *common, "--model", "freeze"], ["train", *common, "--model", "dmd"],
                 ["train", *common, "--model", "rbf"], ["evaluate", *common],
                 ["report", "--params", params, "--data-dir", "data", "--out-dir", "reports"],
                 ["export", *common, "--model", "dmd", "--format", "json"]):
        result = koop(*step)
        assert result.exit_code == 0, (step, result.output)
    metrics = json.loads((here / "data" / "osc" / "metrics.json").read_text())
    assert metrics["models"]["dmd"]["pose_nrmse"]["to_end"]["mean"] < 1e-8
    assert metrics["models"]["freeze"]["pose_nrmse"]["to_end"]["mean"] > 0.1
    doc = json.loads((here / "data" / "osc" / "export" / "dmd.json").read_text())
    # dmd lifts [x, 1]: K's state block is the recorded A, B the recorded input column
    np.testing.assert_allclose(np.array(doc["K"])[:2, :2], A, atol=1e-9)
    np.testing.assert_allclose(np.array(doc["B"])[:2, 0], BU, atol=1e-9)
    assert doc["state_names"] == ["pos", "vel"] and doc["input_names"] == ["force"]


def test_a_renamed_source_gives_the_same_bytes_a_changed_one_is_stale(here: Path) -> None:
    write_csv_folder(here / "csv")
    params = write_params(here / "params.yaml", params_dict(entry_block("csv")))
    assert simulate(params).exit_code == 0
    store = here / "data" / "osc" / "trajectories.zarr"
    before = file_digest(store)
    (here / "csv").rename(here / "moved")
    (here / "moved" / "notes.txt").write_text("not read, not part of the source\n")
    params = write_params(here / "params.yaml", params_dict(entry_block("moved")))
    assert simulate(params).exit_code == 0
    assert file_digest(store) == before
    common = ["--system", "osc", "--params", params, "--data-dir", "data"]
    assert koop("train", *common, "--model", "dmd").exit_code == 0
    # new bytes in one file: every later stage refuses the old import
    path = here / "moved" / "run005.csv"
    _break(path, 2, 1, "0.25")
    one_error(koop("train", *common, "--model", "dmd"), "stale",
              "koop simulate --system osc")
    assert simulate(params).exit_code == 0
    assert file_digest(store) != before


def test_a_pinned_digest_refuses_other_bytes(here: Path) -> None:
    write_csv_folder(here / "csv")
    params = write_params(here / "params.yaml", params_dict(entry_block("csv")))
    digest = re.search(r"sha256:[0-9a-f]{64}", simulate(params).stdout).group(0)
    pinned = write_params(here / "pinned.yaml",
                          params_dict(entry_block("csv", source_sha256=digest)))
    assert simulate(pinned).exit_code == 0
    wrong = write_params(here / "wrong.yaml",
                         params_dict(entry_block("csv", source_sha256="sha256:" + "0" * 64)))
    one_error(simulate(wrong), "csv: its bytes have digest", "source_sha256 pins")


def _array_source(here: Path, fmt: str, x: np.ndarray, u: np.ndarray, t: np.ndarray,
                  names: list[str] | None = None, units: list[str] | None = None) -> str:
    meta = {}
    if names is not None:
        meta["state_names"] = np.array(names)
    if units is not None:
        meta["state_units"] = np.array(units)
    if fmt == "npz":
        np.savez(here / "rec.npz", time=t, x=x, u=u[..., None], **meta)
        return "rec.npz"
    if fmt in ("zarr", "zarr_zip"):
        import zarr

        folder = here / ("rec.zarr" if fmt == "zarr" else "rec_folder.zarr")
        group = zarr.open_group(str(folder), mode="w", zarr_format=3)
        group.create_array("time", data=t)
        group.create_array("x", data=x, chunks=(5, x.shape[1], 2))
        group.create_array("u", data=u[..., None], chunks=(5, u.shape[1], 1))
        group.attrs.update({k: v.tolist() for k, v in meta.items()})
        if fmt == "zarr_zip":  # the same store zipped into one file, as koop packs its own
            from koopcli.io.store import pack

            pack(folder, here / "rec.zarr")
        return "rec.zarr"
    h5py = pytest.importorskip("h5py")
    with h5py.File(here / "rec.h5", "w") as f:
        f["time"], f["x"], f["u"] = t, x, u[..., None]
        for k, v in meta.items():
            f.attrs[k] = v.tolist()
    return "rec.h5"


@pytest.mark.parametrize("fmt", ["npz", "zarr", "zarr_zip", "hdf5"])
def test_array_files_import_as_the_csv_folder_does(here: Path, fmt: str) -> None:
    x, u = write_csv_folder(here / "csv")
    params = write_params(here / "csv.yaml", params_dict(entry_block("csv")))
    assert simulate(params).exit_code == 0
    want = read_trajectories(here / "data" / "osc" / "trajectories.zarr", "osc")
    t = 2.0 + np.arange(x.shape[1]) * DT
    path = _array_source(here, fmt, x, u, t, names=["pos", "vel"], units=["m", "m/s"])
    params = write_params(here / "arr.yaml", params_dict(entry_block(path)))
    result = simulate(params)
    assert result.exit_code == 0, result.output
    got = read_trajectories(here / "data" / "osc" / "trajectories.zarr", "osc")
    for split in ("train", "val"):
        np.testing.assert_array_equal(getattr(got, split).x, getattr(want, split).x)
        np.testing.assert_array_equal(getattr(got, split).u, getattr(want, split).u)


def test_resampling_a_jittered_time_column(here: Path) -> None:
    folder = here / "csv"
    folder.mkdir()
    rng = np.random.default_rng(1)
    for i in range(4):
        t = np.arange(41) * DT + rng.uniform(-0.3, 0.3, 41) * DT
        t[0], t[-1] = 0.0, 40 * DT
        # linear in time: interpolation onto the grid is exact
        x = np.stack([1.0 + 2.0 * t, -3.0 * t], axis=1)
        force = (np.arange(41) >= 20).astype(float)
        (folder / f"r{i}.csv").write_text(csv_text(t, x, force))
    refused = write_params(here / "p.yaml", params_dict(entry_block("csv")))
    one_error(simulate(refused), "r0.csv: line ", "jittered", "resample: true")
    params = write_params(here / "q.yaml", params_dict(entry_block("csv", resample=True,
                                                                   dt=DT)))
    assert simulate(params).exit_code == 0
    data = read_trajectories(here / "data" / "osc" / "trajectories.zarr", "osc")
    grid = np.arange(41) * DT
    np.testing.assert_allclose(data.train.x[0], np.stack([1 + 2 * grid, -3 * grid], 1),
                               atol=1e-12)


def test_n_steps_keeps_the_leading_samples_of_ragged_trajectories(here: Path) -> None:
    x, _ = write_csv_folder(here / "csv")
    path = here / "csv" / "run004.csv"
    path.write_text("\n".join(path.read_text().splitlines()[:-10]) + "\n")
    params = write_params(here / "p.yaml", params_dict(entry_block("csv", n_steps=40)))
    assert simulate(params).exit_code == 0
    data = read_trajectories(here / "data" / "osc" / "trajectories.zarr", "osc")
    np.testing.assert_array_equal(data.train.x[3], x[4, :40])
    too_long = write_params(here / "q.yaml", params_dict(entry_block("csv", n_steps=55)))
    one_error(simulate(too_long), "run004.csv: 51 samples where the set has 55")


def test_import_memory_is_of_a_chunk(here: Path) -> None:
    n_traj, n_steps = 3000, 201
    x, u = oscillator(n_traj, n_steps, seed=2)
    t = np.arange(n_steps) * DT
    path = _array_source(here, "zarr", x, u, t)
    del x, u
    params = write_params(here / "p.yaml", params_dict(entry_block(path, rows_per_chunk=50)))
    total = n_traj * n_steps * 3 * 8
    tracemalloc.start()
    try:
        result = simulate(params)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert result.exit_code == 0, result.output
    assert peak < total / 4, (peak, total)


def test_the_readme_example_study_runs_on_the_readme_recordings(here: Path) -> None:
    text = (ROOT / "README.md").read_text()
    block = re.search(r"<!-- example: recorded-data -->\n```python\n(.*?)```", text, re.S)
    exec(compile(block.group(1), "README.md", "exec"), {})  # noqa: S102
    assert len(list((here / "recordings" / "oscillator").glob("*.csv"))) == 20
    raw = yaml.safe_load((ROOT / "studies" / "recorded_example.yaml").read_text())
    params = write_params(here / "params.yaml", raw)
    common = ["--system", "oscillator", "--params", params, "--data-dir", "data"]
    steps = [["simulate", *common], ["cluster-rbf", *common, "--model", "rbf"]]
    steps += [["train", *common, "--model", m] for m in [*raw["models"], "rbf"]]
    steps += [["train", *common, "--model", "rbf_ms"], ["evaluate", *common],
              ["export", *common, "--model", "rbf", "--format", "npz"]]
    for step in steps:
        result = koop(*step)
        assert result.exit_code == 0, (step, result.output)
    metrics = json.loads((here / "data" / "oscillator" / "metrics.json").read_text())
    dmd = metrics["models"]["dmd"]["pose_nrmse"]["to_end"]["mean"]
    assert dmd < metrics["models"]["freeze"]["pose_nrmse"]["to_end"]["mean"]
    assert (here / "data" / "oscillator" / "export" / "rbf.npz").is_file()


# --- bad input: one error naming the file and the row or column, exit 2, nothing replaced --


def _break(path: Path, line: int, column: int, value: str) -> None:
    lines = path.read_text().splitlines()
    cells = lines[line - 1].split(",")
    cells[column] = value
    lines[line - 1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")


def _drop_line(path: Path, line: int) -> None:
    lines = path.read_text().splitlines()
    del lines[line - 1]
    path.write_text("\n".join(lines) + "\n")


def _duplicate_time(path: Path) -> None:
    lines = path.read_text().splitlines()
    lines[10] = lines[9].split(",")[0] + "," + ",".join(lines[10].split(",")[1:])
    path.write_text("\n".join(lines) + "\n")


def _time_back(path: Path) -> None:
    lines = path.read_text().splitlines()
    lines[10], lines[11] = lines[11], lines[10]
    path.write_text("\n".join(lines) + "\n")


def _header(path: Path, header: str) -> None:
    lines = path.read_text().splitlines()
    lines[0] = header
    path.write_text("\n".join(lines) + "\n")


def _other_dt(path: Path) -> None:
    lines = path.read_text().splitlines()
    out = [lines[0]]
    for k, row in enumerate(lines[1:]):
        cells = row.split(",")
        cells[0] = repr(2.0 + 2 * DT * k)
        out.append(",".join(cells))
    path.write_text("\n".join(out) + "\n")


BAD_CSV = {
    "nan gap": (lambda p: _break(p, 8, 2, "nan"), ["run006.csv: line 8, column 'vel'",
                                                   "NaN", "gap"]),
    "empty cell": (lambda p: _break(p, 9, 1, ""), ["run006.csv: line 9, column 'pos'"]),
    "not a number": (lambda p: _break(p, 5, 1, "1.2.3"), ["run006.csv: line 5, column "
                                                          "'pos'", "'1.2.3' is not a number"]),
    "duplicate timestamp": (_duplicate_time, ["run006.csv: line 10 and line 11 have the "
                                              "same time 2.08 s", "duplicate timestamp"]),
    "time going back": (_time_back, ["run006.csv: line 12: time", "sort the rows"]),
    "jittered time": (lambda p: _break(p, 20, 0, repr(2.0 + 18.5 * DT)),
                      ["run006.csv: line 20: time step", "jittered", "resample: true"]),
    "other sample interval": (_other_dt, ["run006.csv: line 3: time step 0.02 s is not the "
                                          "sample interval 0.01 s"]),
    "ragged": (lambda p: _drop_line(p, 62), ["run006.csv: 60 samples where the set has 61",
                                             "ragged", "n_steps"]),
    "missing column": (lambda p: _header(p, "time [s],pos [m],speed [m/s],force [N]"),
                       ["run006.csv: no column 'vel'", "speed"]),
    "mismatched units": (lambda p: _header(p, "time [s],pos [mm],vel [m/s],force [N]"),
                         ["run006.csv: column 'pos' is in 'mm' but the params say 'm'"]),
    "time in ms": (lambda p: _header(p, "time [ms],pos [m],vel [m/s],force [N]"),
                   ["run006.csv: column 'time' is in 'ms' but the params say 's'"]),
}


@pytest.mark.parametrize("case", sorted(BAD_CSV))
def test_bad_csv_exit_2_naming_file_and_row_nothing_replaced(here: Path, case: str) -> None:
    write_csv_folder(here / "csv")
    params = write_params(here / "params.yaml", params_dict(entry_block("csv")))
    assert simulate(params).exit_code == 0
    store = here / "data" / "osc" / "trajectories.zarr"
    before = file_digest(store)
    breaker, needles = BAD_CSV[case]
    breaker(here / "csv" / "run006.csv")
    one_error(simulate(params), *needles)
    assert file_digest(store) == before
    assert [p.name for p in store.parent.iterdir() if p.name.startswith(".")] == []


def test_bad_sources_exit_2(here: Path) -> None:
    one_error(simulate(write_params(here / "a.yaml", params_dict(entry_block("nowhere")))),
              "nowhere: not found")
    (here / "empty").mkdir()
    one_error(simulate(write_params(here / "b.yaml", params_dict(entry_block("empty")))),
              "empty: holds no .csv files")
    write_csv_folder(here / "few", n_traj=3)
    one_error(simulate(write_params(here / "c.yaml", params_dict(entry_block("few")))),
              "3 trajectories leave no validation", "val_every")
    (here / "data.bin").write_bytes(b"\0")
    one_error(simulate(write_params(here / "d.yaml", params_dict(entry_block("data.bin")))),
              "data.bin: cannot tell its format", "format")
    (here / "bad.npz").write_bytes(b"not a zip")
    one_error(simulate(write_params(here / "e.yaml", params_dict(entry_block("bad.npz")))),
              "bad.npz: not a readable NPZ file")
    assert not (here / "data").exists()  # no empty entry folder left behind (issue 32)


def test_the_importer_is_a_stage_and_the_system_folder_holds_readers_only() -> None:
    """Issue 33: the import (io, params, artefacts) lives with the stages; nothing under
    systems/recorded imports io, params, stages or typer."""
    import ast

    from koopcli.stages import record_import

    assert callable(record_import.run)
    folder = ROOT / "koopcli" / "systems" / "recorded"
    for path in folder.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for name in names:
                assert not name.startswith(("koopcli.io", "koopcli.params", "koopcli.stages",
                                            "typer")), (path.name, name)


@pytest.mark.parametrize(("meta", "needle"), [
    ({"names": ["pos", "speed"]}, "rec.npz: state_names ['pos', 'speed'] has no state 'vel'"),
    ({"names": ["vel", "pos"]}, "rec.npz: state_names ['vel', 'pos'] has states in another "
                                "order"),
    ({"units": ["mm", "m/s"]}, "rec.npz: state 'pos' is in 'mm' but the params say 'm'"),
])
def test_array_files_with_other_names_or_units_exit_2(here: Path, meta: dict[str, Any],
                                                      needle: str) -> None:
    x, u = oscillator(8, 21)
    path = _array_source(here, "npz", x, u, np.arange(21) * DT, **meta)
    one_error(simulate(write_params(here / "p.yaml", params_dict(entry_block(path)))), needle)


def test_array_file_gaps_and_shapes_exit_2(here: Path) -> None:
    x, u = oscillator(8, 21)
    x[5, 7, 1] = np.nan
    path = _array_source(here, "npz", x, u, np.arange(21) * DT)
    one_error(simulate(write_params(here / "p.yaml", params_dict(entry_block(path)))),
              "rec.npz: trajectory 5: sample 7, column 'vel': missing or NaN")
    np.savez(here / "rec.npz", time=np.arange(21) * DT, x=x[..., :1], u=u[..., None])
    one_error(simulate(write_params(here / "p.yaml", params_dict(entry_block(path)))),
              "rec.npz: x has shape (8, 21, 1)")
    np.savez(here / "rec.npz", time=np.arange(21) * DT, x=x)
    one_error(simulate(write_params(here / "p.yaml", params_dict(entry_block(path)))),
              "rec.npz: no array 'u'")


def test_clean_is_pure_and_names_the_sample() -> None:
    config = RecordedConfig.model_validate(entry_block("x"))
    t = np.arange(5) * DT
    raw = Raw("f", t, np.ones((5, 2)), np.zeros((5, 1)))
    grid, x, u = clean(raw, config, None)
    assert (grid.n_steps, x.shape, u.shape) == (5, (5, 2), (4, 1))
    assert grid.dt == pytest.approx(DT)
    with pytest.raises(RecordedDataError, match="f: sample 3 and sample 4 have the same"):
        clean(Raw("f", np.array([0, 1, 2, 3, 3.0]) * DT, np.ones((5, 2)), None), config, None)


def test_the_stored_params_rebuild_the_system(here: Path) -> None:
    from koopcli.io.artefacts import build_system

    write_csv_folder(here / "csv")
    assert simulate(write_params(here / "p.yaml", params_dict(entry_block("csv")))
                    ).exit_code == 0
    shutil.rmtree(here / "csv")  # the stored params need no source
    data = read_trajectories(here / "data" / "osc" / "trajectories.zarr", "osc")
    sim = build_system(data)
    assert isinstance(sim, Recorded) and sim.state_names == ("pos", "vel")
