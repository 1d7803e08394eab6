"""The `koop control` stage on a tiny block study with recorded inputs, through the CLI:
artefacts, repeatable bytes, refusals (stale or input-blind models, bad params) and the
report section."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import yaml

from tests.conftest import koop, output_digests, tiny_params_dict, write_params

TINY_CONTROL = {
    "models": ["rbf", "dmd"],
    "horizon": 10,
    "pid_kp": [20, 50],
    "pid_ki": [0, 10],
    "pid_kd": [3],
    "pid_n_tasks": 2,
    "nmpc_maxiter": 8,
    "n_tasks": 4,
    "n_inside": 2,
    "run_duration": 0.3,
}


def _raw() -> dict:
    raw = tiny_params_dict()
    raw["rbf_models"] = ["rbf"]
    raw["models"] = ["freeze", "dmd"]
    raw["simulate"]["block"].update(n_train=12, excitation={"u_max": [9.81]})
    del raw["cluster_rbf"]["block"]["rbf_uniform"]
    for name in ("rbf_uniform", "knn", "poly"):
        del raw["train"]["block"][name]
    raw["control"] = {"block": {"entry": "block", **TINY_CONTROL}}
    return raw


@pytest.fixture(scope="module")
def control_study(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("control")
    params = write_params(root / "params.yaml", _raw())
    data = root / "data"
    common = ["--system", "block", "--params", params, "--data-dir", data]
    for step in (["simulate", *common], ["cluster-rbf", *common, "--model", "rbf"],
                 *(["train", *common, "--model", m] for m in ("rbf", "dmd", "freeze")),
                 ["control", *common]):
        result = koop(*step)
        assert result.exit_code == 0, (step, result.output)
    return params, data


def test_artefacts_and_metrics(control_study: tuple[Path, Path]) -> None:
    _, data = control_study
    from koopcli.io.store import open_group

    names = {"koopman_mpc_rbf", "koopman_mpc_dmd", "pid", "nmpc"}
    for name in names:
        art = open_group(data / "block" / "control" / f"{name}.zarr", "control", "koop control")
        assert art.array("states").shape == (4, 31, 2)
        assert art.array("inputs").shape == (4, 30)
        assert art.array("targets").shape == (4,)
        assert art.array("starts").shape == (4, 2)
    m = json.loads((data / "block" / "control_metrics.json").read_text())
    assert set(m["controllers"]) == names
    for block in m["controllers"].values():
        for subset in ("all", "inside", "outside"):
            s = block["subsets"][subset]
            assert {"rms_error", "final_error", "settle_time_median", "violations",
                    "success"} <= set(s)
            assert 0 <= s["success"]["low"] <= s["success"]["rate"] <= s["success"]["high"] <= 1
        assert block["subsets"]["all"]["violations"] == 0
    assert m["models"]["rbf"]["open_loop"]["rms_x_to_horizon_m"] > 0
    assert m["models"]["rbf"]["n_lift"] == 15 and m["models"]["dmd"]["n_lift"] == 3
    assert m["task"] == "block" and m["schema_version"] == 1
    assert m["order"] == ["koopman_mpc_rbf", "koopman_mpc_dmd", "pid", "nmpc"]
    family = m["comparisons"]["family"]
    assert [(c["a"], c["b"], c["contrast"]) for c in family] == [
        ("koopman_mpc_rbf", "nmpc", "vs ceiling"), ("koopman_mpc_rbf", "pid", "vs best baseline"),
        ("koopman_mpc_dmd", "nmpc", "vs ceiling"), ("koopman_mpc_dmd", "pid", "vs best baseline"),
        ("koopman_mpc_dmd", "koopman_mpc_rbf", "yardstick vs best lifted")]
    for c in family:  # dmd (no lift) against rbf: Holm over the five
        assert c["n"] == 4 and c["family_size"] == 5 and c["p_value"] <= c["p_holm"] <= 1
    assert len(m["comparisons"]["all_pairs"]) == 6
    from koopcli.control_schema import load_control_metrics

    typed = load_control_metrics(data / "block" / "control_metrics.json")
    assert typed.ceiling() == "nmpc" and typed.names("model") == m["order"][:2]
    assert typed.headline()[2].startswith("pid success ") and " mm" in typed.headline()[2]
    assert "median_s" not in json.dumps(m)  # no wall times in a DVC output
    timing = json.loads((data / "block" / "timing" / "control.json").read_text())
    assert timing["solve_times"]["koopman_mpc_rbf"]["median_s"] > 0
    assert sum(timing["solve_times"]["nmpc"]["hist_counts"]) == 4 * 30


def test_rerun_is_byte_identical(control_study: tuple[Path, Path], tmp_path: Path) -> None:
    params, data = control_study
    before = output_digests(data / "block" / "control", data / "block" / "control_metrics.json")
    out, metrics = tmp_path / "control", tmp_path / "control_metrics.json"
    result = koop("control", "-s", "block", "--params", params, "--data-dir", data,
                  "--out-dir", out,
                  "--metrics", metrics)
    assert result.exit_code == 0, result.output
    assert output_digests(out, metrics) == before


def test_stale_model_refused(control_study: tuple[Path, Path], tmp_path: Path) -> None:
    params, data = control_study
    raw = yaml.safe_load(params.read_text())
    raw["train"]["block"]["rbf"]["ridge"] = 1e-6
    other = write_params(tmp_path / "params.yaml", raw)
    result = koop("control", "-s", "block", "--params", other, "--data-dir", data, "--out-dir",
                  tmp_path / "c", "--metrics", tmp_path / "m.json")
    assert result.exit_code == 2, result.output
    assert "stale" in result.stderr and "koop train --system block --model rbf" in (
        result.stderr)
    assert not (tmp_path / "m.json").exists()


def test_a_model_without_b_and_an_entry_without_inputs_are_refused(
        control_study: tuple[Path, Path], tmp_path: Path) -> None:
    params, data = control_study
    raw = yaml.safe_load(params.read_text())
    raw["control"]["block"]["models"] = ["freeze"]
    result = koop("control", "-s", "block", "--params", write_params(tmp_path / "p.yaml", raw),
                  "--data-dir", data, "--out-dir", tmp_path / "c", "--metrics",
                  tmp_path / "m.json")
    assert result.exit_code == 2, result.output
    assert "control.block.models: 'freeze' has no input matrix B" in result.stderr
    del raw["simulate"]["block"]["excitation"]
    raw["control"]["block"]["models"] = ["rbf"]
    result = koop("control", "-s", "block", "--params", write_params(tmp_path / "q.yaml", raw),
                  "--data-dir", data)
    assert result.exit_code == 2, result.output
    assert "control.block: simulate.block records no inputs" in result.stderr


@pytest.mark.parametrize(
    ("change", "field"),
    [({"horizon": 0}, "control.block.horizon"),
     ({"horizn": 20}, "control.block.horizn"),
     ({"n_inside": 4}, "control.block"),
     ({"models": ["poly"]}, "control.block.models"),
     ({"u_max": 3.0}, "control.block.u_max")],
)
def test_bad_control_params(control_study: tuple[Path, Path], tmp_path: Path, change: dict,
                            field: str) -> None:
    params, data = control_study
    raw = yaml.safe_load(params.read_text())
    raw["control"]["block"].update(change)
    bad = write_params(tmp_path / "params.yaml", raw)
    result = koop("control", "-s", "block", "--params", bad, "--data-dir", data,
                  "--out-dir", tmp_path / "c",
                  "--metrics", tmp_path / "m.json")
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    assert field in result.stderr


def test_no_control_block_is_a_params_error(control_study: tuple[Path, Path],
                                            tmp_path: Path) -> None:
    params, data = control_study
    raw = yaml.safe_load(params.read_text())
    del raw["control"]
    result = koop("control", "-s", "block", "--params", write_params(tmp_path / "p.yaml", raw),
                  "--data-dir", data)
    assert result.exit_code == 2
    assert "--system: 'block' is not a control block" in result.stderr


def _section(params: Path, data: Path) -> tuple[str, int]:
    """The control section of entry ``block`` as Markdown, and its figure count."""
    from koopcli.params import load_params
    from koopcli.report.control import control_section
    from koopcli.report.document import Document

    doc = Document("t")
    control_section(doc, load_params(params), data, "block")
    return doc.to_markdown(), doc.n_figures


def test_report_shows_the_section(control_study: tuple[Path, Path], tmp_path: Path) -> None:
    params, data = control_study
    md, n_figures = _section(params, data)
    assert "Control through contact" in md
    assert "Koopman MPC (rbf, OSQP)" in md and "NMPC (true model, L-BFGS-B)" in md
    assert "Koopman MPC (dmd, OSQP)" in md
    assert "Wilson" in md and "stale" not in md
    assert "McNemar" in md and "vs ceiling" in md  # the paired comparisons close it
    assert n_figures == 2  # x(t) traces and the solve times
    # without the timing file the section says so instead of inventing numbers
    copy = tmp_path / "data"
    shutil.copytree(data, copy)
    (copy / "block" / "timing" / "control.json").unlink()
    md, n_figures = _section(params, copy)
    assert "Solve times not recorded on this machine" in md and n_figures == 1


def test_wilson_interval_and_task_draws() -> None:
    import numpy as np

    from koopcli.control.config import ControlConfig
    from koopcli.stats import wilson_interval
    from koopcli.systems.block.tracking import draw_tasks

    low, high = wilson_interval(8, 8, 0.95)
    assert high == 1.0 and low == pytest.approx(0.6756, abs=1e-4)  # z^2/(n+z^2)
    low, high = wilson_interval(5, 10, 0.95)
    assert low == pytest.approx(0.2366, abs=1e-4) and high == pytest.approx(0.7634, abs=1e-4)
    cfg = ControlConfig()
    starts, targets, inside = draw_tasks(cfg, 0.5, 8, 4, np.random.default_rng(1))
    assert inside.tolist() == [True] * 4 + [False] * 4
    assert np.all(np.abs(targets[:4]) <= 0.9 * 0.5)
    assert np.all((np.abs(targets[4:]) >= 1.2 * 0.5) & (np.abs(targets[4:]) <= 1.85 * 0.5))
    assert sorted(np.sign(targets[4:]).tolist()) == [-1, -1, 1, 1]
    assert np.all((starts[:, 0] >= -1.5) & (starts[:, 0] <= 1.5))


def test_report_marks_control_stale_after_a_model_is_retrained(
        control_study: tuple[Path, Path], tmp_path: Path) -> None:
    params, data = control_study
    copy = tmp_path / "data"
    shutil.copytree(data, copy)
    raw = yaml.safe_load(params.read_text())
    raw["train"]["block"]["rbf"]["ridge"] = 1e-6
    other = write_params(tmp_path / "other.yaml", raw)
    result = koop("train", "-s", "block", "--model", "rbf", "--params", other,
                  "--data-dir", copy)
    assert result.exit_code == 0, result.output
    # the original params again: the model on disk is not the one control planned with
    md, _ = _section(params, copy)
    assert "Control results are stale (made with another rbf model" in md


def test_a_registered_controller_joins_the_block_task(control_study: tuple[Path, Path],
                                                      tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """One module (tests/test_control_registry.py's ``BangKind``) and one registry line: the
    block's stage runs it beside the others, and the others' results do not move."""
    import koopcli.control.controllers as controllers
    from koopcli.registry import Registry

    monkeypatch.setattr(controllers, "CONTROLLERS", controllers.CONTROLLERS | Registry(
        {"bang": "tests.test_control_registry:BangKind"}))
    params, data = control_study
    out, metrics = tmp_path / "control", tmp_path / "control_metrics.json"
    result = koop("control", "-s", "block", "--params", params, "--data-dir", data,
                  "--out-dir", out, "--metrics", metrics)
    assert result.exit_code == 0, result.output
    m = json.loads(metrics.read_text())
    before = json.loads((data / "block" / "control_metrics.json").read_text())
    assert m["order"] == [*before["order"], "bang"] and (out / "bang.zarr").is_file()
    assert m["controllers"]["bang"]["label"] == "Bang (saturated PD)"
    for name in before["order"]:
        assert m["controllers"][name] == before["controllers"][name]
    assert any(c["a"] == "bang" or c["b"] == "bang" for c in m["comparisons"]["all_pairs"])


def test_the_schema_refuses_drift_and_files_from_before_it(control_study: tuple[Path, Path]
                                                          ) -> None:
    import copy

    from koopcli.control_schema import parse_control_metrics
    from koopcli.errors import ArtefactError

    _, data = control_study
    m = json.loads((data / "block" / "control_metrics.json").read_text())
    assert parse_control_metrics(m).pid.kp in TINY_CONTROL["pid_kp"]
    drift = copy.deepcopy(m)
    drift["controllers"]["pid"]["per_task"][0]["rms"] = 0.1  # a renamed field
    with pytest.raises(ArtefactError, match=r"controllers\.pid\.per_task\.0\.rms"):
        parse_control_metrics(drift)
    before = {k: v for k, v in m.items() if k not in ("schema_version", "comparisons", "task",
                                                      "order")}
    with pytest.raises(ArtefactError, match="rerun `koop control`"):
        parse_control_metrics(before)
