"""The koop command line: error paths, the fast --help, an end-to-end run of the tiny block
study and of a tiny peg study, and byte-stable artefacts."""

from __future__ import annotations

import csv
import hashlib
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from koopcli.io.artefacts import read_model, read_rbf, read_trajectories

from .conftest import (
    TINY_MODELS,
    TINY_RBF_MODELS,
    Study,
    koop,
    tiny_params_dict,
    write_block_trajectories,
    write_params,
)


def one_error_line(result, *needles: str, n_lines: int | None = 1) -> str:
    """Exit code 2, no traceback, the failure said last on stderr as ``error: ...`` lines
    (``n_lines`` of them; progress notes may come before); returns stderr."""
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)
    lines = result.stderr.strip().splitlines()
    errors = [line for line in lines if line.startswith("error: ")]
    assert errors and lines[-1].startswith("error: "), result.stderr
    if n_lines is not None:
        assert len(errors) == n_lines, result.stderr
    for needle in needles:
        assert needle in result.stderr, (needle, result.stderr)
    return result.stderr


def copy_study(study: Study, tmp_path: Path) -> Study:
    shutil.copytree(study.data, tmp_path / "data")
    params = shutil.copy(study.params, tmp_path / "params.yaml")
    return Study(Path(params), tmp_path / "data", tmp_path / "reports")


def common(study: Study) -> list:
    return ["--params", study.params, "--data-dir", study.data]


# --- help and imports ------------------------------------------------------------------


def test_help_works_and_importing_the_cli_does_not_import_torch() -> None:
    code = "import sys, koopcli.cli; sys.exit(3 if 'torch' in sys.modules else 0)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
    out = subprocess.run(
        [sys.executable, "-m", "koopcli", "--help"], capture_output=True, text=True, check=True
    )
    for command in ("simulate", "cluster-rbf", "train", "evaluate", "eval", "report"):
        assert command in out.stdout
    result = koop("train", "--help")
    assert result.exit_code == 0 and "--model" in result.stdout and "--system" in result.stdout


# --- user errors: exit 2, one `error:` line each, no traceback -------------------------


def test_bad_params_exit_2_naming_the_field(tmp_path: Path) -> None:
    raw = tiny_params_dict()
    raw["simulate"]["block"]["mass"] = -1
    path = write_params(tmp_path / "params.yaml", raw)
    result = koop("simulate", "--params", path, "--data-dir", tmp_path)
    one_error_line(result)
    assert result.stderr.strip() == (
        f"error: {path}: simulate.block.mass: Input should be greater than 0 (got -1)"
    )
    assert not (tmp_path / "block").exists()


def test_every_bad_field_is_its_own_error_line(tmp_path: Path) -> None:
    raw = tiny_params_dict()
    raw["train"]["block"]["knn"]["kk"] = 1
    raw["models"].append("rbf")
    path = write_params(tmp_path / "params.yaml", raw)
    err = one_error_line(koop("simulate", "--params", path), n_lines=2)
    assert "list it under rbf_models" in err


def test_params_file_errors(tmp_path: Path) -> None:
    one_error_line(koop("simulate", "--params", tmp_path / "none.yaml"), "params file not found")
    one_error_line(koop("simulate", "--params", tmp_path), "is a directory")
    broken = tmp_path / "broken.yaml"
    broken.write_text("seed: [1,\n")
    err = one_error_line(koop("report", "--params", broken), "not valid YAML")
    assert len(err.strip().splitlines()) == 1


def test_unknown_entry_and_model_name_the_choices(tiny_params: Path) -> None:
    one_error_line(
        koop("simulate", "--system", "cube", "--params", tiny_params),
        "--system: 'cube' is not a study entry; choose one of ['block']",
    )
    for command in ("evaluate", "eval", "train", "cluster-rbf"):
        one_error_line(
            koop(command, "--system", "peg", "--params", tiny_params), "'peg' is not a study entry"
        )
    one_error_line(
        koop("train", "--model", "gp", "--params", tiny_params),
        "--model: 'gp' is not in the study; choose one of ['freeze', 'dmd', 'knn', 'poly', "
        "'rbf', 'rbf_uniform']",
    )
    # a model of the registry that this study does not list
    one_error_line(koop("train", "--model", "dkn", "--params", tiny_params), "'dkn'")


