"""Contract of every model family in ``MODELS``: it fits on a tiny training set, predicts
with the documented shapes and survives ``write_model``/``read_model`` bit for bit."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from koopcli.io.artefacts import read_model, write_model
from koopcli.models import FITTED, MODELS, FitContext, LinearKoopman, TrainingSet, get_model
from koopcli.observables import Concat, RbfLift, lift_from_arrays
from koopcli.observables.rbf import Rbf, RbfConfig

DEEP_TINY = {
    "n_observables": 3,
    "hidden_widths": [6],
    "k": 3,
    "max_epochs": 1,
    "windows_per_epoch": 32,
    "batch_size": 16,
    "val_windows": 16,
    "device": "cpu",
}
SMALL = {"knn": {"k": 2}, "poly": {"degree": 2}}


def tiny_config(name: str) -> dict:
    """The smallest settings of each family (deep models: one short epoch on the CPU)."""
    return dict(DEEP_TINY) if MODELS[name].deep else dict(SMALL.get(name, {}))


def smooth_block(n_traj: int = 8, n_steps: int = 25, seed: int = 0) -> np.ndarray:
    """Explicit Euler of x'' = -10 x - 2 tanh(v / 0.1), dt 0.02."""
    rng = np.random.default_rng(seed)
    x = np.empty((n_traj, n_steps, 2))
    x[:, 0] = rng.uniform(-1.0, 1.0, size=(n_traj, 2))
    for t in range(1, n_steps):
        p, v = x[:, t - 1, 0], x[:, t - 1, 1]
        x[:, t, 0] = p + 0.02 * v
        x[:, t, 1] = v + 0.02 * (-10.0 * p - 2.0 * np.tanh(v / 0.1))
    return x


@pytest.fixture(scope="module")
def training() -> TrainingSet:
    x = smooth_block()
    length = np.array([25, 20, 25, 12, 25, 25, 18, 25])
    return TrainingSet(x, length, np.abs(x[..., 1]) < 0.2)


@pytest.fixture(scope="module")
def rbf(training: TrainingSet) -> RbfLift:
    return Rbf(RbfConfig(n_centers=5, eps="nearest", placement="kmeans", kmeans_n_init=1)).fit(
        training.samples(), np.random.default_rng(0), training.focus_samples()
    )


def fit(name: str, training: TrainingSet, rbf: RbfLift, seed: int = 0):
    spec = MODELS[name]
    config = spec.estimator.Config.model_validate(tiny_config(name))
    # dt: smooth_block's step, as `koop train` passes the model step (cv needs it)
    # a refining model (<base>_ms) starts from its base's fit, as `koop train` loads it
    base = fit(spec.refines, training, rbf, seed).model if spec.refines else None
    context = FitContext(seed=seed, rbf=rbf if spec.uses_rbf else None, device="cpu",
                         dt=0.02, base=base)
    return spec.estimator(config).fit(training, context)


@pytest.mark.parametrize("name", sorted(n for n, s in MODELS.items() if not s.needs_inputs))
def test_every_model_fits_predicts_and_round_trips(
    name: str, training: TrainingSet, rbf: RbfLift, tmp_path: Path
) -> None:
    result = fit(name, training, rbf)
    model = result.model
    assert model.kind in FITTED and isinstance(model, FITTED[model.kind])
    assert model.n_state == 2
    x0 = training.x[:, 0]
    pred = model.rollout(x0, 20)
    assert pred.shape == (8, 21, 2) and np.all(np.isfinite(pred))
    if isinstance(model, LinearKoopman):
        assert model.K.shape == (model.n_lift, model.n_lift)
        assert model.C.shape == (2, model.n_lift)
        np.testing.assert_array_equal(pred[:, 0], x0)  # C = [I 0]: step 0 is the state
        np.testing.assert_array_equal(model.C, np.eye(2, model.n_lift))
        if MODELS[name].uses_rbf:
            assert isinstance(model.lift, Concat)
            assert any(
                isinstance(p, RbfLift) and np.array_equal(p.centers, rbf.centers)
                for p in model.lift.parts
            )
    else:
        assert model.n_lift is None and model.spectrum() is None
    json.dumps(model.attrs())  # plain JSON
    path = tmp_path / f"{name}.zarr"
    attrs = {
        "entry": "block",
        "model": name,
        "stride": 1,
        "dt_model": 0.02,
        "inputs": {"trajectories": "fp"},
        "fingerprint": "fp2",
    }
    write_model(path, [model, model], attrs)
    loaded = read_model(path, "block", name)
    assert len(loaded.members) == 2
    for back in loaded.members:
        assert type(back) is type(model)
        np.testing.assert_array_equal(back.rollout(x0, 20), pred)
        assert back.parameter_count() == model.parameter_count()
        if model.spectrum() is not None:
            np.testing.assert_array_equal(back.spectrum(), model.spectrum())


@pytest.mark.parametrize("name", sorted(MODELS))
def test_every_model_config_is_strict_and_device_only_where_deep(name: str) -> None:
    spec = MODELS[name]
    fields = spec.estimator.Config.model_fields
    assert ("device" in fields) == spec.uses_torch
    with pytest.raises(ValueError, match="Extra inputs"):
        spec.estimator.Config.model_validate({"no_such_setting": 1})
    spec.estimator.Config()  # the defaults validate


def test_registry_facts() -> None:
    for name, spec in MODELS.items():
        assert spec.role in ("koopman", "yardstick"), name
        assert spec.description
    colours = [spec.colour for spec in MODELS.values()]
    assert len(set(colours)) == len(colours), "two models share a colour in the report"
    assert get_model("rbf") is MODELS["rbf"]
    with pytest.raises(KeyError, match="unknown model 'gp'"):
        get_model("gp")


def test_consumers_take_the_yardsticks_they_need_from_the_registry() -> None:
    """Issue 33: a yardstick family says which kind it is; the report looks the kind up, so
    renaming a family (or registering another of a kind) changes the registry alone."""
    from typing import get_args

    from koopcli.models import Yardstick, yardstick
    from koopcli.report import bilinear, peg

    for kind in get_args(Yardstick):
        name = yardstick(kind)
        assert MODELS[name].role == "yardstick" and MODELS[name].variant is None, kind
    assert [yardstick(k) for k in ("lookup_initial", "lookup_state", "linear", "hold")] == [
        "knn", "knn_state", "dmd", "freeze"]
    assert {s.yardstick for s in MODELS.values() if s.role == "koopman"} == {None}
    assert {s.yardstick for s in MODELS.values() if s.variant is not None} == {None}
    assert peg.OUTCOME_REFERENCE == yardstick("lookup_initial")
    assert bilinear.DMD == yardstick("linear")
    with pytest.raises(KeyError, match="0 yardsticks of kind 'oracle'"):
        yardstick("oracle")  # type: ignore[arg-type]


@pytest.mark.parametrize("name", sorted(n for n, s in MODELS.items() if s.uses_rbf))
def test_rbf_models_need_their_rbf_set(name: str, training: TrainingSet) -> None:
    spec = MODELS[name]
    config = spec.estimator.Config.model_validate(tiny_config(name))
    with pytest.raises(ValueError, match="RBF"):
        spec.estimator(config).fit(training, FitContext(seed=0))


def test_linear_koopman_checks_its_shapes(rbf: RbfLift) -> None:
    from koopcli.observables import state_lift

    lift = state_lift(2, rbf)
    with pytest.raises(ValueError, match="square"):
        LinearKoopman(np.zeros((8, 7)), np.eye(2, 8), lift)
    with pytest.raises(ValueError, match="does not match"):
        LinearKoopman(np.eye(8), np.eye(2, 7), lift)
    with pytest.raises(ValueError, match="the lift maps"):
        LinearKoopman(np.eye(9), np.eye(2, 9), lift)
    model = LinearKoopman(np.eye(8), np.eye(2, 8), lift)
    back = LinearKoopman.from_arrays(model.to_arrays(), json.loads(json.dumps(model.attrs())))
    np.testing.assert_array_equal(back.K, model.K)
    assert isinstance(lift_from_arrays(model.to_arrays()["lift"], model.attrs()["lift"]), Concat)


def test_rollout_is_linear_in_the_lifted_state(rbf: RbfLift) -> None:
    from koopcli.observables import state_lift

    rng = np.random.default_rng(0)
    lift = state_lift(2, rbf)
    K = 0.3 * rng.normal(size=(8, 8))
    model = LinearKoopman(K, np.eye(2, 8), lift)
    x0 = rng.normal(size=(3, 2))
    z = model.rollout_lifted(lift.transform(x0), 5)
    for t in range(6):
        np.testing.assert_allclose(
            z[:, t], lift.transform(x0) @ np.linalg.matrix_power(K, t).T, rtol=1e-12, atol=1e-14
        )
    np.testing.assert_allclose(model.rollout(x0, 5), z[..., :2], rtol=0, atol=0)
