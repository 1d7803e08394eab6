"""`koop control` on a tiny peg study with recorded forces, through the CLI: artefacts and
metrics for every controller on the same tasks, repeatable bytes, and the refusals (a force
bound beyond what the models learned, a model without B)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.conftest import koop, output_digests, write_params

TINY_PEG_CONTROL = {
    "task": "peg",
    "models": ["dmd"],
    "n_tasks": 3,
    "run_duration": 0.06,
    "pd_n_tasks": 2,
    "pd_kp": [60.0],
    "pd_kd": [3.0],
    "pd_k_theta": [0.0],
    "ref_n_tasks": 2,
    "ref_horizon": 10,
    "ref_samples": 6,
}


def _raw() -> dict:
    return {
        "seed": 0,
        "systems": {"peg": "peg"},
        "models": ["freeze", "dmd"],
        "rbf_models": [],
        "simulate": {"peg": {"n_train": 8, "n_val": 3, "duration": 0.06,
                             "excitation": {"u_max": [0.3, 0.5], "hold_range": [0.01, 0.03],
                                            "step_multiple": 5}}},
        "train": {"peg": {"stride": 5, "freeze": {}, "dmd": {}}},
        "control": {"peg": {"entry": "peg", **TINY_PEG_CONTROL}},
    }


@pytest.fixture(scope="module")
def peg_study(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("peg_control")
    params = write_params(root / "params.yaml", _raw())
    data = root / "data"
    common = ["--system", "peg", "--params", params, "--data-dir", data]
    for step in (["simulate", *common], *(["train", *common, "--model", m]
                                          for m in ("dmd", "freeze")),
                 ["control", *common]):
        result = koop(*step)
        assert result.exit_code == 0, (step, result.output)
    return params, data


def test_every_controller_runs_the_same_tasks(peg_study: tuple[Path, Path]) -> None:
    _, data = peg_study
    m = json.loads((data / "peg" / "control_metrics.json").read_text())
    assert m["order"] == ["passive", "pd", "koopman_mpc_dmd", "mppi"]
    assert m["schema_version"] == 1
    family = m["comparisons"]["family"]  # dmd is a yardstick and no lifted model runs here
    assert [(c["a"], c["b"], c["contrast"], c["n"]) for c in family] == [
        ("koopman_mpc_dmd", "mppi", "vs ceiling", 2),
        ("koopman_mpc_dmd", m["comparisons"]["family"][1]["b"], "vs best baseline", 3)]
    assert family[1]["b"] in ("passive", "pd")
    for name in m["order"]:
        assert (data / "peg" / "control" / f"{name}.zarr").is_file()
        tasks = [t["task"] for t in m["controllers"][name]["per_task"]]
        assert tasks == ([0, 1] if name == "mppi" else [0, 1, 2])
        s = m["controllers"][name]["subsets"]["all"]
        assert sum(s["outcomes"].values()) == s["n_tasks"]
        assert 0.0 <= s["success"]["low"] <= s["success"]["rate"] <= s["success"]["high"]
        assert s["violations"] == 0
    timing = json.loads((data / "peg" / "timing" / "control.json").read_text())
    assert timing["fingerprint"] == m["fingerprint"]
    assert set(timing["solve_times"]) == set(m["order"])
    assert "solve" not in json.dumps(m["controllers"]).replace("not_solved", "")


def test_control_bytes_repeat(peg_study: tuple[Path, Path], tmp_path: Path) -> None:
    params, data = peg_study
    before = output_digests(data / "peg" / "control", data / "peg" / "control_metrics.json")
    out, metrics = tmp_path / "control", tmp_path / "control_metrics.json"
    result = koop("control", "--system", "peg", "--params", params, "--data-dir", data,
                  "--out-dir", out, "--metrics", metrics)
    assert result.exit_code == 0, result.output
    again = output_digests(out, metrics)
    assert list(before.values()) == list(again.values())


@pytest.mark.parametrize(("change", "needle"), [
    ({"u_max": [0.4, 0.5]}, "control.peg.u_max"),
    ({"models": ["freeze"]}, "has no input matrix B"),
    ({"task": "block"}, "task 'block' does not run on system 'peg'"),
])
def test_bad_peg_control_exits_2(peg_study: tuple[Path, Path], tmp_path: Path,
                                 change: dict, needle: str) -> None:
    _, data = peg_study
    raw = _raw()
    raw["control"]["peg"].update(change)
    if change.get("task") == "block":
        raw["control"]["peg"] = {"entry": "peg", "task": "block"}
    params = write_params(tmp_path / "params.yaml", raw)
    result = koop("control", "--system", "peg", "--params", params, "--data-dir", data,
                  "--out-dir", tmp_path / "c", "--metrics", tmp_path / "m.json")
    assert result.exit_code == 2, result.output
    assert needle in result.stderr, result.stderr
    assert "Traceback" not in result.output


def test_report_section_shows_every_controller(peg_study: tuple[Path, Path]) -> None:
    from koopcli.params import load_params
    from koopcli.report.control import control_section
    from koopcli.report.document import Document

    params, data = peg_study
    doc = Document("t")
    control_section(doc, load_params(params), data, "peg")
    md = doc.to_markdown()
    m = json.loads((data / "peg" / "control_metrics.json").read_text())
    for name in m["order"]:
        assert m["controllers"][name]["label"] in md
    assert doc.n_figures == 2  # the pose traces and the solve times
    assert "stale" not in md
    raw = _raw()
    raw["control"]["peg"]["n_tasks"] = 4
    stale = write_params(data.parent / "stale.yaml", raw)
    doc = Document("t")
    control_section(doc, load_params(stale), data, "peg")
    assert "stale" in doc.to_markdown()