def test_unknown_names_suggest_the_closest(tiny_params: Path) -> None:
    one_error_line(koop("simulate", "--system", "blok", "--params", tiny_params),
                   "choose one of ['block']; did you mean 'block'?")
    one_error_line(koop("train", "--model", "rbf_unifrom", "--params", tiny_params),
                   "did you mean 'rbf_uniform'?")
    one_error_line(koop("params", "--params", tiny_params, "train.block.rbff"),
                   "did you mean 'rbf'?")
    one_error_line(koop("params", "--params", tiny_params, "trian"), "did you mean 'train'?")


def test_cluster_rbf_for_a_model_without_rbfs(tmp_path: Path, tiny_params: Path) -> None:
    result = koop("cluster-rbf", "--model", "dmd", "--params", tiny_params, "--data-dir", tmp_path)
    one_error_line(result, "cluster_rbf.block.dmd: missing", "rbf_models")


def test_missing_artefacts_name_the_path_and_the_command(tmp_path: Path, tiny_params: Path) -> None:
    """The suggested command carries the --params and --data-dir the user gave (issue 32)."""
    args = ["--params", tiny_params, "--data-dir", tmp_path]
    given = f"--params {tiny_params} --data-dir {tmp_path}"
    one_error_line(
        koop("cluster-rbf", *args),
        f"{tmp_path / 'block' / 'trajectories.zarr'}: not found; run `koop simulate --system "
        f"block {given}` first",
    )
    assert koop("simulate", *args).exit_code == 0
    one_error_line(
        koop("train", "--model", "rbf_uniform", *args),
        f"{tmp_path / 'block' / 'rbf' / 'rbf_uniform.zarr'}: not found; run `koop cluster-rbf "
        f"--system block --model rbf_uniform {given}` first",
    )
    one_error_line(
        koop("evaluate", *args),
        f"{tmp_path / 'block' / 'models' / 'freeze.zarr'}: not found; run `koop train "
        f"--system block --model freeze {given}` first",
    )


def test_a_suggested_command_repeats_only_the_options_given(tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch
                                                           ) -> None:
    from koopcli.errors import COMMAND_OPTIONS, koop_command

    monkeypatch.chdir(tmp_path)
    write_params(tmp_path / "params.yaml", tiny_params_dict())
    one_error_line(koop("cluster-rbf"), "run `koop simulate --system block` first")
    one_error_line(koop("cluster-rbf", "--data-dir", "my data"),
                   "run `koop simulate --system block --data-dir 'my data'` first")
    assert COMMAND_OPTIONS.get() == ()  # reset after the command
    assert koop_command("train", "--system", "peg") == "`koop train --system peg`"


def test_a_failed_command_leaves_no_folder_behind(tmp_path: Path, tiny_params: Path) -> None:
    """A first run into a new data dir that fails removes the folders it made (issue 32)."""
    data = tmp_path / "new" / "data"
    one_error_line(koop("cluster-rbf", "--params", tiny_params, "--data-dir", data), "not found")
    assert not (tmp_path / "new").exists()


def test_data_dir_that_is_a_file_exit_2(tmp_path: Path, tiny_params: Path) -> None:
    blocker = tmp_path / "data"
    blocker.write_text("not a folder")
    one_error_line(koop("simulate", "--params", tiny_params, "--data-dir", blocker))
    assert blocker.read_text() == "not a folder"


def test_bad_peg_physics_exit_2(tmp_path: Path) -> None:
    raw = tiny_params_dict()
    raw["systems"] = {"peg": "peg"}
    raw["simulate"] = {"peg": {"clearance": -0.001, "chamfer_angle_deg": 95}}
    raw["cluster_rbf"] = {"peg": raw["cluster_rbf"]["block"]}
    raw["train"] = {"peg": raw["train"]["block"]}
    path = write_params(tmp_path / "params.yaml", raw)
    one_error_line(
        koop("simulate", "--system", "peg", "--params", path),
        "simulate.peg.clearance",
        "simulate.peg.chamfer_angle_deg",
        n_lines=None,
    )


# --- koop params and koop list: what each key means -----------------------------------

ROOT = Path(__file__).resolve().parents[1]


