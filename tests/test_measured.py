"""Prediction from measured states (koopcli.stages.measured and evaluate's ``measured``):
starts inside the windows and fixed by the seed, exact models score 0, and the stage writes
the block through the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from koopcli.io import artefacts as a
from koopcli.io.artefacts import Split
from koopcli.metrics_schema import load_metrics
from koopcli.models import MODELS, FitContext, LinearKoopman, TrainingSet
from koopcli.models.constant_velocity import ConstantVelocityModel
from koopcli.observables.identity import IdentityLift
from koopcli.params import parse_params
from koopcli.stages import measured as ms
from koopcli.stages import train

from .conftest import koop, write_block_trajectories, write_params

HORIZONS = (5, 10, 20)


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


# --- start drawing ----------------------------------------------------------------------------


def test_starts_lie_inside_the_windows_and_are_fixed_by_the_seed() -> None:
    end = np.array([100, 40, 20, 15, 8, 3, 0, 24])
    starts = ms.draw_starts(end, HORIZONS, 6, rng(3))
    assert starts.shape == (8, 6) and starts.dtype == np.int64
    for e, row in zip(end, starts, strict=True):
        used = row[row >= 0]
        high = e - 20 if e >= 20 else max(e - 5, 0)
        assert used.min() >= 0 and used.max() <= high
        assert np.array_equal(used, np.unique(used))  # sorted, without replacement
        # every candidate once when there are fewer than the slots
        assert used.size == min(6, high + 1)
        assert np.all(row[used.size:] == -1)
    assert starts[6].tolist() == [0, -1, -1, -1, -1, -1]
    np.testing.assert_array_equal(starts, ms.draw_starts(end, HORIZONS, 6, rng(3)))
    assert not np.array_equal(starts, ms.draw_starts(end, HORIZONS, 6, rng(4)))


def test_each_horizon_is_scored_only_inside_the_stored_window() -> None:
    x = np.zeros((3, 31, 2))
    end = np.array([30, 12, 30])
    last = np.array([30, 14, 30])
    batch = ms.prepare(x, None, end, last, HORIZONS, 4, rng())
    assert batch.n_steps == 20 and batch.truth.shape == (batch.n_pairs, 21, 2)
    for h in HORIZONS:
        s = batch.starts
        np.testing.assert_array_equal(batch.scored[h], (s >= 0) & (s + h <= last[:, None]))
    # drop 1 (window 12 < 20): starts in 0..7, h=20 never fits in its 15 stored samples
    assert batch.starts[1].max() <= 7
    assert batch.covered(20).tolist() == [True, False, True]
    assert batch.n_scored(5) == 12 and batch.n_scored(20) == 8
    # rollouts run as far as the longest scored horizon
    reach = batch.reach()
    assert reach[batch.drop == 1].max() == 10 and np.all(reach[batch.drop != 1] == 20)
    # truth past the stored samples is NaN (never scored)
    short = ms.prepare(np.ones((1, 12, 2)), None, np.array([11]), np.array([11]), HORIZONS, 4,
                       rng())
    s = short.starts[short.drop, short.slot]
    past = s[:, None] + np.arange(short.n_steps + 1)[None, :] > 11
    assert short.n_steps == 11 and past.any() and np.isnan(short.truth[past]).all()
    assert np.all(short.truth[~past] == 1.0)


def test_horizons_longer_than_every_window_score_nowhere() -> None:
    x = np.zeros((2, 11, 2))
    batch = ms.prepare(x, None, np.array([10, 10]), np.array([10, 10]), (5, 50), 3, rng())
    assert batch.n_steps == 10
    pred = ms.rollouts([LinearKoopman(np.eye(2), np.eye(2), IdentityLift(2))], batch)
    errors = ms.score(pred, batch, np.ones(2), [0])
    assert np.all(errors["h5"] == 0.0) and np.isnan(errors["h50"]).all()
    assert batch.n_scored(50) == 0


# --- exact models score 0 ---------------------------------------------------------------------

A = np.array([[0.98, 0.1], [-0.1, 0.97]])
B = np.array([[0.0], [0.05]])


def linear_drops(n: int, n_steps: int, seed: int, with_u: bool) -> tuple[np.ndarray, np.ndarray]:
    g = rng(seed)
    x = np.empty((n, n_steps, 2))
    u = g.uniform(-1, 1, size=(n, n_steps - 1, 1)) if with_u else np.zeros((n, n_steps - 1, 1))
    x[:, 0] = g.uniform(-1, 1, size=(n, 2))
    for t in range(1, n_steps):
        x[:, t] = x[:, t - 1] @ A.T + u[:, t - 1] @ B.T
    return x, u


def pose_error(model, x, u, end, last, per_drop=5):
    batch = ms.prepare(x, u, end, last, HORIZONS, per_drop, rng(1))
    pred = ms.rollouts([model, model], batch, chunk=7)  # two members, ragged chunks
    return batch, ms.score(pred, batch, x.reshape(-1, 2).std(0), [0, 1])


@pytest.mark.parametrize("with_u", [False, True])
def test_an_exact_linear_model_scores_zero_from_measured_states(with_u: bool) -> None:
    x, u = linear_drops(6, 41, seed=2, with_u=with_u)
    model = LinearKoopman(A, np.eye(2), IdentityLift(2), B if with_u else None)
    end = np.array([40, 35, 30, 25, 12, 40])
    batch, errors = pose_error(model, x, u if with_u else None, end, np.full(6, 40))
    assert set(errors) == {"h5", "h10", "h20"}
    for err in errors.values():
        assert err.shape == (2, 6)
        assert np.nanmax(err) < 1e-12
    # the inputs are aligned: a model that ignores them is wrong where they act
    if with_u:
        blind = LinearKoopman(A, np.eye(2), IdentityLift(2))
        _, wrong = pose_error(blind, x, u, end, np.full(6, 40))
        assert np.nanmin(wrong["h10"]) > 1e-3


def test_freeze_scores_by_hand() -> None:
    x, _ = linear_drops(3, 41, seed=5, with_u=False)
    std = np.array([0.5, 2.0])
    batch = ms.prepare(x, None, np.array([40, 40, 40]), np.array([40, 40, 40]), HORIZONS, 4,
                       rng(2))
    freeze = LinearKoopman(np.eye(2), np.eye(2), IdentityLift(2))
    errors = ms.score(ms.rollouts([freeze], batch), batch, std, [0])
    for h in HORIZONS:
        want = [np.mean([np.sqrt(np.mean(((x[i, s + 1 : s + h + 1, 0] - x[i, s, 0]) / 0.5) ** 2))
                         for s in batch.starts[i]]) for i in range(3)]
        np.testing.assert_allclose(errors[f"h{h}"][0], want, rtol=1e-12)


def test_cv_scores_zero_on_constant_velocity_data() -> None:
    g = rng(7)
    q0, v = g.uniform(-1, 1, (5, 3)), g.uniform(-1, 1, (5, 3))
    t = np.arange(60) * 0.01
    q = q0[:, None] + t[None, :, None] * v[:, None]
    x = np.concatenate([q, np.broadcast_to(v[:, None], q.shape)], axis=-1)
    spec = MODELS["cv"]
    model = spec.estimator(spec.estimator.Config()).fit(TrainingSet.full(x),
                                                       FitContext(seed=0, dt=0.01)).model
    assert isinstance(model, ConstantVelocityModel)
    batch = ms.prepare(x, None, np.full(5, 59), np.full(5, 59), HORIZONS, 8, rng())
    errors = ms.score(ms.rollouts([model], batch), batch, np.ones(6), [0, 1, 2])
    for err in errors.values():
        assert np.max(err) < 1e-12


def test_knn_state_k1_scores_zero_on_a_validation_drop_equal_to_a_training_drop() -> None:
    x, _ = linear_drops(8, 41, seed=3, with_u=False)
    length = np.array([41, 30, 41, 25, 41, 41, 35, 41])
    spec = MODELS["knn_state"]
    model = spec.estimator(spec.estimator.Config(k=1)).fit(TrainingSet(x, length),
                                                          FitContext(seed=0)).model
    val = x[[0, 2, 6]]
    last = length[[0, 2, 6]] - 1
    batch = ms.prepare(val, None, last, last, HORIZONS, 6, rng(4))
    errors = ms.score(ms.rollouts([model], batch), batch, np.ones(2), [0, 1])
    for err in errors.values():
        assert np.all(np.isfinite(err)) and np.max(err) < 1e-14


# --- the stage through the CLI ----------------------------------------------------------------


def test_cli_evaluate_writes_the_measured_block_and_it_parses(tmp_path: Path) -> None:
    raw = {
        "seed": 0,
        "systems": {"block": "block"},
        "models": ["dmd", "freeze", "cv", "knn_state"],
        "rbf_models": [],
        "simulate": {"block": {"n_train": 10, "n_val": 4, "duration": 0.4, "dt": 0.01}},
        "train": {"block": {"stride": 1, "dmd": {"ridge": 0.0}, "freeze": {}, "cv": {},
                            "knn_state": {"k": 1}}},
        "evaluate": {"horizons": [5, 20], "n_boot": 100,
                     "measured": {"starts_per_drop": 4, "horizons": [5, 10, 30]}},
    }
    params = parse_params(raw)
    params_path = write_params(tmp_path / "params.yaml", raw)
    x, _ = linear_drops(10, 41, seed=0, with_u=False)
    affine = x + np.array([0.01, -0.02])  # dmd (with its constant) is exact on x + c too
    task_end = np.array([40, 35, 30, 25, 40, 40, 20, 40, 40, 40])
    t = np.arange(41) * 0.01
    train_split = Split(t, affine, per_trajectory={"task_end": task_end,
                                                   "eval_end": task_end.copy()})
    # validation drops equal to training drops 0, 1, 4, 6: knn_state with k = 1 is exact
    pick = [0, 1, 4, 6]
    val_split = Split(t, affine[pick], per_trajectory={
        "task_end": task_end[pick], "eval_end": np.array([40, 30, 40, 12])})
    data = tmp_path / "data"
    path = a.trajectories_path(data, "block")
    write_block_trajectories(path, train_split, val_split, params)
    for model in raw["models"]:
        train.run(params, "block", model, path, None, a.model_path(data, "block", model))
    result = koop("eval", "--system", "block", "--params", params_path, "--data-dir", data)
    assert result.exit_code == 0, result.output

    metrics_path = a.metrics_path(data, "block")
    summary = json.loads(metrics_path.read_text())
    parsed = load_metrics(metrics_path)
    measured = summary["measured"]
    assert parsed.measured.horizons == measured["horizons"] == ["h5", "h10", "h30"]
    # drop 1 (eval_end 30 = h_max) has the one start 0; drop 3 (eval_end 12 < 30) starts
    # in 0..7, and h30 fits there only if s + 30 <= its task_end 20: never
    assert measured["starts_per_drop"] == 4 and measured["n_pairs"] == 13
    assert measured["n_scored"] == {"h5": 13, "h10": 13, "h30": 9}
    assert measured["n_drops"] == {"h5": 4, "h10": 4, "h30": 3}
    assert summary["horizon_coverage"] == {"h5": 4, "h20": 3, "to_end": 4}
    assert set(measured["models"]) == set(summary["models"])
    for model in ("dmd", "knn_state"):
        for key in ("h5", "h10", "h30"):
            iv = measured["models"][model]["pose_nrmse"][key]
            assert iv["mean"] < 1e-9 and iv["n_drops"] == measured["n_drops"][key]
    assert measured["models"]["freeze"]["pose_nrmse"]["h10"]["mean"] > 1e-3
    n_models = len(raw["models"])
    for key in measured["horizons"]:
        pairs = measured["comparisons"][key]
        assert len(pairs) == n_models * (n_models - 1) // 2
        assert all(p["n_drops"] == measured["n_drops"][key] for p in pairs)
    # per-drop errors in eval.zarr under each model, NaN where a horizon covers no start
    ev = a.read_eval(a.eval_path(data, "block"), "block")
    merr = ev.models["freeze"]["merr_h30"]
    assert merr.shape == (1, 4) and np.isnan(merr[0, 3]) and np.isfinite(merr[0, :3]).all()
    np.testing.assert_allclose(
        np.mean(merr[0, :3]), measured["models"]["freeze"]["pose_nrmse"]["h30"]["mean"])


def test_pose_error_in_display_units_by_hand() -> None:
    """Each pose state's RMS error over steps 1..h in its display unit (issue 32), per drop
    the mean over its scored starts, as the nRMSE is."""
    rng = np.random.default_rng(0)
    x = rng.normal(size=(3, 30, 2))
    end = np.array([29, 20, 25])
    batch = ms.prepare(x, None, end, end, (5, 10), 4, np.random.default_rng(1))
    # freeze: the measured state held
    pred = np.repeat(batch.x0[None, :, None, :], batch.n_steps + 1, axis=2)
    got = ms.score_pose_error(pred, batch, [0], [1e3])
    assert set(got) == {"h5", "h10"} and got["h5"].shape == (1, 3, 1)
    for key, h in (("h5", 5), ("h10", 10)):
        for i in range(3):
            starts = batch.starts[i][batch.scored[h][i]]
            want = np.mean([np.sqrt(np.mean((1e3 * (x[i, s + 1 : s + h + 1, 0] - x[i, s, 0]))
                                            ** 2)) for s in starts])
            assert got[key][0, i, 0] == pytest.approx(want, rel=1e-12)
    # one pose state: the display-unit error is the nRMSE times its std and scale
    std = np.array([0.5, 2.0])
    nrmse = ms.score(pred, batch, std, [0])
    for key in got:
        np.testing.assert_allclose(got[key][..., 0], nrmse[key] * 0.5 * 1e3, rtol=1e-12)
