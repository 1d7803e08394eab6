"""The report's sections on the evaluation of issues 17 and 21: from measured states, one-step
vs multi-step fits, the pairwise matrix with Holm's correction, the overview, and the window
wording of the block."""

from __future__ import annotations

import re
from itertools import combinations
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from koopcli.metrics_schema import Comparison, parse_metrics
from koopcli.models import MODELS
from koopcli.params import EvaluateConfig, dump
from koopcli.report import figures as figs
from koopcli.report.document import Document
from koopcli.report.fits import member_fits, multistep_rows, multistep_section, refinements
from koopcli.report.measured import measured_section, measured_table
from koopcli.report.overview import Evidence, overview
from koopcli.report.pairwise import matrix_cells, pairwise_section, removed_by_holm

from .conftest import Study

MODELS_USED = ["freeze", "cv", "rbf", "rbf_ms", "poly", "dkn", "combined"]
REST = ["h10", "to_end"]
MEASURED = ["h10", "h20", "h50"]


def _interval(mean: float, n_diverged: int = 0) -> dict[str, Any]:
    return {"mean": mean, "ci_low": mean * 0.8, "ci_high": mean * 1.2, "seed_low": mean,
            "seed_high": mean, "seed_std": 0.0, "n_drops": 5, "n_diverged": n_diverged}


def _comparison(a: str, b: str, mean: float, *, separated: bool = False,
                unadjusted: bool = False) -> dict[str, Any]:
    return {"model_a": a, "model_b": b, "mean": mean, "t_low": mean - 0.1,
            "t_high": mean + 0.1, "boot_low": mean - 0.1, "boot_high": mean + 0.1,
            "n_drops": 5, "seed_diffs": [mean], "separated": separated,
            "verdict": "x", "confidence": 0.95, "p_value": 0.01 if unadjusted else 0.5,
            "p_holm": 0.01 if separated else 0.5, "family_size": 21,
            "separated_unadjusted": unadjusted, "seeds_sampled": False, "n_seeds_a": 1,
            "n_seeds_b": 1}


# measured-state error of each model at h50 (sets the table's order) and from rest to_end
ERR_H50 = {"freeze": 0.9, "cv": 0.5, "rbf": 0.3, "rbf_ms": 0.2, "poly": 0.4, "dkn": 0.25,
           "combined": 0.22}


def _comparisons() -> list[dict[str, Any]]:
    out = []
    for a, b in combinations(MODELS_USED, 2):
        if (a, b) == ("rbf", "rbf_ms"):
            # evaluate wrote the pair base first: the table must flip it to rbf_ms - rbf
            out.append(_comparison(a, b, 0.1, separated=True, unadjusted=True))
        elif (a, b) == ("freeze", "cv"):
            out.append(_comparison(a, b, 0.4, separated=False, unadjusted=True))
        else:
            out.append(_comparison(a, b, ERR_H50[a] - ERR_H50[b]))
    return out


def metrics_dict() -> dict[str, Any]:
    """A metrics.json with the keys of issues 17 and 21, for seven models and four drops."""
    model = {
        name: {
            "role": MODELS[name].role, "description": MODELS[name].description,
            "n_members": 1, "n_lift": 3, "parameter_count": 9,
            "spectral_radius_members": None, "model_fingerprint": f"fp-{name}",
            "pose_nrmse": {k: _interval(ERR_H50[name], 2 if name == "dkn" else 0)
                           for k in REST},
            "nrmse": {k: _interval(ERR_H50[name]) for k in REST},
            "pose_rmse": {"x": _interval(ERR_H50[name])}, "pose_units": {"x": "mm"},
            "phases": {}, "outcomes": {},
        }
        for name in MODELS_USED
    }
    return {
        "entry": "block", "system": "block", "n_val": 5, "n_steps": 100, "dt_model": 0.01,
        "confidence": 0.95, "horizons": REST, "pose_states": ["x"],
        "normalisation_std": [1.0, 1.0],
        "eval_end_steps": {"min": 100, "max": 100, "median": 100.0}, "left_domain": 0,
        "params_evaluate": dump(EvaluateConfig()), "models": model,
        "comparisons": {k: _comparisons() for k in REST},
        "horizon_coverage": {"h10": 5, "to_end": 5},
        "measured": {
            "starts_per_drop": 8, "horizons": MEASURED, "n_pairs": 40,
            "n_scored": {k: 40 for k in MEASURED}, "n_drops": {k: 5 for k in MEASURED},
            "models": {n: {"pose_nrmse": {k: _interval(ERR_H50[n] * steps / 50)
                                          for k, steps in zip(MEASURED, (10, 20, 50),
                                                              strict=True)}}
                       for n in MODELS_USED},
            "comparisons": {k: _comparisons() for k in MEASURED},
        },
    }


