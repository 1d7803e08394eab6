"""Bilinear Koopman models (issue 22): the fitted type, the fit, the re-lifted diagnostic,
the params that list them and the report rows."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from koopcli.errors import ParamsError
from koopcli.models import FITTED, MODELS, FitContext, TrainingSet
from koopcli.models.bilinear import (
    Bilinear,
    BilinearConfig,
    BilinearKoopman,
    input_products,
    relifted_rollout,
    rollout_error,
)
from koopcli.models.linear_fit import fit_edmd
from koopcli.observables import state_lift
from koopcli.params import parse_params

from .conftest import tiny_params_dict

A_TRUE = np.array([[0.95, 0.1], [-0.1, 0.9]])
B_TRUE = np.array([[0.0], [0.2]])
N_TRUE = np.array([[[0.0, 0.05], [-0.08, 0.0]]])  # (m=1, 2, 2)


def bilinear_data(n_traj: int = 30, n_steps: int = 40, seed: int = 0) -> TrainingSet:
    """Trajectories of x+ = A x + B u + u N x (exactly bilinear on z = [x, 1])."""
    rng = np.random.default_rng(seed)
    x = np.empty((n_traj, n_steps, 2))
    u = rng.uniform(-1, 1, (n_traj, n_steps - 1, 1))
    x[:, 0] = rng.uniform(-1, 1, (n_traj, 2))
    for t in range(n_steps - 1):
        xt = x[:, t]
        x[:, t + 1] = xt @ A_TRUE.T + u[:, t] @ B_TRUE.T + u[:, t, :1] * (xt @ N_TRUE[0].T)
    return TrainingSet.full(x, u)


def edmdc_base(data: TrainingSet):
    return fit_edmd(state_lift(2), data, ridge=0.0)


def test_rollout_steps_the_bilinear_recursion():
    rng = np.random.default_rng(1)
    n, m = 4, 2
    lift = state_lift(3)
    K = rng.normal(0, 0.3, (n, n))
    B = rng.normal(0, 1, (n, m))
    N = rng.normal(0, 0.2, (m, n, n))
    model = BilinearKoopman(K, np.eye(3, n), lift, B, N)
    x0 = rng.normal(size=(5, 3))
    u = rng.normal(size=(5, 7, m))
    z = lift.transform(x0)
    want = [z]
    for t in range(7):
        z = np.stack([K @ zi + B @ ui + sum(ui[i] * N[i] @ zi for i in range(m))
                      for zi, ui in zip(z, u[:, t], strict=True)])
        want.append(z)
    got = model.rollout_lifted(lift.transform(x0), 7, u)
    np.testing.assert_allclose(got, np.stack(want, axis=1), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(model.transition(u[0, 0]), K + u[0, 0, 0] * N[0] + u[0, 0, 1] * N[1])


def test_artefact_round_trip_and_registry_kind(tmp_path):
    from koopcli.io.artefacts import read_model, write_model

    data = bilinear_data()
    fit = Bilinear(BilinearConfig()).fit(data, FitContext(seed=0, base=edmdc_base(data)))
    model = fit.model
    assert FITTED[model.kind] is BilinearKoopman
    path = tmp_path / "dmd_bl.zarr"
    write_model(path, [model], {"entry": "block_u", "model": "dmd_bl", "stride": 1,
                                "dt_model": 0.01, "inputs": {"trajectories": "fp"},
                                "fingerprint": "fp2"})
    back = read_model(path, "block_u", "dmd_bl").members[0]
    assert type(back) is BilinearKoopman and back.parameter_count() == model.parameter_count()
    x0 = data.x[:3, 0]
    np.testing.assert_array_equal(back.rollout(x0, 10, data.u[:3]),
                                  model.rollout(x0, 10, data.u[:3]))
    with pytest.raises(ValueError, match="input"):
        back.rollout(x0, 10)  # a model with inputs needs them


def test_joint_fit_recovers_an_exactly_bilinear_system():
    data = bilinear_data()
    fit = Bilinear(BilinearConfig(refit="joint", ridge=0.0, input_scales=(1.0,))).fit(
        data, FitContext(seed=0, base=edmdc_base(data)))
    model = fit.model
    np.testing.assert_allclose(model.K[:2, :2], A_TRUE, atol=1e-8)
    # u and u * 1 (the constant observable) are the same column: only their sum is identified
    np.testing.assert_allclose(model.B[:2, 0] + model.N[0, :2, 2], B_TRUE[:, 0], atol=1e-8)
    np.testing.assert_allclose(model.N[0, :2, :2], N_TRUE[0], atol=1e-8)
    pred = model.rollout(data.x[:, 0], data.x.shape[1] - 1, data.u)
    np.testing.assert_allclose(pred, data.x, atol=1e-6)


def test_auto_picks_the_bilinear_term_where_it_helps_and_scores_it():
    data = bilinear_data()
    base = edmdc_base(data)
    fit = Bilinear(BilinearConfig()).fit(data, FitContext(seed=0, base=base))
    assert fit.info["input_term_scale"] == 1.0
    std = data.x.reshape(-1, 2).std(0)
    linear_error = rollout_error(base, data.x, data.u, data.length, std)
    assert fit.info["selection_error"] < 1e-4 < linear_error


def test_input_term_at_scale_zero_is_the_base_model():
    data = bilinear_data()
    base = edmdc_base(data)
    fit = Bilinear(BilinearConfig(refit="input_term", input_scales=(0.0,))).fit(
        data, FitContext(seed=0, base=base))
    np.testing.assert_array_equal(fit.model.K, base.K)
    np.testing.assert_array_equal(fit.model.B, base.B)
    assert not fit.model.N.any()


def test_a_rollout_that_overflows_scores_inf():
    data = bilinear_data()
    base = edmdc_base(data)
    wild = BilinearKoopman(base.K, base.C, base.lift, base.B,
                           np.full((1, base.n_lift, base.n_lift), 1e9))
    std = np.ones(2)
    assert rollout_error(wild, data.x, data.u, data.length, std) == float("inf")


def test_a_base_without_inputs_is_refused():
    data = bilinear_data()
    autonomous = fit_edmd(state_lift(2), TrainingSet.full(data.x), ridge=0.0)
    with pytest.raises(ValueError, match="with inputs"):
        Bilinear(BilinearConfig()).fit(data, FitContext(seed=0, base=autonomous))


def test_input_products_are_input_major():
    z = np.arange(6.0).reshape(2, 3)
    u = np.array([[1.0, 10.0], [2.0, 20.0]])
    np.testing.assert_array_equal(input_products(z, u),
                                  [[0, 1, 2, 0, 10, 20], [6, 8, 10, 60, 80, 100]])


def test_relifted_rollout_equals_the_rollout_for_a_lift_that_is_linear_in_x():
    data = bilinear_data()
    base = edmdc_base(data)  # z = [x, 1]: lift(C z) = z along any rollout
    x0, u = data.x[:4, 0], data.u[:4]
    np.testing.assert_allclose(relifted_rollout(base, x0, 12, u), base.rollout(x0, 12, u),
                               atol=1e-12)


def bilinear_study() -> dict:
    raw = tiny_params_dict()
    raw["systems"] = {"block": "block", "block_u": "block"}
    raw["simulate"]["block_u"] = {**raw["simulate"]["block"], "excitation": {"u_max": [9.81]}}
    raw["cluster_rbf"]["block_u"] = copy.deepcopy(raw["cluster_rbf"]["block"])
    raw["train"]["block_u"] = {**copy.deepcopy(raw["train"]["block"]),
                               "rbf_bl": {}, "dmd_bl": {"refit": "joint"}}
    raw["bilinear"] = {"entries": ["block_u"], "bases": ["dmd", "rbf"]}
    return raw


def test_bilinear_models_belong_to_their_entries_only():
    params = parse_params(bilinear_study())
    assert params.models_of("block_u")[-2:] == ("dmd_bl", "rbf_bl")
    assert "rbf_bl" not in params.models_of("block")
    assert params.model_config_for("block_u", "dmd_bl").refit == "joint"


@pytest.mark.parametrize("change, message", [
    (lambda r: r["bilinear"].update(bases=["knn"]), "bilinear.bases: 'knn' has no bilinear"),
    # dmd_bl's block stays while dmd is no longer a base (an absent block takes the defaults)
    (lambda r: r["bilinear"].update(bases=["rbf", "poly"]), "train.block_u.dmd_bl: not a model"),
    (lambda r: r["bilinear"].update(entries=["nope"]), "bilinear.entries: 'nope' is not in"),
    (lambda r: r["train"]["block"].update(rbf_bl={}), "train.block.rbf_bl: not a model"),
    (lambda r: r["bilinear"].update(bases=["rbf_ms"]), "bilinear.bases: 'rbf_ms' has no"),
])
def test_bad_bilinear_params_name_the_field(change, message):
    raw = bilinear_study()
    change(raw)
    with pytest.raises(ParamsError, match=message.replace("(", r"\(")):
        parse_params(raw)


def test_every_bilinear_entry_refines_a_registered_base():
    for name, spec in MODELS.items():
        if name.endswith("_bl"):
            assert spec.needs_inputs and spec.refines in MODELS and spec.estimator is Bilinear


def test_a_bilinear_study_trains_evaluates_and_reports(tmp_path):
    """End to end on a tiny forced block: <base>_bl trains from its base's artefact, evaluate
    scores it with the re-lifted diagnostic beside it, the report holds the comparison."""
    import json

    from .conftest import koop, write_params

    raw = tiny_params_dict()
    raw["simulate"]["block"].update(n_train=30, n_val=6, excitation={"u_max": [9.81]})
    raw["bilinear"] = {"entries": ["block"], "bases": ["dmd", "rbf"]}
    raw["train"]["block"].update(dmd_bl={}, rbf_bl={})
    params = write_params(tmp_path / "params.yaml", raw)
    data, reports = tmp_path / "data", tmp_path / "reports"
    common = ["--system", "block", "--params", params, "--data-dir", data]
    steps = [["simulate", *common], ["cluster-rbf", *common, "--model", "rbf"],
             ["cluster-rbf", *common, "--model", "rbf_uniform"],
             *(["train", *common, "--model", m] for m in
               ("freeze", "dmd", "knn", "poly", "rbf", "rbf_uniform", "dmd_bl", "rbf_bl")),
             ["evaluate", *common],
             ["report", "--params", params, "--data-dir", data, "--out-dir", reports]]
    for step in steps:
        result = koop(*step)
        assert result.exit_code == 0, (step, result.output)
    metrics = json.loads((data / "block" / "metrics.json").read_text())
    assert metrics["models"]["rbf_bl"]["n_input"] == 1
    assert {"poly", "rbf", "rbf_uniform", "rbf_bl"} <= set(metrics["relifted"])
    assert not {"freeze", "dmd", "dmd_bl"} & set(metrics["relifted"])  # yardsticks
    report = (reports / "report.md").read_text()
    assert "Inputs through the lift: linear B against bilinear" in report
    assert "the best bilinear model rbf_bl against DMDc" in report
    # a bilinear model trained from another base is refused by evaluate
    raw["train"]["block"]["rbf"] = {"ridge": 1e-6}
    write_params(params, raw)
    assert koop("train", *common, "--model", "rbf").exit_code == 0
    result = koop("evaluate", *common)
    assert result.exit_code == 2 and "rbf_bl" in result.output
