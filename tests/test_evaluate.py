"""The evaluate stage: per-drop errors masked by each drop's end and the horizon, and the
whole stage on hand-made artefacts where every number is known."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from koopcli.errors import KoopError
from koopcli.io import artefacts as a
from koopcli.io.artefacts import Split
from koopcli.params import parse_params
from koopcli.stages import evaluate, train
from koopcli.stages.evaluate import TO_END, horizon_keys, per_drop_rms

from .conftest import write_block_trajectories


def test_per_drop_rms_masks_by_end_and_horizon() -> None:
    # drop i has error e_t = t + 10 i at step t; step 0 never counts
    nerr = np.arange(6.0)[None, :] + 10.0 * np.arange(3)[:, None]
    end = np.array([5, 2, 1])

    def rms(values):
        values = np.asarray(values, dtype=float)
        return np.sqrt(np.mean(values**2))

    np.testing.assert_allclose(
        per_drop_rms(nerr, end, None), [rms([1, 2, 3, 4, 5]), rms([11, 12]), 21.0]
    )
    np.testing.assert_allclose(per_drop_rms(nerr, end, 3), [rms([1, 2, 3]), rms([11, 12]), 21.0])
    np.testing.assert_allclose(per_drop_rms(nerr, end, 1), [1.0, 11.0, 21.0])
    # leading axes (members) are kept; errors past a drop's end never leak in
    members = np.stack([nerr, np.where(np.arange(6) > 2, np.inf, nerr)])
    got = per_drop_rms(members, np.array([2, 2, 2]), None)
    assert got.shape == (2, 3)
    np.testing.assert_allclose(got[0], got[1])
    # an error that diverged inside the window shows as inf/NaN, not as a number
    assert not np.isfinite(per_drop_rms(members, np.array([5, 5, 5]), None)[1]).any()


def test_horizon_keys() -> None:
    assert horizon_keys((10, 50)) == ["h10", "h50", TO_END]


# --- the stage on an exactly affine "block" ------------------------------------------------

A = np.array([[0.98, 0.1], [-0.1, 0.97]])
B = np.array([0.01, -0.02])
N_STEPS = 41


def affine(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.empty((n, N_STEPS, 2))
    x[:, 0] = rng.uniform(-1, 1, size=(n, 2))
    for t in range(1, N_STEPS):
        x[:, t] = x[:, t - 1] @ A.T + B
    return x


@pytest.fixture
def exact_study(tmp_path: Path):
    """Hand-made trajectories of an affine map, DMD (exact on it) and freeze trained."""
    raw = {
        "seed": 0,
        "systems": {"block": "block"},
        "models": ["dmd", "freeze"],
        "rbf_models": [],
        "simulate": {"block": {"n_train": 10, "n_val": 4, "duration": 0.4, "dt": 0.01}},
        "train": {"block": {"stride": 1, "dmd": {"ridge": 0.0}, "freeze": {}}},
        "evaluate": {"horizons": [5, 20], "n_boot": 100},
    }
    params = parse_params(raw)
    t = np.arange(N_STEPS) * 0.01
    train_x, val_x = affine(10, 0), affine(4, 1)
    task_end = np.array([40, 35, 30, 25, 40, 40, 20, 40, 40, 40])
    train_split = Split(
        t, train_x, per_trajectory={"task_end": task_end, "eval_end": task_end.copy()}
    )
    val_split = Split(
        t,
        val_x,
        per_trajectory={
            "task_end": np.array([40, 40, 40, 40]),
            "eval_end": np.array([40, 30, 20, 10]),
        },
    )
    data = tmp_path / "data"
    path = a.trajectories_path(data, "block")
    write_block_trajectories(path, train_split, val_split, params)
    for model in ("dmd", "freeze"):
        train.run(params, "block", model, path, None, a.model_path(data, "block", model))
    return params, data, path, train_x, task_end, val_x


def test_exact_model_scores_zero_and_freeze_scores_by_hand(exact_study) -> None:
    params, data, path, train_x, task_end, val_x = exact_study
    metrics_path = a.metrics_path(data, "block")
    summary = evaluate.run(params, "block", data, path, a.eval_path(data, "block"), metrics_path)
    assert json.loads(metrics_path.read_text()) == summary
    dmd = summary["models"]["dmd"]
    for key in ("h5", "h20", TO_END):
        assert dmd["pose_nrmse"][key]["mean"] < 1e-9
        assert dmd["nrmse"][key]["mean"] < 1e-9
    # normalisation: the std of the training states inside their task windows
    inside = np.arange(N_STEPS)[None, :] < (task_end + 1)[:, None]
    std = train_x[inside].std(axis=0)
    np.testing.assert_allclose(summary["normalisation_std"], std, rtol=1e-12)
    # freeze: RMS over steps 1..min(h, eval_end) of (x_t - x_0) / std, pose = x only
    pose = (val_x[..., 0] - val_x[:, :1, 0]) / std[0]
    ends = np.array([40, 30, 20, 10])
    for key, h in (("h5", 5), ("h20", 20), (TO_END, None)):
        stop = ends if h is None else np.minimum(ends, h)
        want = [np.sqrt(np.mean(pose[i, 1 : stop[i] + 1] ** 2)) for i in range(4)]
        got = summary["models"]["freeze"]["pose_nrmse"][key]
        assert got["mean"] == pytest.approx(np.mean(want), rel=1e-12)
        assert got["n_drops"] == 4
    # x in mm in the physical-unit table
    want_mm = np.mean(
        [
            np.sqrt(np.mean((1e3 * (val_x[i, 1 : e + 1, 0] - val_x[i, 0, 0])) ** 2))
            for i, e in enumerate(ends)
        ]
    )
    assert summary["models"]["freeze"]["pose_rmse"]["x"]["mean"] == pytest.approx(want_mm)
    assert summary["eval_end_steps"] == {"min": 10, "median": 25.0, "max": 40}
    # dmd beats freeze on the same drops, and the pair is listed once
    pair = [
        c
        for c in summary["comparisons"][TO_END]
        if {c["model_a"], c["model_b"]} == {"dmd", "freeze"}
    ]
    assert len(pair) == 1 and pair[0]["n_drops"] == 4
    # curves: the drops still before their end are averaged, step by step
    rows = list(csv.DictReader(a.plots_path(data, "block", "freeze").open()))
    assert len(rows) == 41
    counts = {int(r["step"]): int(r["n_drops"]) for r in rows}
    assert (counts[10], counts[11], counts[21], counts[31], counts[40]) == (4, 3, 2, 1, 1)
    assert float(rows[7]["pose_nrmse_mean"]) == pytest.approx(np.mean(np.abs(pose[:, 7])), rel=1e-5)
    ev = a.read_eval(a.eval_path(data, "block"), "block")
    np.testing.assert_array_equal(ev.eval_end, ends)
    np.testing.assert_allclose(ev.models["dmd"]["x_pred"], val_x, atol=1e-6)  # float32
    assert ev.models["dmd"]["err_to_end"].shape == (1, 4)
    assert "eig_real" in ev.models["dmd"]


def test_pose_error_in_display_units_from_rest_and_measured(exact_study) -> None:
    """The answers table's numbers (issue 32): each pose state's RMS in its display unit over
    the headline's steps, with the headline's intervals."""
    params, data, path, train_x, task_end, val_x = exact_study
    summary = evaluate.run(params, "block", data, path, a.eval_path(data, "block"),
                           a.metrics_path(data, "block"))
    std = summary["normalisation_std"][0]
    for name in ("dmd", "freeze"):
        rest = summary["models"][name]
        # the pose (x) and the velocity the block also reports in physical units (m/s)
        assert set(rest["pose_error"]) == {"x", "xdot"}
        assert rest["pose_units"] == {"x": "mm", "xdot": "m/s"}
        # from rest: the RMS of pose_rmse (same steps), its interval from the family
        assert rest["pose_error"]["x"]["mean"] == pytest.approx(rest["pose_rmse"]["x"]["mean"],
                                                                rel=1e-12, abs=1e-12)
        # the block's pose is x alone: mm = nRMSE * std(x) * 1e3, from rest and measured
        assert rest["pose_error"]["x"]["mean"] == pytest.approx(
            rest["pose_nrmse"][TO_END]["mean"] * std * 1e3, rel=1e-9, abs=1e-9)
        measured = summary["measured"]["models"][name]
        assert set(measured["pose_error"]) == set(summary["measured"]["horizons"])
        scored = 0
        for key, states in measured["pose_error"].items():
            nrmse = measured["pose_nrmse"][key]["mean"]
            if nrmse is None:  # a horizon longer than every window: scored nowhere
                assert states["x"]["mean"] is None
                continue
            scored += 1
            assert states["x"]["mean"] == pytest.approx(nrmse * std * 1e3, rel=1e-9, abs=1e-9)
            assert states["xdot"]["mean"] >= 0.0
            assert states["x"]["n_drops"] == measured["pose_nrmse"][key]["n_drops"]
        assert scored >= 1
    freeze = summary["models"]["freeze"]["pose_error"]["x"]
    assert freeze["ci_low"] < freeze["mean"] < freeze["ci_high"]
    # two yardsticks and no Koopman model: no primary pair, every pair secondary
    assert all(not c["primary"] and c["exploratory"] and c["question"] is None
               for c in summary["comparisons"][TO_END])


def test_evaluate_refuses_a_model_of_another_stride(exact_study) -> None:
    params, data, path, *_ = exact_study
    raw = params.dump()
    raw["train"]["block"]["stride"] = 2
    other = parse_params(raw)
    with pytest.raises(KoopError, match="dmd.zarr: stale.*koop train --system block --model dmd"):
        evaluate.run(
            other, "block", data, path, a.eval_path(data, "block"), a.metrics_path(data, "block")
        )