def test_params_prints_each_key_with_its_description_as_yaml(tiny_params: Path) -> None:
    import yaml

    from koopcli.params import load_params

    result = koop("params", "--params", tiny_params, "train.block.rbf")
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert "ridge: 1.0e-08" in lines
    ridge = lines.index("ridge: 1.0e-08")
    assert lines[ridge - 1].startswith("# ") and "Tikhonov" in result.stdout
    resolved = load_params(tiny_params).resolved()
    assert yaml.safe_load(result.stdout) == resolved["train"]["block"]["rbf"]
    every = koop("params", "--params", tiny_params)
    assert yaml.safe_load(every.stdout) == resolved
    assert "# output sample interval, s" in every.stdout        # units from the code
    assert "# model step = stride x simulate.block.dt" in every.stdout


def test_params_names_the_state_of_each_entry_of_a_vector_weight() -> None:
    result = koop("params", "--params", ROOT / "params.yaml", "control.peg_u")
    assert result.exit_code == 0, result.output
    out = result.stdout.splitlines()
    q = out.index("q:")
    labels = [line.split("#")[1].strip() for line in out[q + 1:q + 7]]
    assert labels == ["x", "y - y_ref", "theta", "xdot", "ydot", "thetadot"]
    r = out.index("r_input:")
    assert [line.split("#")[1].strip() for line in out[r + 1:r + 3]] == ["Fx", "Fy"]


def test_params_of_a_recorded_entry_shows_its_path(tmp_path: Path) -> None:
    raw = tiny_params_dict()
    raw["systems"] = {"osc": "recorded"}
    raw["simulate"] = {"osc": {"path": "recordings/osc", "states": ["q"], "units": ["m"]}}
    raw["cluster_rbf"] = {"osc": raw["cluster_rbf"]["block"]}
    raw["train"] = {"osc": raw["train"]["block"]}
    params = write_params(tmp_path / "params.yaml", raw)
    result = koop("params", "--params", params, "simulate.osc")
    assert result.exit_code == 0, result.output
    assert "path: recordings/osc" in result.stdout.splitlines()


def test_list_prints_plain_one_line_descriptions() -> None:
    result = koop("list", "--params", ROOT / "params.yaml")
    assert result.exit_code == 0, result.output
    assert "A peg dropped onto a chamfered hole." in result.stdout
    # the control tasks each system provides, and the study's control blocks
    assert "Insert the peg upright from a start on the chamfer" in result.stdout
    assert "peg_u_contact (peg_contact on peg_u)" in result.stdout
    assert "module docstring" not in result.stdout
    for line in result.stdout.splitlines():
        assert ":class:" not in line and "``" not in line and ":func:" not in line, line
    rows = [line for line in result.stdout.splitlines() if line.startswith("  ")]
    starts = {len(line) - len(line[2:].lstrip()) + len(line[2:].split()[0]) for line in rows}
    assert all(line[2:].split()[0] for line in rows) and len(starts) > 0


# --- the whole tiny study ----------------------------------------------------------------


