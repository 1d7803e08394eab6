"""Model accuracy against closed-loop success (koopcli/report/control.py, issue 31): the
rank correlation over models, the pairs where a more accurate model controls worse, the
tasks each controller fails whatever its task's schema records, and the overview's control
line for every kind of task."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest

from koopcli.report import control as rc
from koopcli.report.overview import control_line


def _point(model: str, err: float | None, successes: int, n: int = 10) -> rc.ModelPoint:
    return rc.ModelPoint(model, f"koopman_mpc_{model}", {"h20": err}, successes, n)


def test_rank_correlation_is_minus_one_when_accuracy_orders_success() -> None:
    points = [_point("a", 0.01, 10), _point("b", 0.02, 7), _point("c", 0.05, 3)]
    corr = rc.rank_correlation(points, "h20")
    assert corr["n"] == 3 and corr["rho"] == pytest.approx(-1.0)


def test_rank_correlation_is_undefined_for_too_few_or_constant_columns() -> None:
    two = [_point("a", 0.01, 10), _point("b", 0.02, 7)]
    assert rc.rank_correlation(two, "h20")["rho"] is None
    same = [_point("a", 0.01, 5), _point("b", 0.02, 5), _point("c", 0.03, 5)]
    assert rc.rank_correlation(same, "h20")["rho"] is None
    missing = [_point("a", None, 1), _point("b", 0.02, 5), _point("c", 0.03, 4)]
    assert rc.rank_correlation(missing, "h20")["n"] == 2


def test_inversions_need_a_clearly_better_model_that_controls_worse() -> None:
    a, b, c = _point("a", 0.010, 2), _point("b", 0.0105, 9), _point("c", 0.050, 8)
    pairs = rc.inversions([a, b, c], "h20")
    # a vs b: within a tenth, not an inversion; a vs c and b vs ... : a is 5x better, worse
    assert [(x.model, y.model) for x, y in pairs] == [("a", "c")]


def _results(per_task: dict[str, list], n_tasks: int) -> SimpleNamespace:
    return SimpleNamespace(
        tasks=list(range(n_tasks)),
        controllers={name: SimpleNamespace(per_task=recs) for name, recs in per_task.items()})


def test_discordant_tasks_by_recorded_task_or_by_position() -> None:
    fails = [SimpleNamespace(task=0, success=False), SimpleNamespace(task=2, success=False)]
    peg = _results({"a": fails,
                    "b": [SimpleNamespace(task=i, success=True) for i in range(3)]}, 3)
    assert rc._discordant(peg, "a", "b") == [0, 2]
    # the block's run records carry no task: every controller ran every task, in order
    block = _results({"a": [SimpleNamespace(success=s) for s in (True, False, False)],
                      "b": [SimpleNamespace(success=s) for s in (True, True, False)]}, 3)
    assert rc._discordant(block, "a", "b") == [1]
    # a subset without task numbers cannot be paired: nothing is claimed
    partial = _results({"a": [SimpleNamespace(success=False)],
                        "b": [SimpleNamespace(success=True) for _ in range(3)]}, 3)
    assert rc._discordant(partial, "a", "b") == []


def _write_control(tmp_path: Path, name: str, task: str, subsets: dict) -> Path:
    folder = tmp_path / name
    folder.mkdir(parents=True)
    controllers = {n: {"label": n, "subsets": {"all": s}} for n, s in subsets.items()}
    (folder / "control_metrics.json").write_text(json.dumps({"task": task,
                                                             "controllers": controllers}))
    return tmp_path


def _rate(n: int, of: int) -> dict:
    return {"n": n, "rate": n / of, "low": 0.0, "high": 1.0}


@pytest.mark.parametrize("task", ["peg", "peg_contact"])
def test_the_overview_reads_every_insertion_task_as_insertions(tmp_path: Path, task: str) -> None:
    subsets = {"koopman_mpc_rbf": {"n_tasks": 4, "success": _rate(3, 4), "wedged": _rate(1, 4)},
               "pd": {"n_tasks": 4, "success": _rate(4, 4), "wedged": _rate(0, 4)}}
    data = _write_control(tmp_path, "peg_u_contact", task, subsets)
    line = control_line("peg_u_contact", data)
    assert line is not None and "tasks inserted" in line and "wedged 1" in line


def test_the_overview_reads_a_tracking_task_by_its_final_error(tmp_path: Path) -> None:
    err = {"mean": 0.008, "low": 0.006, "high": 0.01}
    subsets = {"koopman_mpc_rbf": {"n_tasks": 4, "success": _rate(3, 4), "final_error": err},
               "pid": {"n_tasks": 4, "success": _rate(1, 4), "final_error": err}}
    data = _write_control(tmp_path, "block_u", "block", subsets)
    line = control_line("block_u", data)
    assert line is not None and "final position error" in line


def test_measured_errors_read_the_evaluation_and_points_pair_them_with_successes(
        tmp_path: Path) -> None:
    metrics = {"measured": {"horizons": ["h10", "h50"], "models": {
        "rbf": {"pose_nrmse": {"h10": {"mean": 0.02}, "h50": {"mean": 0.1}}},
        "dmd": {"pose_nrmse": {"h10": {"mean": 0.03}, "h50": {"mean": None}}}}}}
    (tmp_path / "peg_u").mkdir()
    (tmp_path / "peg_u" / "metrics.json").write_text(json.dumps(metrics))
    horizons, errors = rc.measured_errors(tmp_path, "peg_u")
    assert horizons == ["h10", "h50"]
    assert errors == {"rbf": {"h10": 0.02, "h50": 0.1}, "dmd": {"h10": 0.03}}
    assert rc.measured_errors(tmp_path, "nowhere") == ([], {})
    subsets = {"all": SimpleNamespace(success=SimpleNamespace(n=7), n_tasks=10)}
    m = SimpleNamespace(
        models={"rbf": SimpleNamespace(controller="koopman_mpc_rbf"),
                "dmd": SimpleNamespace(controller="koopman_mpc_dmd"),
                "poly": SimpleNamespace(controller="koopman_mpc_poly")},
        controllers={f"koopman_mpc_{k}": SimpleNamespace(subsets=subsets)
                     for k in ("rbf", "dmd", "poly")})
    points = {p.model: p for p in rc.model_points(m, errors, horizons)}
    assert points["rbf"].errors == {"h10": 0.02, "h50": 0.1} and points["rbf"].rate == 0.7
    assert points["dmd"].errors == {"h10": 0.03, "h50": None}
    assert points["poly"].errors == {"h10": None, "h50": None}   # not evaluated: no error
