"""``koop sweep-report``: ``dvc exp show --json`` -> rows, table, plot, report section.

The fixture ``tests/data/exp_show_tiny.json`` was recorded from :func:`make_repo` with
:data:`FIXTURE_GRID` (a 2 x 2 grid that ran, one failing and one still queued run):
``python -c "from tests.test_sweep import record_fixture; record_fixture()"``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from koopcli import sweep
from koopcli.cli import app
from koopcli.report.document import Document
from koopcli.report.sweep import line_params, plotted_models, sweep_section

from .conftest import DVC_BIN

DATA = Path(__file__).parent / "data"
FIXTURE = DATA / "exp_show_tiny.json"
N_CENTERS, EPS = "cluster_rbf.block.rbf.n_centers", "cluster_rbf.block.rbf.eps"
FIXTURE_GRID = [f"{N_CENTERS}=10,20", f"{EPS}=0.5,1.0"]
DVC = DVC_BIN


def _sh(args: list[str], cwd: Path) -> str:
    # the queue's worker is spawned as `dvc ...`: dvc must be on PATH
    env = {**os.environ, "PATH": f"{Path(DVC).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    return subprocess.run(args, cwd=cwd, check=True, capture_output=True, text=True,
                          timeout=120, env=env).stdout


def make_repo(root: Path) -> Path:
    """A git + DVC repo whose one stage writes data/block/metrics.json from params."""
    root.mkdir(parents=True, exist_ok=True)
    _sh(["git", "init", "-q"], root)
    _sh(["git", "config", "user.name", "koop test"], root)
    _sh(["git", "config", "user.email", "koop@example.invalid"], root)
    _sh(["git", "config", "commit.gpgsign", "false"], root)
    _sh([DVC, "init", "-q"], root)
    _sh([DVC, "config", "core.analytics", "false"], root)
    shutil.copy(DATA / "sweep_stage.py", root / "stage.py")
    (root / "params.yaml").write_text(
        "cluster_rbf:\n  block:\n    rbf: {n_centers: 10, eps: 0.5, placement: kmeans}\n")
    (root / "dvc.yaml").write_text(
        "stages:\n  evaluate:\n"
        f"    cmd: {sys.executable} stage.py\n"
        "    deps: [stage.py]\n    params: [cluster_rbf.block.rbf]\n"
        "    metrics:\n      - data/block/metrics.json:\n          cache: false\n")
    _sh([DVC, "repro", "-q"], root)
    _sh(["git", "add", "-A"], root)
    _sh(["git", "commit", "-qm", "baseline"], root)
    return root


def queue(root: Path, *sets: str) -> None:
    _sh([DVC, "exp", "run", "--queue", *(a for s in sets for a in ("-S", s))], root)


def run_queue(root: Path, timeout: float = 90.0) -> None:
    """``dvc queue start -j 1`` and wait until nothing is queued or running."""
    _sh([DVC, "queue", "start", "-j", "1"], root)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        status = _sh([DVC, "queue", "status"], root)
        if not any(w in status for w in ("Queued", "Running")):
            return
        time.sleep(1.0)
    raise AssertionError(f"queue did not finish in {timeout} s:\n{status}")


def record_fixture(root: Path = Path("/tmp/koop-sweep-fixture")) -> None:
    shutil.rmtree(root, ignore_errors=True)
    make_repo(root)
    queue(root, *FIXTURE_GRID)
    queue(root, f"{EPS}=9")  # the stage fails
    run_queue(root, 120)
    queue(root, f"{N_CENTERS}=40")  # left queued
    FIXTURE.write_text(json.dumps(json.loads(_sh([DVC, "exp", "show", "--json"], root)),
                                  indent=1, sort_keys=True) + "\n")


@pytest.fixture()
def exp_show() -> list:
    return json.loads(FIXTURE.read_text())


# --- parsing ---------------------------------------------------------------------------


def test_parse_keeps_finished_runs_and_says_why_the_rest_is_skipped(exp_show: list) -> None:
    done, skipped = sweep.parse_exp_show(exp_show)
    assert len(done) == 5  # the baseline commit and the 2 x 2 grid
    reasons = sorted(s.reason for s in skipped)
    assert reasons == ["failed", "queued"]
    grid = {(e.params[N_CENTERS], e.params[EPS]) for e in done}
    assert grid == {(10, 0.5), (10, 1.0), (20, 0.5), (20, 1.0)}
    assert all("data/block/metrics.json" in e.metrics for e in done)
    assert sweep.swept_params(done) == [EPS, N_CENTERS]


def test_rows_carry_the_lifted_dimension_and_the_interval(exp_show: list) -> None:
    done, skipped = sweep.parse_exp_show(exp_show)
    s = sweep.summarise(done, skipped, "block", "grid")
    assert s.swept == [EPS, N_CENTERS]
    rbf = [r for r in s.rows if r.model == "rbf"]
    assert len(rbf) == 5 and len(s.rows) == 10
    for r in rbf:
        n, eps = r.params[N_CENTERS], r.params[EPS]
        assert r.n_lift == n + 3  # what the stage recorded: n_centers + n_state + 1
        assert r.mean == pytest.approx(round(1 / n + abs(eps - 0.7), 6))
        assert r.ci_low < r.mean < r.ci_high
    assert plotted_models(s) == ["rbf"]  # dmd's lift does not change
    assert line_params(rbf, s.swept) == [EPS]  # n_centers is the x axis itself


def test_failed_runs_are_not_read_with_their_baselines_metrics(exp_show: list) -> None:
    done, _ = sweep.parse_exp_show(exp_show)
    assert 9 not in {e.params[EPS] for e in done}


def test_nothing_finished_is_an_error_naming_the_reasons(exp_show: list) -> None:
    base = {**exp_show[1], "experiments": [e for e in exp_show[1]["experiments"]
                                           if e["executor"]["state"] != "success"]}
    base["data"] = {**base["data"], "metrics": {}}
    done, skipped = sweep.parse_exp_show([base])
    with pytest.raises(sweep.SweepError, match="queued"):
        sweep.summarise(done, skipped, "block", "grid")
    with pytest.raises(sweep.SweepError, match="no finished experiment"):
        sweep.summarise(*sweep.parse_exp_show(exp_show), "peg", "grid")
    with pytest.raises(sweep.SweepError, match="list of baseline"):
        sweep.parse_exp_show({"rev": "workspace"})


def test_outputs_are_byte_stable(exp_show: list, tmp_path: Path) -> None:
    s = sweep.summarise(*sweep.parse_exp_show(exp_show), "block", "grid")
    first = [p.read_bytes() for p in sweep.write(s, tmp_path / "a")]
    second = [p.read_bytes() for p in sweep.write(s, tmp_path / "b")]
    assert first == second
    assert first[2].startswith(b"\x89PNG")
    assert sweep.read_summaries(tmp_path) == [s, s]
    header = first[1].decode().splitlines()[0].split(",")
    assert header[:4] == ["experiment", "baseline", EPS, N_CENTERS]


def test_the_data_model_sits_below_both_sweep_modules(exp_show: list) -> None:
    """Issue 33: the rows and the summary live in ``sweep_model``, which the builder
    (``sweep``) and the report (``report.sweep``) import and which imports neither."""
    import ast

    from koopcli import sweep_model

    for name in ("Experiment", "Row", "Skipped", "Summary", "SweepError"):
        assert getattr(sweep, name) is getattr(sweep_model, name)
    s = sweep.summarise(*sweep.parse_exp_show(exp_show), "block", "grid")
    assert sweep_model.Summary.model_validate_json(sweep.summary_json(s)) == s
    for module in (sweep_model, sys.modules["koopcli.report.sweep"]):
        tree = ast.parse(Path(module.__file__).read_text())
        names = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        assert "koopcli.sweep" not in names and "koopcli.report.sweep" not in names


def test_report_section_embeds_the_plot_and_the_table(exp_show: list) -> None:
    s = sweep.summarise(*sweep.parse_exp_show(exp_show), "block", "grid")
    doc = Document("t")
    sweep_section(doc, [s])
    assert doc.n_figures == 1
    md = doc.to_markdown()
    assert "## Sweeps" in md and "| rbf |" in md and "[" in md
    assert "failed" in md and "queued" in md


# --- CLI -------------------------------------------------------------------------------


def test_cli_from_a_saved_exp_show(tmp_path: Path) -> None:
    out = tmp_path / "sweeps" / "grid"
    result = CliRunner().invoke(app, ["sweep-report", "--exp-json", str(FIXTURE), "--out",
                                      str(out), "--name", "grid"])
    assert result.exit_code == 0, result.output
    assert "5 experiments, 2 skipped" in result.output
    assert sorted(p.name for p in out.iterdir()) == sorted([sweep.PLOT, sweep.SUMMARY, sweep.TABLE])


@pytest.mark.parametrize(
    ("content", "message"),
    [("{not json", "not valid JSON"), ("[]", "no finished experiment"),
     ('{"a": 1}', "list of baseline")],
)
def test_cli_bad_input_is_one_error_line(tmp_path: Path, content: str, message: str) -> None:
    bad = tmp_path / "show.json"
    bad.write_text(content)
    result = CliRunner().invoke(app, ["sweep-report", "--exp-json", str(bad), "--out",
                                      str(tmp_path / "o")])
    assert result.exit_code == 2
    lines = [ln for ln in result.output.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and message in lines[0]
    assert not (tmp_path / "o").exists()


def test_cli_without_dvc_says_so(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PATH", str(tmp_path))
    result = CliRunner().invoke(app, ["sweep-report", "--out", str(tmp_path / "o")])
    assert result.exit_code == 2
    assert "dvc is not on PATH" in result.output


# --- end to end ------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("git") is None or not Path(DVC).exists(),
                    reason="needs git and dvc")
def test_queued_sweep_end_to_end(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    repo = make_repo(tmp_path / "repo")
    queue(repo, f"{N_CENTERS}=20,40", f"{EPS}=1.0")
    run_queue(repo)
    monkeypatch.chdir(repo)
    monkeypatch.setenv("PATH", f"{Path(DVC).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    result = CliRunner().invoke(app, ["sweep-report", "--name", "e2e"])
    assert result.exit_code == 0, result.output
    summary = json.loads((repo / "data/sweeps/e2e/summary.json").read_text())
    lifts = sorted(r["n_lift"] for r in summary["rows"] if r["model"] == "rbf")
    assert lifts == [13, 23, 43]  # the baseline and 2 experiments
    assert summary["swept"] == [EPS, N_CENTERS]
    assert (repo / "data/sweeps/e2e" / sweep.PLOT).stat().st_size > 1000