def test_end_to_end_metrics_curves_and_report(tiny_study: Study) -> None:
    data = tiny_study.data / "block"
    metrics = json.loads((data / "metrics.json").read_text())
    every = TINY_MODELS + TINY_RBF_MODELS
    assert list(metrics["models"]) == every
    assert metrics["n_val"] == 4 and metrics["n_steps"] == 100
    assert metrics["horizons"] == ["h10", "h50", "to_end"]
    assert metrics["pose_states"] == ["x", "xdot"]   # the block also reports its velocity
    for name in every:
        block = metrics["models"][name]
        to_end = block["pose_nrmse"]["to_end"]
        assert to_end["mean"] is not None and to_end["mean"] >= 0
        assert to_end["ci_low"] <= to_end["mean"] <= to_end["ci_high"]
        assert to_end["n_drops"] == 4 and to_end["n_diverged"] == 0
        assert set(block["phases"]) == {"sticking", "sliding"}
        assert block["pose_units"] == {"x": "mm", "xdot": "m/s"}
        rows = list(csv.DictReader((data / "curves" / f"{name}.csv").open()))
        assert len(rows) == 101 and rows[0]["step"] == "0"
        assert float(rows[0]["pose_nrmse_mean"]) == pytest.approx(0.0, abs=1e-12) or (
            name == "knn"  # the neighbours' mean does not start at x0
        )
        assert (data / "plots" / f"{name}_train.csv").is_file()
        assert (data / "timing" / f"train-{name}.json").is_file()
    assert metrics["models"]["freeze"]["n_lift"] == 2
    assert metrics["models"]["dmd"]["n_lift"] == 3
    assert metrics["models"]["rbf"]["n_lift"] == 2 + 1 + 12
    assert metrics["models"]["knn"]["n_lift"] is None
    # the models beat holding the initial state
    freeze = metrics["models"]["freeze"]["pose_nrmse"]["to_end"]["mean"]
    assert metrics["models"]["rbf"]["pose_nrmse"]["to_end"]["mean"] < freeze
    comps = metrics["comparisons"]["to_end"]
    assert isinstance(comps, list) and len(comps) == len(every) * (len(every) - 1) // 2
    assert {(c["model_a"], c["model_b"]) for c in comps} >= {
        ("freeze", "dmd"),
        ("rbf", "rbf_uniform"),
    }
    assert set(metrics["comparisons"]) == {"h10", "h50", "to_end"}

    html = (tiny_study.reports / "report.html").read_text()
    assert html.count('src="data:image/png;base64,') >= 5
    assert not re.search(r'(src|href)="(?!data:|#)', html), "the report fetches a file"
    md = (tiny_study.reports / "report.md").read_text()
    assert "| model |" in md and "rbf_uniform" in md


def test_artefacts_hold_what_the_stages_promise(tiny_study: Study) -> None:
    data = tiny_study.data
    traj = read_trajectories(data / "block" / "trajectories.zarr", "block")
    assert traj.train.x.shape == (10, 101, 2) and traj.val.x.shape == (4, 101, 2)
    assert set(traj.val.per_trajectory) >= {"task_end", "eval_end", "left_domain"}
    np.testing.assert_array_equal(traj.val.per_trajectory["task_end"], 100)
    rbf = read_rbf(data / "block" / "rbf" / "rbf_uniform.zarr", "block", "rbf_uniform")
    assert rbf.attrs["params"]["placement"] == "uniform" and rbf.members[0].n_rbf == 12
    model = read_model(data / "block" / "models" / "rbf.zarr", "block", "rbf")
    assert model.attrs["inputs"]["trajectories"] == traj.fingerprint
    assert (
        model.attrs["inputs"]["rbf"]
        == read_rbf(data / "block" / "rbf" / "rbf.zarr", "block", "rbf").fingerprint
    )
    assert model.attrs["stride"] == 1 and model.attrs["dt_model"] == pytest.approx(0.01)


def test_report_without_evaluations_says_what_is_missing(tmp_path: Path, tiny_params: Path) -> None:
    """Nothing evaluated: exit 2 naming what to run (issue 32), nothing written."""
    data, out = tmp_path / "data", tmp_path / "r"
    result = koop("report", "--params", tiny_params, "--data-dir", data, "--out-dir", out)
    one_error_line(result, "nothing to report", "koop evaluate --system block")
    assert not (out / "report.md").exists()
    assert koop("simulate", "--params", tiny_params, "--data-dir", data).exit_code == 0
    result = koop("report", "--params", tiny_params, "--data-dir", data, "--out-dir", out)
    one_error_line(result, "nothing to report")


# --- stale and corrupt artefacts --------------------------------------------------------


def test_model_of_other_data_is_stale(tiny_study: Study, tmp_path: Path) -> None:
    study = copy_study(tiny_study, tmp_path)
    raw = tiny_params_dict()
    raw["seed"] = 1
    write_params(study.params, raw)
    assert koop("simulate", *common(study)).exit_code == 0
    one_error_line(koop("evaluate", *common(study)), "stale")
    one_error_line(koop("train", "--model", "rbf", *common(study)), "stale")


def test_model_of_other_params_is_stale(tiny_study: Study, tmp_path: Path) -> None:
    study = copy_study(tiny_study, tmp_path)
    raw = tiny_params_dict()
    raw["train"]["block"]["knn"]["k"] = 3
    write_params(study.params, raw)
    one_error_line(
        koop("evaluate", *common(study)),
        "knn.zarr: stale",
        f"rerun `koop train --system block --model knn --params {study.params} --data-dir "
        f"{study.data}`",
    )
    assert koop("train", "--model", "knn", *common(study)).exit_code == 0
    assert koop("evaluate", *common(study)).exit_code == 0


