"""metrics.json has one typed schema (koopcli.metrics_schema): the shipped files validate
and drift (a key added, renamed or missing) is an error naming the field."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from koopcli.errors import ArtefactError
from koopcli.metrics_schema import TO_END, load_metrics, parse_headline_view, parse_metrics
from koopcli.params import load_params

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = [ROOT / "data" / e / "metrics.json" for e in ("block", "block_u", "peg", "peg_u")]


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.parent.name)
def test_shipped_metrics_validate(path: Path) -> None:
    m = load_metrics(path)
    assert m.entry == path.parent.name
    assert TO_END in m.horizons and set(m.comparisons) == set(m.horizons)
    assert m.params_evaluate == load_params(ROOT / "params.yaml").evaluate
    for model in m.models.values():
        iv = model.headline()
        assert iv.mean is None or iv.ci_low <= iv.mean <= iv.ci_high
    # the scalar view a sweep reads agrees with the full schema
    view = parse_headline_view(json.loads(path.read_text()))
    assert {k: v.n_lift for k, v in view.models.items()} == {
        k: v.n_lift for k, v in m.models.items()}


def test_to_end_is_evaluates_key() -> None:
    from koopcli.stages.evaluate import TO_END as EVAL_TO_END

    assert TO_END == EVAL_TO_END


@pytest.fixture()
def block() -> dict:
    return json.loads(SHIPPED[0].read_text())


def test_an_added_key_is_drift(block: dict) -> None:
    block["models"]["rbf"]["pose_nrmse"]["to_end"]["median"] = 0.1
    with pytest.raises(ArtefactError, match=r"models\.rbf\.pose_nrmse\.to_end\.median"):
        parse_metrics(block)


def test_a_missing_key_is_drift(block: dict) -> None:
    del block["models"]["dmd"]["n_lift"]
    with pytest.raises(ArtefactError, match=r"models\.dmd\.n_lift"):
        parse_metrics(block)


def test_horizons_must_agree(block: dict) -> None:
    del block["models"]["rbf"]["nrmse"]["h10"]
    with pytest.raises(ArtefactError, match="models.rbf.nrmse has horizons"):
        parse_metrics(block)


def test_unreadable_file_names_itself(tmp_path: Path) -> None:
    bad = tmp_path / "metrics.json"
    bad.write_text("{")
    with pytest.raises(ArtefactError, match="unreadable"):
        load_metrics(bad)
    with pytest.raises(ArtefactError, match="missing"):
        load_metrics(tmp_path / "nope.json")


def test_the_physical_errors_name_the_pose_states(block: dict) -> None:
    """``pose_error`` (issue 32) is optional, for metrics written before it; where present,
    it holds every pose state."""
    rbf = block["models"]["rbf"]
    states = block["pose_states"]                  # the block's x and xdot
    rbf["pose_error"] = {s: rbf["pose_rmse"][s] | {"n_seeds": 1} for s in states}
    assert parse_metrics(block).models["rbf"].pose_error is not None
    rbf["pose_error"] = {"theta": rbf["pose_error"]["x"]}
    with pytest.raises(ArtefactError, match=r"models\.rbf\.pose_error has states"):
        parse_metrics(block)


def test_a_primary_pair_names_a_known_question(block: dict) -> None:
    record = block["comparisons"]["to_end"][0]
    record.update(primary=True, question="ordering", equal=False, tolerance=1e-11)
    assert parse_metrics(block).comparisons["to_end"][0].question == "ordering"
    record["question"] = "because"
    with pytest.raises(ArtefactError, match=r"comparisons\.to_end\.0\.question"):
        parse_metrics(block)
