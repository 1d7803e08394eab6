"""The report answers first (issue 32): per entry a table in physical units, the recommended
models with their rule, the primary verdicts on the first screen; the digests it was built
from; only the study's sweeps; and nothing to report is an error that says what to run."""

from __future__ import annotations

import copy
import hashlib
import json
import re
import shutil
from pathlib import Path
from typing import Any

import pytest

from koopcli.errors import KoopError
from koopcli.metrics_schema import parse_metrics
from koopcli.report.answers import answers_table, recommendation_lines
from koopcli.report.document import Document
from koopcli.stages import report as stage

from .conftest import Study, koop
from .test_report_sections import _interval, metrics_dict

ROOT = Path(__file__).resolve().parents[1]


def _peg_like() -> dict[str, Any]:
    """The report tests' metrics with the peg's three pose states and their units."""
    raw = copy.deepcopy(metrics_dict())
    states, units = ["x", "y", "theta"], {"x": "mm", "y": "mm", "theta": "deg"}
    raw["pose_states"] = states
    for name, block in raw["models"].items():
        mean = block["pose_nrmse"]["to_end"]["mean"]
        block["pose_units"] = units
        block["pose_rmse"] = {p: _interval(mean) for p in states}
        lost = block["pose_nrmse"]["to_end"]["n_diverged"]
        block["pose_error"] = {p: _interval(mean * (k + 1), lost) for k, p in enumerate(states)}
        raw["measured"]["models"][name]["pose_error"] = {
            key: {p: _interval(iv["mean"] * 10) for p in states}
            for key, iv in raw["measured"]["models"][name]["pose_nrmse"].items()}
    return raw


def test_the_answers_table_is_in_each_states_own_unit() -> None:
    s = parse_metrics(_peg_like())
    header, rows = answers_table(s)
    assert header[3:6] == ["from rest: x (mm)", "from rest: y (mm)", "from rest: theta (deg)"]
    assert header[6:] == ["measured, h = 50: x (mm)", "measured, h = 50: y (mm)",
                          "measured, h = 50: theta (deg)"]
    # Koopman models first, each role by the from-rest headline; yardsticks after
    assert [r[0] for r in rows] == ["rbf_ms", "combined", "dkn", "rbf", "poly", "cv", "freeze"]
    rbf_ms = rows[0]
    assert rbf_ms[3] == "0.2 [0.16, 0.24]" and rbf_ms[5] == "0.6 [0.48, 0.72]"
    assert rbf_ms[6] == "2 [1.6, 2.4]"
    assert rows[2][3].endswith("(2 div.)")  # dkn diverged on 2 drops


def test_metrics_without_physical_errors_fall_back_and_say_n_a() -> None:
    s = parse_metrics(metrics_dict())  # written before pose_error
    header, rows = answers_table(s)
    assert header[3] == "from rest: x (mm)" and rows[0][3] == "0.2 [0.16, 0.24]"
    assert rows[0][4] == "n/a"


def test_the_recommendations_state_their_rule_and_a_better_yardstick() -> None:
    raw = _peg_like()
    lines = recommendation_lines(parse_metrics(raw), "peg")
    assert [kind for _, kind in lines] == ["rest", "measured"]
    rest, measured = (line for line, _ in lines)
    assert rest.startswith("peg, for prediction: rbf_ms, the lowest from-rest error among the "
                           "Koopman models")
    assert "x 0.2 mm, y 0.4 mm, theta 0.6 deg" in rest and "yardstick" not in rest
    assert measured.startswith("peg, for control: rbf_ms, the lowest error from measured states")
    assert "as an MPC predicts" in measured
    # a yardstick below every Koopman model is said, with the pair's verdict
    for key in raw["measured"]["models"]["cv"]["pose_nrmse"]:
        raw["measured"]["models"]["cv"]["pose_nrmse"][key] = _interval(0.01)
    _, (measured, _) = recommendation_lines(parse_metrics(raw), "peg")
    assert "But the yardstick cv has a lower mean than every Koopman model (0.01; " in measured