def test_horizon_longer_than_the_rollout_exit_2(tiny_study: Study, tmp_path: Path) -> None:
    study = copy_study(tiny_study, tmp_path)
    (study.data / "block" / "metrics.json").unlink()
    raw = tiny_params_dict()
    raw["evaluate"]["horizons"] = [10, 500]
    write_params(study.params, raw)
    one_error_line(
        koop("evaluate", *common(study)), "evaluate.horizons: [500] exceed the 100 model steps"
    )
    assert not (study.data / "block" / "metrics.json").exists()


def test_corrupt_model_attributes_exit_2(tiny_study: Study, tmp_path: Path) -> None:
    import zarr

    study = copy_study(tiny_study, tmp_path)
    from .conftest import as_folder

    group = zarr.open_group(str(as_folder(study.data / "block" / "models" / "poly.zarr")),
                            mode="r+")
    del group.attrs["stride"]
    one_error_line(
        koop("evaluate", *common(study)),
        "poly.zarr: has no attribute 'stride'; rerun `koop train --system block --model poly "
        f"--params {study.params} --data-dir {study.data}`",
    )


def test_rbf_set_of_another_model_is_refused(tiny_study: Study, tmp_path: Path) -> None:
    study = copy_study(tiny_study, tmp_path)
    other = study.data / "block" / "rbf" / "rbf_uniform.zarr"
    one_error_line(
        koop(
            "train", "--model", "rbf", "--rbf", other, "--out", tmp_path / "m.zarr", *common(study)
        ),
        "holds model 'rbf_uniform', not 'rbf'",
    )


# --- byte-stable artefacts ----------------------------------------------------------------


def tree_digest(path: Path) -> dict[str, str]:
    """sha256 of every member of packed artefact ``path`` by name, and of the whole file
    (so the packing itself must be byte-stable too)."""
    import zipfile

    assert path.is_file() and zipfile.is_zipfile(path), f"{path} is not a packed artefact"
    with zipfile.ZipFile(path) as archive:
        digests = {name: hashlib.sha256(archive.read(name)).hexdigest()
                   for name in sorted(archive.namelist())}
    return {**digests, "<packed file>": hashlib.sha256(path.read_bytes()).hexdigest()}


def test_stages_write_byte_identical_artefacts(tiny_study: Study, tmp_path: Path) -> None:
    args = common(tiny_study)
    data = tiny_study.data / "block"
    traj = data / "trajectories.zarr"
    for name in ("a", "b"):
        assert koop("simulate", *args, "--out", tmp_path / name / "t.zarr").exit_code == 0
        assert (
            koop(
                "cluster-rbf",
                *args,
                "--model",
                "rbf",
                "--trajectories",
                traj,
                "--out",
                tmp_path / name / "rbf.zarr",
            ).exit_code
            == 0
        )
        result = koop(
            "train",
            *args,
            "--model",
            "rbf",
            "--trajectories",
            traj,
            "--rbf",
            data / "rbf" / "rbf.zarr",
            "--out",
            tmp_path / name / "m.zarr",
            "--history",
            tmp_path / name / "h.csv",
        )
        assert result.exit_code == 0, result.output
    for artefact, original in (
        ("t.zarr", traj),
        ("rbf.zarr", data / "rbf" / "rbf.zarr"),
        ("m.zarr", data / "models" / "rbf.zarr"),
    ):
        a, b = tree_digest(tmp_path / "a" / artefact), tree_digest(tmp_path / "b" / artefact)
        assert len(a) >= 2 and a == b, artefact
        assert tree_digest(original) == a, f"{artefact} depends on where it was written"
    # and nothing but the artefact was left beside it (no temporaries, no checkpoints)
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == [
        "h.csv",
        "m.zarr",
        "rbf.zarr",
        "t.zarr",
    ]


# --- a tiny peg study ---------------------------------------------------------------------


