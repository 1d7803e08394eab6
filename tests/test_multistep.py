"""Multi-step refinement in modal form (``<base>_ms``): the modal form reproduces ``K``, its
closed-form rollouts are the model's, the fit lowers the held-out multi-step error without
any held-out term getting worse, keeps every eigenvalue inside the unit disc, returns the
base unchanged when nothing beats it, and is repeatable."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from koopcli.models import MODELS, FitContext, LinearKoopman, TrainingSet
from koopcli.models.edmd import Dmd, EdmdConfig, EdmdRbf
from koopcli.models.modal import block_matrix, decompose
from koopcli.models.modal_fit import ModalKoopman, causal_convolution
from koopcli.models.multistep import MultiStep, MultiStepConfig
from koopcli.observables import state_lift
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
    cfg = MultiStepConfig(**({"device": "cpu", "n_drops": 40, "max_iters": 60,
                              "eval_every": 5, "patience": 4, "warmup": 5} | kw))
    return MultiStep(cfg).fit(training, FitContext(seed=seed, base=base))


# --- the modal form ------------------------------------------------------------------------


@settings(max_examples=25, deadline=None)
@given(n=st.integers(2, 12), seed=st.integers(0, 10_000))
def test_the_modal_form_reproduces_a_random_matrix(n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    K = rng.normal(size=(n, n)) / np.sqrt(n)
    K *= 0.95 / max(np.abs(np.linalg.eigvals(K)).max(), 1e-12)
    form = decompose(K)
    assert form.n_real + 2 * form.n_pair == n
    np.testing.assert_allclose(form.matrix(), K, atol=1e-9 * form.condition())
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(form.block())),
                               np.sort_complex(np.linalg.eigvals(K)), atol=1e-8)


def test_a_jordan_chain_is_separated_and_stays_inside_the_disc() -> None:
    # free flight under gravity on [y, ydot, 1]: one defective eigenvalue 1 of multiplicity 3
    dt, g = 5e-4, 9.81
    K = np.array([[1.0, dt, -0.5 * g * dt * dt], [0.0, 1.0, -g * dt], [0.0, 0.0, 1.0]])
    form = decompose(K, cond_max=1e8)
    assert form.delta > 0 and form.condition() <= 1e8
    assert np.abs(np.linalg.eigvals(form.block())).max() <= 1.0
    assert form.change < 1e-4
    z = np.array([0.01, 0.0, 1.0])
    ours, true = z.copy(), z.copy()
    Kf = form.matrix()
    for _ in range(100):  # 50 ms of fall at the peg's model step
        ours, true = Kf @ ours, K @ true
    np.testing.assert_allclose(ours, true, atol=2e-4)


def test_the_block_powers_are_the_closed_form() -> None:
    D = block_matrix(np.array([0.9, -0.5]), np.array([0.95]), np.array([0.3]))
    pw = np.linalg.matrix_power(D, 7)
    rho, phi = 0.95 ** 7, 7 * 0.3
    np.testing.assert_allclose(pw[2:, 2:], rho * np.array([[np.cos(phi), np.sin(phi)],
                                                           [-np.sin(phi), np.cos(phi)]]))
    np.testing.assert_allclose(np.diag(pw)[:2], [0.9 ** 7, (-0.5) ** 7])


@settings(max_examples=15, deadline=None)
@given(n=st.integers(2, 9), m=st.integers(0, 2), seed=st.integers(0, 10_000))
def test_closed_form_rollouts_are_the_exported_models_rollouts(n: int, m: int,
                                                               seed: int) -> None:
    rng = np.random.default_rng(seed)
    K = rng.normal(size=(n, n)) / np.sqrt(n)
    K *= 0.97 / np.abs(np.linalg.eigvals(K)).max()
    B = rng.normal(size=(n, m)) if m else None
    C = np.eye(2, n)
    form = decompose(K)
    model = ModalKoopman(form, C @ form.P, None if B is None else np.linalg.solve(form.P, B),
                         phase_scale=0.1)
    with torch.no_grad():  # move every parameter off its start
        for p in model.parameters():
            p.add_(0.05 * torch.as_tensor(rng.normal(size=tuple(p.shape))))
    z0 = rng.normal(size=(4, n))
    u = rng.normal(size=(4, 30, m)) if m else None
    q0 = torch.as_tensor(np.linalg.solve(form.P, z0.T).T)
    ours = model.rollout(q0, 30, None if u is None else torch.as_tensor(u)).detach().numpy()
    K2, B2 = model.export(form.P, B)
    assert np.abs(np.linalg.eigvals(K2)).max() < 1.0
    z, ref = z0.copy(), []
    for t in range(30):
        z = z @ K2.T + (0.0 if B2 is None else u[:, t] @ B2.T)
        ref.append(z @ C.T)
    np.testing.assert_allclose(ours, np.stack(ref, axis=1), atol=1e-9 * form.condition())


def test_causal_convolution_is_the_direct_sum() -> None:
    rng = np.random.default_rng(0)
    h, u = rng.normal(size=(2, 17, 3)), rng.normal(size=(4, 17, 2))
    ours = causal_convolution(torch.as_tensor(h), torch.as_tensor(u)).numpy()
    ref = np.zeros((4, 17, 3))
    for t in range(17):
        for tau in range(t + 1):
            ref[:, t] += u[:, t - tau] @ h[:, tau]
    np.testing.assert_allclose(ours, ref, atol=1e-12)


# --- the fit -------------------------------------------------------------------------------


def test_registry_derives_a_multistep_variant_of_every_linear_family() -> None:
    for name in ("rbf", "rbf_large", "poly", "dkn", "combined", "dmd"):
        spec = MODELS[f"{name}_ms"]
        assert spec.refines == name and spec.variant == "ms"
        assert spec.role == MODELS[name].role
    assert "knn_ms" not in MODELS and "cv_ms" not in MODELS and "freeze_ms" not in MODELS


def test_refinement_lowers_the_held_out_loss_and_no_held_out_term_gets_worse(
        training, base) -> None:
    result = refine(training, base)
    info = result.info
    assert info["best_epoch"] > 0 and not info["returned_base"]
    assert info["best_val_rest"] < info["base_val_rest"]
    for key in ("rest", "measured_h10", "measured_h20", "measured_h50"):
        assert info[f"best_val_{key}"] <= info[f"base_val_{key}"]
    model = result.model
    assert np.max(np.abs(np.linalg.eigvals(model.K))) <= 1.0
    np.testing.assert_array_equal(model.C, base.C)
    assert model.lift is base.lift
    lengths = {len(v) for v in result.history.values()}
    assert len(lengths) == 1 and result.history["epoch"][0] == 0


def test_the_kept_model_is_the_best_admissible_held_out_evaluation(training, base) -> None:
    result = refine(training, base, min_delta=0.0)
    h = result.history
    val, epochs = np.asarray(h["val_loss"]), np.asarray(h["epoch"])
    admissible = np.asarray(h["admissible"]) == 1.0
    assert admissible[0]  # the base itself
    best = epochs[admissible][int(np.argmin(val[admissible]))]
    assert best == result.info["best_epoch"]


def test_refinement_is_repeatable_and_seeded(training, base) -> None:
    a, b = refine(training, base, seed=1), refine(training, base, seed=1)
    np.testing.assert_array_equal(a.model.K, b.model.K)
    assert not a.info["returned_base"]
    c = refine(training, base, seed=2)  # another held-out split and other starts
    assert c.info["base_val_rest"] != a.info["base_val_rest"]


def test_an_exact_linear_model_is_returned_as_it_is() -> None:
    rng = np.random.default_rng(0)
    A = np.array([[0.99, 0.05], [-0.05, 0.98]])
    x = np.empty((20, 40, 2))
    x[:, 0] = rng.uniform(-1, 1, (20, 2))
    for t in range(39):
        x[:, t + 1] = x[:, t] @ A.T
    data = TrainingSet.full(x)
    base = Dmd(EdmdConfig()).fit(data, FitContext(seed=0)).model
    result = refine(data, base)
    assert result.info["returned_base"] and result.info["best_epoch"] == 0
    assert result.model is base


def test_a_pose_scores_only_its_states(training, base) -> None:
    result = MultiStep(MultiStepConfig(device="cpu", n_drops=40, max_iters=20, eval_every=5,
                                       warmup=2)).fit(
        training, FitContext(seed=1, base=base, pose=(0,)))
    assert result.info["best_val_rest"] <= result.info["base_val_rest"]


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
    assert not result.info["returned_base"]
    assert result.info["best_val_rest"] < result.info["base_val_rest"]
    assert not np.array_equal(result.model.B, base.B)
    assert np.all(np.isfinite(result.model.rollout(x[:, 0], 49, u)))


def test_a_deep_lift_trains_end_to_end(training) -> None:
    from koopcli.models.linear_fit import fit_edmd
    from koopcli.observables.encoder import EncoderLift
    from koopcli.observables.rbf import StateScaling

    rng = np.random.default_rng(0)
    enc = EncoderLift((rng.normal(size=(8, 2)), rng.normal(size=(4, 8)) / 3),
                      (np.zeros(8), np.zeros(4)), "tanh",
                      StateScaling(np.zeros(2), np.ones(2)))
    from koopcli.models.spectral import clip_spectral_radius

    fit = fit_edmd(state_lift(2, enc), training, 1e-8)
    base = LinearKoopman(clip_spectral_radius(fit.K, 1.0), fit.C, fit.lift, None)
    result = refine(training, base, train_lift=True)
    assert result.info["trained_lift"] and not result.info["returned_base"]
    new = result.model.lift.parts[2]
    assert not np.array_equal(new.weights[0], enc.weights[0])
    frozen = refine(training, base, train_lift=False)
    assert not frozen.info["trained_lift"] and frozen.model.lift is base.lift


def test_a_missing_base_is_refused(training) -> None:
    with pytest.raises(ValueError, match="train its base model first"):
        MultiStep(MultiStepConfig()).fit(training, FitContext(seed=0))


def test_the_config_refuses_nothing_to_fit() -> None:
    with pytest.raises(ValueError, match="nothing to fit"):
        MultiStepConfig(weight_rest=0.0, starts_per_drop=0)
    with pytest.raises(ValueError, match="increasing"):
        MultiStepConfig(horizons=(20, 10))


def test_the_cli_trains_a_refined_model_from_its_base_and_evaluate_refuses_a_stale_one(
    tmp_path,
) -> None:
    from tests.conftest import koop, tiny_params_dict, write_params

    raw = tiny_params_dict()
    raw |= {"models": ["freeze"], "rbf_models": ["rbf"], "multistep": ["rbf"]}
    raw["cluster_rbf"]["block"].pop("rbf_uniform")
    raw["train"]["block"] = {"stride": 1, "freeze": {}, "rbf": {"ridge": 1e-8},
                             "rbf_ms": {"max_iters": 4, "eval_every": 2, "n_drops": 8,
                                        "device": "cpu"}}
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


def test_a_fit_that_only_gets_worse_starts_again_with_smaller_steps(training, base) -> None:
    # learning rates far too large for the first attempt: it must back off, then improve
    result = refine(training, base, lr_basis=3.0, lr_modes=3.0, backoff=1e-3, max_iters=120,
                    warmup=10, eval_every=5)
    info, h = result.info, result.history
    assert info["backoffs"] >= 1 and not info["returned_base"]
    assert info["best_val_rest"] < info["base_val_rest"]
    epochs = np.asarray(h["epoch"])
    assert np.all(np.diff(epochs) > 0)  # one iteration count over the attempts
    assert sorted(set(h["lr_scale"])) == sorted({1.0, 1e-3})
    assert epochs[-1] <= 120  # the attempts share one budget


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA GPU on this machine")
def test_the_fit_on_cuda_refines_as_on_the_cpu(training, base) -> None:
    """The GPU path fits and exports a float64 model like the CPU path (not bit-identical:
    CUDA kernels sum in another order), its held-out terms of the same size."""
    cfg = {"n_drops": 40, "max_iters": 60, "eval_every": 5, "patience": 4, "warmup": 5}
    on_cpu = MultiStep(MultiStepConfig(device="cpu", **cfg)).fit(
        training, FitContext(seed=1, base=base, device="cpu"))
    on_gpu = MultiStep(MultiStepConfig(device="cuda", **cfg)).fit(
        training, FitContext(seed=1, base=base, device="cuda"))
    assert on_gpu.model.K.dtype == np.float64 and np.all(np.isfinite(on_gpu.model.K))
    assert np.max(np.abs(np.linalg.eigvals(on_gpu.model.K))) <= 1.0
    assert on_gpu.info["best_val_rest"] <= on_gpu.info["base_val_rest"]
    assert on_gpu.info["best_val_rest"] < 1.5 * on_cpu.info["best_val_rest"]