@pytest.fixture
def summary():
    return parse_metrics(metrics_dict())


def test_sections_render_from_a_metrics_set_with_the_new_keys(summary) -> None:
    doc = Document("t")
    anchors = measured_section(doc, summary, "block", "the end of the run")
    assert multistep_section(doc, summary) is not None
    html, md = doc.to_html(), doc.to_markdown()
    assert set(anchors) == {"table", "pairs"}
    assert f'id="{anchors["pairs"]}"' in html
    assert "From measured states" in md and "One-step vs multi-step fits, per dictionary" in md
    assert html.count("data:image/png;base64,") == 2  # error vs horizon and the matrix
    assert "<details><summary>" in html and "<details>" not in md
    # the measured table is sorted by the longest horizon
    _, rows = measured_table(summary)
    assert [r[0] for r in rows] == sorted(MODELS_USED, key=ERR_H50.__getitem__)
    assert rows[0][1] == "koopman" and "[" in rows[0][2]
    assert not re.search(r'(src|href)="(?!data:|#)', html)


def test_diverged_drops_are_shown_beside_the_mean(summary) -> None:
    doc = Document("t")
    pairwise_section(doc, "pairs", summary.comparisons,
                     {n: m.pose_nrmse for n, m in summary.models.items()}, str, "x", "to_end")
    from koopcli.stages.report import _cell

    assert _cell(summary.models["dkn"].pose_nrmse["to_end"]).endswith("(2 diverged)")
    assert "diverged" not in _cell(summary.models["rbf"].pose_nrmse["to_end"])


def test_matrix_marks_a_holm_removed_separation_apart_from_a_kept_one(summary) -> None:
    records = summary.comparisons["to_end"]
    assert [(r.model_a, r.model_b) for r in removed_by_holm(records)] == [("freeze", "cv")]
    mean, status = matrix_cells(records, MODELS_USED)
    i = {m: k for k, m in enumerate(MODELS_USED)}
    assert status[i["rbf"]][i["rbf_ms"]] == "separated"
    assert status[i["freeze"]][i["cv"]] == "removed_by_holm"
    assert status[i["rbf"]][i["poly"]] == "not_separated"
    assert mean[i["rbf_ms"], i["rbf"]] == pytest.approx(-0.1)
    fig = figs.pairwise_matrix({"to end": (MODELS_USED, mean, status)}, "t")
    cells = {p.get_gid(): p for p in fig.axes[0].patches}
    kept, removed, plain = cells["rbf|rbf_ms"], cells["freeze|cv"], cells["rbf|poly"]
    styles = {(tuple(p.get_facecolor()), p.get_hatch() or "") for p in (kept, removed, plain)}
    assert len(styles) == 3, "kept, Holm-removed and not separated must look different"
    assert removed.get_hatch() and not kept.get_hatch()
    # the sign: the row model's lower error is blue, higher red, in both cells of a pair
    assert figs.pair_cell_style(-0.1, "separated")[0] != figs.pair_cell_style(0.1, "separated")[0]
    assert tuple(cells["rbf_ms|rbf"].get_facecolor()) != tuple(kept.get_facecolor())


def test_one_step_vs_multi_step_pairs_by_refines(summary) -> None:
    assert refinements(MODELS_USED) == [("rbf", "rbf_ms")]  # poly_ms not in the study
    assert refinements(["dmd_ms", "dmd", "knn"]) == [("dmd", "dmd_ms")]
    assert all(MODELS[ms].refines == base for base, ms in refinements(list(MODELS)))
    header, rows = multistep_rows(summary)
    assert {tuple(row[:2]) for row in rows} == {("rbf", "rbf_ms")}
    assert [row[2] for row in rows] == ["from rest, to end", "measured, h = 10",
                                        "measured, h = 20", "measured, h = 50"]
    # evaluate stored rbf - rbf_ms = +0.1: the table shows rbf_ms - rbf = -0.1, flipped
    diff, verdict = rows[0][header.index("multi-step - one-step")], rows[0][header.index(
        "verdict")]
    assert diff.startswith("-0.1 [-0.2, ")
    assert verdict.startswith("rbf_ms < rbf (separated")


def test_fit_info_from_the_artefact_or_else_the_history() -> None:
    history = {"member": np.array([0, 0, 0, 1, 1]), "epoch": np.array([1, 2, 3, 1, 2]),
               "val_loss": np.array([3.0, 1.0, 2.0, 5.0, 4.0])}
    fits = member_fits(history, [{"stop_reason": "patience", "stopped_epoch": 3,
                                  "best_epoch": 2, "best_val_loss": 1.0},
                                 {"stop_reason": "max_epochs", "stopped_epoch": 2,
                                  "best_epoch": 2}])
    assert [(f.stop_reason, f.stopped_epoch, f.best_epoch, f.source) for f in fits] == [
        ("patience", 3, 2, "model artefact"), ("max_epochs", 2, 2, "model artefact")]
    fits = member_fits(history, "model artefact differs from the evaluated one")
    assert [(f.stopped_epoch, f.best_epoch, f.source) for f in fits] == [
        (3, 2, "history CSV"), (2, 2, "history CSV")]