def test_the_first_screen_holds_the_table_and_the_primary_verdicts(tiny_study: Study) -> None:
    html = (tiny_study.reports / "report.html").read_text()
    table = html.index('id="answers-block"')
    verdicts = html.index('<ul class="verdicts">', table)
    assert html.index('id="overview"') < table < verdicts < html.index('id="questions"')
    assert "<th>from rest: x (mm)</th>" in html[table:verdicts]
    first = html[verdicts:html.index("</ul>", verdicts)]
    assert "block, for prediction: " in first and "block, for control: " in first
    assert "the best Koopman model against the yardsticks: " in first
    assert "primary pairs" in first
    # the method note says the tolerance rule and the families
    md = (tiny_study.reports / "report.md").read_text()
    assert "1e-09 times the larger of the two models' mean errors" in md
    assert "primary family" in md and "drop-level verdict" in md


def test_the_report_names_its_digests_not_a_git_commit(tmp_path: Path) -> None:
    data = tmp_path / "data"
    (data / "code").mkdir(parents=True)
    (data / "params").mkdir()
    (data / "code" / "report.json").write_text('{"family": "report"}\n')
    (data / "params" / "report.json").write_text('{"params": {}}\n')
    code = hashlib.sha256(b'{"family": "report"}\n').hexdigest()[:12]
    params = hashlib.sha256(b'{"params": {}}\n').hexdigest()[:12]
    line = stage.digest_line(data)
    assert f"code {code} (code/report.json)" in line
    assert f"params {params} (params/report.json)" in line
    assert "git" not in line
    assert "run `koop digest-code`" in stage.digest_line(tmp_path / "elsewhere")


def test_the_tiny_report_carries_no_git_hash(tiny_study: Study) -> None:
    md = (tiny_study.reports / "report.md").read_text()
    first = md.splitlines()[2]
    assert first.startswith("Built by koopcli ") and "code digest unknown" in first
    assert "(git " not in md


def test_only_the_sweeps_of_the_studys_entries_are_shown(tmp_path: Path) -> None:
    shipped = ROOT / "data" / "sweeps" / "rbf-grid" / "summary.json"
    summary = json.loads(shipped.read_text())
    for name, entry in (("block-grid", "block"), ("hopper-grid", "hopper")):
        folder = tmp_path / "sweeps" / name
        folder.mkdir(parents=True)
        (folder / "summary.json").write_text(json.dumps(summary | {"name": name,
                                                                   "entry": entry}))
    doc = Document("t")
    stage._sweeps(doc, tmp_path, ["block", "peg"])
    md = doc.to_markdown()
    assert "Sweep block-grid" in md and "hopper" not in md
    doc = Document("t")
    stage._sweeps(doc, tmp_path, ["ball"])
    assert doc.blocks == []


def test_report_with_nothing_evaluated_exits_2_with_what_to_run(tmp_path: Path,
                                                                tiny_params: Path) -> None:
    data, out = tmp_path / "data", tmp_path / "r"
    result = koop("report", "--params", tiny_params, "--data-dir", data, "--out-dir", out)
    assert result.exit_code == 2
    assert "nothing to report" in result.stderr and "block: no trajectories" in result.stderr
    assert f"koop evaluate --system block --data-dir {data}" in result.stderr
    assert "dvc repro" in result.stderr and not out.exists()
    assert koop("simulate", "--params", tiny_params, "--data-dir", data).exit_code == 0
    result = koop("report", "--params", tiny_params, "--data-dir", data, "--out-dir", out)
    assert result.exit_code == 2 and "block: not evaluated" in result.stderr


def test_an_evaluated_entry_beside_an_unevaluated_one_still_reports(
        tiny_study: Study, tmp_path: Path) -> None:
    import yaml

    data = tmp_path / "data"
    shutil.copytree(tiny_study.data, data)
    raw = yaml.safe_load(tiny_study.params.read_text())
    raw["systems"]["block2"] = "block"
    for section in ("simulate", "cluster_rbf", "train"):
        raw[section]["block2"] = raw[section]["block"]
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(raw))
    result = koop("report", "--params", params, "--data-dir", data, "--out-dir", tmp_path / "r")
    assert result.exit_code == 0, result.output
    md = (tmp_path / "r" / "report.md").read_text()
    assert "no trajectories" in md and re.search(r"### block: error in physical units", md)


def test_nothing_evaluated_is_a_koop_error(tmp_path: Path, tiny_params: Path) -> None:
    from koopcli.params import load_params

    with pytest.raises(KoopError, match="nothing to report"):
        stage.run(load_params(tiny_params), tmp_path / "data", tmp_path / "out")