def peg_params_dict() -> dict:
    return {
        "seed": 0,
        "systems": {"peg": "peg"},
        "models": ["freeze", "dmd"],
        "rbf_models": ["rbf"],
        "simulate": {"peg": {"n_train": 6, "n_val": 3, "duration": 0.2, "dt": 1e-4}},
        "cluster_rbf": {
            "peg": {
                "rbf": {"n_centers": 6, "eps": "nearest", "placement": "contact",
                        "kmeans_n_init": 1, "replicates": 2}
            }
        },
        "train": {"peg": {"stride": 5, "freeze": {}, "dmd": {}, "rbf": {"ridge": 1e-8}}},
        "evaluate": {"horizons": [10, 50], "n_boot": 200},
        "report": {"n_examples": 1},
    }


def test_peg_runs_the_same_pipeline(tmp_path: Path) -> None:
    params = write_params(tmp_path / "params.yaml", peg_params_dict())
    data, reports = tmp_path / "data", tmp_path / "reports"
    from .conftest import run_study

    run_study(params, data, reports, entry="peg")
    traj = read_trajectories(data / "peg" / "trajectories.zarr", "peg")
    assert traj.train.per_sample["contact"].dtype == np.int8
    assert traj.val.per_trajectory["inserted"].dtype == bool
    assert "peg_width" in traj.attrs["system_attrs"]
    end = traj.val.per_trajectory["task_end"]
    first = traj.val.per_trajectory["first_two_point"]
    assert np.all(traj.val.per_trajectory["eval_end"] <= end)
    assert np.all((first < 0) | (end <= first + 50))  # 5 ms settle at dt 0.1 ms
    rbf = read_rbf(data / "peg" / "rbf" / "rbf.zarr", "peg", "rbf")
    assert len(rbf.members) == 2  # one RBF set per replicate ...
    assert not np.array_equal(rbf.members[0].centers, rbf.members[1].centers)
    model = read_model(data / "peg" / "models" / "rbf.zarr", "peg", "rbf")
    assert len(model.members) == 2  # ... and one fitted member per RBF set
    metrics = json.loads((data / "peg" / "metrics.json").read_text())
    assert metrics["dt_model"] == pytest.approx(5e-4)
    assert metrics["pose_states"] == ["x", "y", "theta"]
    rbf_metrics = metrics["models"]["rbf"]
    assert rbf_metrics["n_members"] == 2
    assert set(rbf_metrics["phases"]) == {"free_flight", "in_contact", "after_first_impact"}
    outcomes = rbf_metrics["outcomes"]
    assert outcomes["classes"] == ["inserted", "wedged", "not_inserted"]
    assert sum(map(sum, outcomes["confusion"])) == 3
    assert set(rbf_metrics["pose_units"].values()) == {"mm", "deg"}
    html = (reports / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 6


def test_more_rbf_centres_than_samples_exit_2(tiny_study: Study, tmp_path: Path) -> None:
    study = copy_study(tiny_study, tmp_path)
    raw = tiny_params_dict()
    raw["cluster_rbf"]["block"]["rbf"]["n_centers"] = 5000
    write_params(study.params, raw)
    one_error_line(
        koop("cluster-rbf", "--model", "rbf", *common(study)),
        "cluster_rbf.block.rbf: n_centers=5000 is more than the 1010 samples",
    )
    # the RBF set that was there is left as it was
    assert read_rbf(study.data / "block" / "rbf" / "rbf.zarr", "block", "rbf").members


def test_stride_longer_than_every_task_window_exit_2(tmp_path: Path) -> None:
    from koopcli.io.artefacts import Split
    from koopcli.params import parse_params

    raw = tiny_params_dict()
    raw["train"]["block"]["stride"] = 5
    raw["simulate"]["block"] = {"n_train": 4, "n_val": 4, "duration": 0.4, "dt": 0.01}
    params = write_params(tmp_path / "params.yaml", raw)
    t = np.arange(41) * 0.01
    x = np.random.default_rng(0).normal(size=(4, 41, 2))
    split = Split(t, x, per_trajectory={"task_end": np.full(4, 3), "eval_end": np.full(4, 3)})
    path = tmp_path / "data" / "block" / "trajectories.zarr"
    write_block_trajectories(path, split, split, parse_params(raw))
    result = koop("train", "--model", "dmd", "--params", params, "--data-dir", tmp_path / "data")
    one_error_line(result, "train.block.stride")