def test_overview_links_every_verdict_to_its_evidence(summary, tmp_path: Path) -> None:
    body = Document("t")
    anchors = measured_section(body, summary, "block", "the end of the run")
    ctx = SimpleNamespace(entry="block", summary=summary, results=[object()])
    ev = Evidence(ctx, {"rest_pairs": anchors["pairs"], "measured_pairs": anchors["pairs"]})
    top = overview([ev], {}, tmp_path, body.anchors)
    body.insert(0, top)
    html = body.to_html()
    ids = set(re.findall(r'id="([^"]+)"', html))
    links = re.findall(r'href="#([^"]+)"', html)
    assert links and set(links) <= ids
    md = body.to_markdown()
    assert md.index("Overview") < md.index("From measured states")
    assert "paper's ordering combined < dkn < rbf" in md
    assert "best Koopman model rbf_ms" in md and "best yardstick cv" in md


def test_a_comparison_read_the_other_way_round() -> None:
    from koopcli.report.summary import oriented

    rec = Comparison.model_validate(_comparison("a", "b", 0.3, separated=True, unadjusted=True))
    d = oriented([rec], "b", "a")
    assert (d.model_a, d.model_b, d.mean, d.t_low, d.t_high) == ("b", "a", -0.3,
                                                                 pytest.approx(-0.4),
                                                                 pytest.approx(-0.2))
    assert oriented([rec], "a", "c") is None


def test_block_sections_do_not_use_the_pegs_wording(tiny_study: Study) -> None:
    md = (tiny_study.reports / "report.md").read_text()
    html = (tiny_study.reports / "report.html").read_text()
    assert "two-point contact" not in md and "two-point contact" not in html
    assert "the end of the run" in md
    for section in ("From measured states", "Paired differences from rest",
                    "Overview: answers in physical units", "The study's questions", "Contents"):
        assert section in md


def test_the_overview_reads_the_peg_insertion_task(tmp_path) -> None:
    """The peg's control metrics (insertion rates) give their own overview line, not the
    block's tracking error."""
    import json

    from koopcli.report.overview import control_line

    def rate(n: int, low: float, high: float) -> dict:
        return {"n": n, "rate": n / 50, "low": low, "high": high}

    def block(ok: int, wedged: int, label: str) -> dict:
        return {"label": label, "subsets": {"all": {
            "n_tasks": 50, "success": rate(ok, 0.5, 0.99), "wedged": rate(wedged, 0.0, 0.2)}}}

    metrics = {"task": "peg", "controllers": {
        "koopman_mpc_a": block(45, 1, "Koopman MPC (a)"),
        "koopman_mpc_b": block(48, 0, "Koopman MPC (b)"),
        "passive": block(29, 11, "No force"),
    }}
    (tmp_path / "peg_u").mkdir()
    (tmp_path / "peg_u" / "control_metrics.json").write_text(json.dumps(metrics))
    line = control_line("peg_u", tmp_path)
    assert line is not None and line.startswith("peg_u: tasks inserted")
    assert line.index("Koopman MPC (b) 96%") < line.index("No force 58%")
    assert "Koopman MPC (a)" not in line and "1 of the 2 Koopman MPCs" in line


def test_the_overview_ranks_block_controllers_by_final_error(tmp_path) -> None:
    """The RMS over a run is mostly the initial offset, shared by every controller: the
    block's overview line picks and shows the final error."""
    import json

    from koopcli.report.overview import control_line

    def block(final: float, rms: float, label: str) -> dict:
        iv = {"mean": final, "low": final - 0.001, "high": final + 0.001}
        return {"label": label, "subsets": {"all": {
            "final_error": iv, "rms_error": {"mean": rms, "low": rms, "high": rms},
            "success": {"rate": 0.9}}}}

    metrics = {"controllers": {
        "koopman_mpc_a": block(0.020, 0.300, "Koopman MPC (a)"),  # lower RMS, worse end
        "koopman_mpc_b": block(0.008, 0.309, "Koopman MPC (b)"),
        "nmpc": block(0.011, 0.308, "NMPC"),
    }}
    (tmp_path / "block_u").mkdir()
    (tmp_path / "block_u" / "control_metrics.json").write_text(json.dumps(metrics))
    line = control_line("block_u", tmp_path)
    assert line is not None and "final position error" in line
    assert "Koopman MPC (b) 8 [7, 9] mm" in line and "Koopman MPC (a)" not in line
