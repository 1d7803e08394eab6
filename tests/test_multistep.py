"""Multi-step refinement (``<base>_ms``): it starts from the one-step fit, lowers the
held-out multi-step error, keeps the spectral radius bounded and is repeatable."""

from __future__ import annotations

import numpy as np
import pytest

from koopcli.models import MODELS, FitContext, LinearKoopman, TrainingSet
from koopcli.models.edmd import EdmdConfig, EdmdRbf
from koopcli.models.linear_fit import accumulate_gram
from koopcli.models.multistep import MultiStep, MultiStepConfig, one_step_gram
from koopcli.observables.rbf import Rbf, RbfConfig, RbfLift
from tests.test_models import smooth_block


@pytest.fixture(scope="module")
def training() -> TrainingSet:
    x = smooth_block(n_traj=40, n_steps=60, seed=3)
    return TrainingSet.full(x)


@pytest.fixture(scope="module")
def rbf(training: TrainingSet) -> RbfLift:
    return Rbf(RbfConfig(n_centers=12, eps=1.0, placement="kmeans", kmeans_n_init=1)).fit(
        training.samples(), np.random.default_rng(0), None)


@pytest.fixture(scope="module")
def base(training: TrainingSet, rbf: RbfLift) -> LinearKoopman:
    return EdmdRbf(EdmdConfig()).fit(training, FitContext(seed=0, rbf=rbf)).model


def refine(training, base, seed: int = 1, **kw):
    cfg = MultiStepConfig(**({"n_drops": 40, "max_iters": 8, "patience": 3} | kw))
    return MultiStep(cfg).fit(training, FitContext(seed=seed, base=base))


def test_registry_names_a_base_for_every_multistep_model() -> None:
    refining = {n: s.refines for n, s in MODELS.items() if s.refines and not s.needs_inputs}
    assert refining["rbf_ms"] == "rbf" and refining["poly_ms"] == "poly"
    for name, base in refining.items():
        assert name == f"{base}_ms" and base in MODELS and MODELS[base].refines is None


def test_refinement_lowers_the_held_out_multistep_loss(training, base) -> None:
    result = refine(training, base)
    info = result.info
    assert info["best_val_loss"] < info["initial_val_loss"]
    assert info["stop_reason"] in ("patience", "max_iters")
    model = result.model
    assert np.max(np.abs(np.linalg.eigvals(model.K))) <= 1.0 + 1e-9
    np.testing.assert_array_equal(model.C, base.C)
    assert model.lift is base.lift
    lengths = {len(v) for v in result.history.values()}
    assert lengths == {info["stopped_epoch"] + 1}


def test_the_kept_model_is_best_on_the_held_out_drops(training, base) -> None:
    result = refine(training, base)
    val = np.asarray(result.history["val_loss"])
    assert result.info["best_val_loss"] == pytest.approx(val.min())
    assert int(np.argmin(val)) == result.info["best_epoch"]


def test_refinement_is_repeatable_and_seeded(training, base) -> None:
    a, b = refine(training, base, seed=5), refine(training, base, seed=5)
    np.testing.assert_array_equal(a.model.K, b.model.K)
    c = refine(training, base, seed=6)
    assert not np.array_equal(a.model.K, c.model.K)


def test_an_exact_linear_model_is_left_as_good_as_it_is() -> None:
    rng = np.random.default_rng(0)
    A = np.array([[0.99, 0.05], [-0.05, 0.98]])
    x = np.empty((20, 40, 2))
    x[:, 0] = rng.uniform(-1, 1, (20, 2))
    for t in range(39):
        x[:, t + 1] = x[:, t] @ A.T
    from koopcli.models.edmd import Dmd

    data = TrainingSet.full(x)
    base = Dmd(EdmdConfig()).fit(data, FitContext(seed=0)).model
    result = refine(data, base)
    assert result.info["initial_val_loss"] < 1e-14
    pred = result.model.rollout(x[:, 0], 39)
    np.testing.assert_allclose(pred, x, atol=1e-8)


def test_inputs_refine_b_as_well() -> None:
    rng = np.random.default_rng(1)
    n_traj, n_steps = 30, 50
    u = rng.uniform(-1, 1, (n_traj, n_steps - 1, 1))
    x = np.zeros((n_traj, n_steps, 2))
    x[:, 0] = rng.uniform(-1, 1, (n_traj, 2))
    for t in range(n_steps - 1):
        p, v = x[:, t, 0], x[:, t, 1]
        x[:, t + 1, 0] = p + 0.05 * v
        x[:, t + 1, 1] = v + 0.05 * (-4 * p - np.tanh(v / 0.2) + u[:, t, 0])
    data = TrainingSet.full(x, u)
    lift = Rbf(RbfConfig(n_centers=10, eps=1.0, placement="kmeans", kmeans_n_init=1)).fit(
        data.samples(), np.random.default_rng(0), None)
    base = EdmdRbf(EdmdConfig()).fit(data, FitContext(seed=0, rbf=lift)).model
    assert base.B is not None
    result = refine(data, base)
    assert result.model.B is not None and result.model.B.shape == base.B.shape
    assert result.info["best_val_loss"] <= result.info["initial_val_loss"]
    assert np.all(np.isfinite(result.model.rollout(x[:, 0], 49, u)))


def test_a_missing_base_is_refused(training) -> None:
    with pytest.raises(ValueError, match="train its base model first"):
        MultiStep(MultiStepConfig()).fit(training, FitContext(seed=0))


def test_one_step_gram_is_the_edmd_gram(training, base) -> None:
    G, A, n = one_step_gram(base.lift, training.x, None, training.length)
    G2, A2, n2 = accumulate_gram(base.lift, training)
    assert n == n2
    np.testing.assert_allclose(G, G2, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(A, A2, rtol=1e-12, atol=1e-9)


def test_the_cli_trains_a_refined_model_from_its_base_and_evaluate_refuses_a_stale_one(
    tmp_path,
) -> None:
    from tests.conftest import koop, tiny_params_dict, write_params

    raw = tiny_params_dict()
    raw |= {"models": ["freeze"], "rbf_models": ["rbf"], "multistep": ["rbf"]}
    raw["cluster_rbf"]["block"].pop("rbf_uniform")
    raw["train"]["block"] = {"stride": 1, "freeze": {}, "rbf": {"ridge": 1e-8},
                             "rbf_ms": {"max_iters": 2, "n_drops": 8}}
    params = write_params(tmp_path / "params.yaml", raw)
    data = tmp_path / "data"
    common = ["--system", "block", "--params", params, "--data-dir", data]
    for step in (["simulate"], ["cluster-rbf", "--model", "rbf"]):
        assert koop(step[0], *common, *step[1:]).exit_code == 0
    early = koop("train", *common, "--model", "rbf_ms")
    assert early.exit_code == 2 and "rbf.zarr: not found" in early.output
    assert "Traceback" not in early.output
    assert not (data / "block" / "models" / "rbf_ms.zarr").exists()
    for model in ("freeze", "rbf", "rbf_ms"):
        result = koop("train", *common, "--model", model)
        assert result.exit_code == 0, result.output
    assert koop("evaluate", *common).exit_code == 0
    # rbf refitted with other params (and rbf_ms not): the refined model is stale
    raw["train"]["block"]["rbf"] = {"ridge": 1e-6}
    write_params(params, raw)
    assert koop("train", *common, "--model", "rbf").exit_code == 0
    stale = koop("evaluate", *common)
    assert stale.exit_code == 2 and "rbf_ms.zarr: stale" in stale.output
