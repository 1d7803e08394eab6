"""The koop command line: error paths, the fast --help and an end-to-end run."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from koopcli.cli import app
from koopcli.io.artefacts import read_trajectories

from .conftest import tiny_params_dict

runner = CliRunner()


def koop(*args: str):
    return runner.invoke(app, list(args))


def test_help_does_not_import_torch() -> None:
    code = "import sys, koopcli.cli; sys.exit(3 if 'torch' in sys.modules else 0)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
    out = subprocess.run(
        [sys.executable, "-m", "koopcli", "--help"], capture_output=True, text=True, check=True
    )
    for command in ("simulate", "cluster-rbf", "train", "evaluate", "eval", "report"):
        assert command in out.stdout


def test_bad_params_exit_2_naming_the_field(tmp_path: Path) -> None:
    raw = tiny_params_dict()
    raw["simulate"]["block"]["mass"] = -1
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(raw))
    result = koop("simulate", "--params", str(path), "--data-dir", str(tmp_path))
    assert result.exit_code == 2
    assert result.stderr.strip() == (
        f"error: {path}: simulate.block.mass: Input should be greater than 0 (got -1)"
    )
    assert "Traceback" not in result.output
    assert not (tmp_path / "block").exists()


def test_missing_params_file_and_unknown_names(tmp_path: Path, tiny_params: Path) -> None:
    result = koop("simulate", "--params", str(tmp_path / "none.yaml"))
    assert result.exit_code == 2 and "params file not found" in result.stderr
    result = koop("simulate", "--system", "cube", "--params", str(tiny_params))
    assert result.exit_code == 2 and "unknown system 'cube'" in result.stderr
    result = koop("train", "--model", "gp", "--params", str(tiny_params))
    assert result.exit_code == 2 and "unknown model 'gp'" in result.stderr


def test_missing_artefact_exit_2_naming_path_and_stage(tmp_path: Path, tiny_params: Path) -> None:
    result = koop("cluster-rbf", "--params", str(tiny_params), "--data-dir", str(tmp_path))
    assert result.exit_code == 2
    assert "trajectories.zarr: not found; run `koop simulate --system block` first" in (
        result.stderr
    )


def run_pipeline(params: Path, data: Path, reports: Path) -> None:
    common = ["--params", str(params), "--data-dir", str(data)]
    steps = [
        ["simulate", *common],
        ["cluster-rbf", *common],
        ["train", "--model", "rbf", *common],
        ["train", "--model", "rbf_uniform", *common],
        ["evaluate", "--model", "rbf", *common],
        ["eval", "--model", "rbf_uniform", *common],
        ["report", "--params", str(params), "--data-dir", str(data), "--out-dir", str(reports)],
    ]
    for step in steps:
        result = koop(*step)
        assert result.exit_code == 0, (step, result.output)


def test_end_to_end_smoke(tmp_path: Path, tiny_params: Path) -> None:
    data, reports = tmp_path / "data", tmp_path / "reports"
    run_pipeline(tiny_params, data, reports)
    metrics = json.loads((data / "block" / "metrics" / "rbf.json").read_text())
    assert metrics["n_trajectories"] == 4 and metrics["n_lift"] == 22
    assert 0 <= metrics["horizons"]["10"]["nrmse"] < 1
    assert metrics["horizons"]["10"]["ci_low"] <= metrics["horizons"]["10"]["nrmse"]
    assert set(metrics["phases"]) == {"sticking", "sliding"}
    csv = (data / "block" / "plots" / "rbf.csv").read_text().splitlines()
    assert csv[0].startswith("step,nrmse_mean,nrmse_ci_low,nrmse_ci_high")
    assert len(csv) == 1 + 101
    html = (reports / "report.html").read_text()
    assert html.count('src="data:image/png;base64,') >= 5
    # nothing fetched from outside the file
    assert not re.search(r'(src|href)="(?!data:)', html)
    assert "http://" not in html and "https://" not in html
    md = (reports / "report.md").read_text()
    assert "| model |" in md and "rbf_uniform" in md


def test_seeded_stages_repeat_exactly(tmp_path: Path, tiny_params: Path) -> None:
    for name in ("a", "b"):
        assert (
            koop(
                "simulate", "--params", str(tiny_params), "--data-dir", str(tmp_path / name)
            ).exit_code
            == 0
        )
    xa = read_trajectories(tmp_path / "a" / "block" / "trajectories.zarr", "block").train.x
    xb = read_trajectories(tmp_path / "b" / "block" / "trajectories.zarr", "block").train.x
    np.testing.assert_array_equal(xa, xb)


def test_stale_model_is_refused(tmp_path: Path, tiny_params: Path) -> None:
    data = tmp_path / "data"
    common = ["--params", str(tiny_params), "--data-dir", str(data)]
    for step in (["simulate"], ["cluster-rbf"], ["train"]):
        assert koop(*step, *common).exit_code == 0
    raw = tiny_params_dict()
    raw["seed"] = 1
    tiny_params.write_text(yaml.safe_dump(raw))
    assert koop("simulate", *common).exit_code == 0
    result = koop("evaluate", *common)
    assert result.exit_code == 2 and "stale" in result.stderr


def test_report_lists_missing_models(tmp_path: Path, tiny_params: Path) -> None:
    data = tmp_path / "data"
    assert koop("simulate", "--params", str(tiny_params), "--data-dir", str(data)).exit_code == 0
    result = koop(
        "report",
        "--params",
        str(tiny_params),
        "--data-dir",
        str(data),
        "--out-dir",
        str(tmp_path / "r"),
    )
    assert result.exit_code == 0, result.output
    md = (tmp_path / "r" / "report.md").read_text()
    assert "missing model" in md and "not evaluated yet" in md


def test_peg_runs_the_same_pipeline(tmp_path: Path) -> None:
    raw = tiny_params_dict()
    raw["systems"] = ["peg"]
    raw["models"] = ["rbf"]
    raw["simulate"] = {"peg": {"n_train": 6, "n_val": 3, "duration": 0.1, "dt": 1e-4}}
    raw["cluster_rbf"] = {"peg": {"n_centers": 15, "n_centers_combined": 5, "kmeans_n_init": 1}}
    raw["train"] = {"device": "cpu", "peg": {"stride": 5}}
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(raw))
    data = tmp_path / "data"
    common = ["--system", "peg", "--params", str(params), "--data-dir", str(data)]
    for step in (["simulate"], ["cluster-rbf"], ["train"], ["evaluate"]):
        result = koop(*step, *common)
        assert result.exit_code == 0, (step, result.output)
    traj = read_trajectories(data / "peg" / "trajectories.zarr", "peg")
    assert traj.train.per_sample["contact"].dtype == np.int8
    assert traj.val.per_trajectory["inserted"].dtype == bool
    assert "peg_width" in traj.attrs["system_attrs"]
    metrics = json.loads((data / "peg" / "metrics" / "rbf.json").read_text())
    assert metrics["n_steps"] == 200 and metrics["dt_model"] == pytest.approx(5e-4)
    assert set(metrics["phases"]) == {"free_flight", "in_contact", "after_first_impact"}
    assert sum(metrics["outcomes"]["confusion"].values()) == 3
    result = koop(
        "report", "--params", str(params), "--data-dir", str(data), "--out-dir", str(tmp_path / "r")
    )
    assert result.exit_code == 0, result.output
    assert (tmp_path / "r" / "report.html").read_text().count("data:image/png;base64,") >= 6


def test_bad_peg_physics_exit_2(tmp_path: Path) -> None:
    raw = tiny_params_dict()
    raw["systems"] = ["peg"]
    raw["simulate"] = {"peg": {"clearance": -0.001, "chamfer_angle_deg": 95}}
    raw["cluster_rbf"] = {"peg": {}}
    raw["train"] = {"peg": {}}
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(raw))
    result = koop("simulate", "--system", "peg", "--params", str(params))
    assert result.exit_code == 2
    assert "simulate.peg.clearance" in result.stderr
    assert "simulate.peg.chamfer_angle_deg" in result.stderr


def test_data_dir_that_is_a_file_exit_2(tmp_path: Path, tiny_params: Path) -> None:
    blocker = tmp_path / "data"
    blocker.write_text("not a folder")
    result = koop("simulate", "--params", str(tiny_params), "--data-dir", str(blocker))
    assert result.exit_code == 2
    assert result.stderr.startswith("error: ") and "Traceback" not in result.output
    assert blocker.read_text() == "not a folder"


def test_horizon_longer_than_the_rollout_exit_2(tmp_path: Path, tiny_params: Path) -> None:
    data = tmp_path / "data"
    common = ["--params", str(tiny_params), "--data-dir", str(data)]
    for step in (["simulate"], ["cluster-rbf"], ["train"]):
        assert koop(*step, *common).exit_code == 0
    raw = tiny_params_dict()
    raw["evaluate"]["horizons"] = [10, 500]
    tiny_params.write_text(yaml.safe_dump(raw))
    result = koop("evaluate", *common)
    assert result.exit_code == 2
    assert "evaluate.horizons: [500] exceed the 100 model steps" in result.stderr
    assert not (data / "block" / "metrics" / "rbf.json").exists()


def test_corrupt_model_attributes_exit_2(tmp_path: Path, tiny_params: Path) -> None:
    import zarr

    data = tmp_path / "data"
    common = ["--params", str(tiny_params), "--data-dir", str(data)]
    for step in (["simulate"], ["cluster-rbf"], ["train"]):
        assert koop(*step, *common).exit_code == 0
    group = zarr.open_group(str(data / "block" / "models" / "rbf.zarr"), mode="r+")
    del group.attrs["stride"]
    result = koop("evaluate", *common)
    assert result.exit_code == 2
    assert "rbf.zarr: has no attribute 'stride'; rerun `koop train" in result.stderr
