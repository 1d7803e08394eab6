"""Deep models with inputs: ``z_{t+1} = K z_t + B u_t`` learned with the encoder (eq. 4)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from koopcli.models.base import FitContext, TrainingSet  # noqa: E402
from koopcli.models.combined import Combined, CombinedConfig  # noqa: E402
from koopcli.models.deep.loss import LossWeights, multistep_loss  # noqa: E402
from koopcli.models.deep.net import DeepKoopmanNet  # noqa: E402
from koopcli.models.dkn import Dkn, DknConfig  # noqa: E402
from koopcli.observables.encoder import EncoderLift  # noqa: E402
from koopcli.observables.rbf import RbfLift  # noqa: E402
from koopcli.observables.scaling import StateScaling  # noqa: E402
from tests.deep_helpers import chunked  # noqa: E402

SMALL = dict(
    n_observables=4,
    hidden_widths=(16,),
    k=8,
    batch_size=64,
    windows_per_epoch=512,
    max_epochs=6,
    patience=50,
    val_fraction=0.2,
    val_windows=256,
    lr=3e-3,
    refit=True,
)


def forced_linear(n_traj: int, n_steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``x_{t+1} = A x_t + b u_t``: a damped rotation pushed by a random step input.

    States (n_traj, n_steps, 2), inputs (n_traj, n_steps - 1, 1), held for 5 steps each."""
    theta, r = 0.2, 0.97
    A = r * np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    b = np.array([0.0, 0.3])
    rng = np.random.default_rng(seed)
    levels = rng.uniform(-1.0, 1.0, size=(n_traj, (n_steps + 3) // 5 + 1))
    u = np.repeat(levels, 5, axis=1)[:, : n_steps - 1, None]
    x = np.empty((n_traj, n_steps, 2))
    x[:, 0] = rng.uniform(-1.0, 1.0, size=(n_traj, 2))
    for t in range(1, n_steps):
        x[:, t] = x[:, t - 1] @ A.T + u[:, t - 1] * b
    return x, u


@pytest.fixture(scope="module")
def forced() -> tuple[TrainingSet, np.ndarray, np.ndarray]:
    x, u = forced_linear(40, 60, seed=0)
    x_new, u_new = forced_linear(10, 60, seed=1)  # held-out states under new inputs
    return TrainingSet.full(x, u), x_new, u_new


def nrmse(pred: np.ndarray, x: np.ndarray) -> float:
    return float(np.sqrt(np.mean((pred - x) ** 2)) / np.std(x))


@pytest.mark.parametrize("refit", [True, False])
def test_a_dkn_with_inputs_predicts_new_inputs_better_than_one_without(forced, refit):
    data, x_new, u_new = forced
    cfg = DknConfig(**{**SMALL, "refit": refit, "lr": 1e-2, "max_epochs": 10,
                        "windows_per_epoch": 1024})
    with_u = Dkn(cfg).fit(data, FitContext(seed=0))
    without = Dkn(cfg).fit(TrainingSet.full(data.x), FitContext(seed=0))
    model = with_u.model
    assert model.n_input == 1 and model.B.shape == (model.n_lift, 1)
    assert without.model.B is None
    err_u = nrmse(model.rollout(x_new[:, 0], 59, u_new), x_new)
    err_none = nrmse(without.model.rollout(x_new[:, 0], 59), x_new)
    assert err_u < 0.1 * err_none
    if refit:  # EDMDc on a lift that holds the state: the linear system exactly
        assert err_u < 1e-6
    with pytest.raises(ValueError, match="give u"):
        model.rollout(x_new[:, 0], 10)
    assert with_u.info["spectral_radius"] <= 1.0 + 1e-9


def test_the_exported_b_is_the_learned_b_in_state_units(forced):
    data, x_new, u_new = forced
    fit = Dkn(DknConfig(**{**SMALL, "refit": False, "max_epochs": 2})).fit(
        data, FitContext(seed=0)
    )
    model = fit.model
    enc = next(p for p in model.lift.parts if isinstance(p, EncoderLift))
    # one step of the exported model is one step of the torch net in scaled units
    net = DeepKoopmanNet(2, 4, (16,), "elu", enc.scaling, n_input=1).double()
    t = np.ones(model.n_lift)
    t[:2] = enc.scaling.std
    with torch.no_grad():
        net.K.weight.copy_(torch.as_tensor(model.K * t[None, :] / t[:, None]))
        net.B.weight.copy_(torch.as_tensor(model.B / t[:, None]))
        for lin, w, b in zip([m for m in net.encoder if isinstance(m, torch.nn.Linear)],
                             enc.weights, enc.biases, strict=True):
            lin.weight.copy_(torch.as_tensor(w))
            lin.bias.copy_(torch.as_tensor(b))
        x0 = torch.as_tensor(x_new[:, 0])
        step = net.K(net.lift_scaled(x0)) + net.B(torch.as_tensor(u_new[:, 0]))
    np.testing.assert_allclose(
        model.rollout(x_new[:, 0], 1, u_new)[:, 1], step[:, :2].numpy() * enc.scaling.std,
        rtol=1e-10, atol=1e-12,
    )


def test_inputs_add_b_without_changing_the_initial_net():
    scaling = StateScaling(mean=np.zeros(2), std=np.ones(2))
    torch.manual_seed(0)
    plain = DeepKoopmanNet(2, 3, (5,), "tanh", scaling)
    torch.manual_seed(0)
    forced_net = DeepKoopmanNet(2, 3, (5,), "tanh", scaling, n_input=2)
    assert not hasattr(plain, "B") and plain.n_input == 0
    assert {n for n, _ in plain.named_parameters()} == {
        n for n, _ in forced_net.named_parameters()
    } - {"B.weight"}
    for name, value in plain.state_dict().items():
        assert torch.equal(value, forced_net.state_dict()[name]), name
    assert torch.count_nonzero(forced_net.B.weight) == 0  # start: the inputs do nothing


def test_the_loss_rolls_out_with_b_u():
    scaling = StateScaling(mean=np.zeros(1), std=np.ones(1))
    net = DeepKoopmanNet(1, 1, (), "linear", scaling, n_input=1).double()
    with torch.no_grad():
        net.encoder[0].weight.fill_(0.0)  # g = 0
        net.encoder[0].bias.fill_(0.0)
        net.K.weight.copy_(torch.diag(torch.tensor([0.5, 1.0, 0.0], dtype=torch.float64)))
        net.B.weight.copy_(torch.tensor([[1.0], [0.0], [0.0]], dtype=torch.float64))
    # x_{t+1} = x_t / 2 + u_t exactly: zero loss; without the input a known error
    x = torch.tensor([[[1.0], [1.5], [0.75]]], dtype=torch.float64)
    u = torch.tensor([[[1.0], [0.0]]], dtype=torch.float64)
    w = LossWeights(gamma_y=1.0, gamma_g=0.0, gamma_rbf=0.0, gamma_d=1.0)
    with torch.no_grad():
        assert float(multistep_loss(net, x, None, 2, w, u=u)[0]) == 0.0
        # autonomous: 0.5, 0.25 against 1.5, 0.75
        assert float(multistep_loss(net, x, None, 2, w)[0]) == pytest.approx(1.0 + 0.25)


def test_zero_inputs_train_the_autonomous_net(forced):
    """B only adds B u: with u = 0 its gradient is 0 and the encoder and K are exactly the
    autonomous fit's (the autonomous path itself is unchanged: no B exists there)."""
    data, _, _ = forced
    cfg = DknConfig(**{**SMALL, "refit": False, "max_epochs": 2})
    plain = Dkn(cfg).fit(TrainingSet.full(data.x), FitContext(seed=2))
    zero = Dkn(cfg).fit(TrainingSet.full(data.x, np.zeros_like(data.u)), FitContext(seed=2))
    np.testing.assert_array_equal(zero.model.K, plain.model.K)
    np.testing.assert_array_equal(zero.model.B, 0.0)
    assert zero.history == plain.history


@pytest.mark.parametrize("family", ["dkn", "combined"])
def test_zarr_path_with_inputs_equals_the_in_memory_path(forced, family):
    data, _, _ = forced
    cfg = {**SMALL, "windows_per_epoch": 64, "max_epochs": 2}  # 9 trajectories a read
    if family == "dkn":
        est, ctx = Dkn(DknConfig(**cfg)), FitContext(seed=4)
    else:
        x = data.samples()
        rbf = RbfLift(centers=x[:: len(x) // 5][:5], scaling=StateScaling.fit(x), eps=1.0)
        est, ctx = Combined(CombinedConfig(**cfg)), FitContext(seed=4, rbf=rbf)
    in_memory = est.fit(data, ctx)
    view, log = chunked(data)
    streamed = est.fit(view, ctx)
    assert max(log.requests) < data.x.shape[0]
    for name in ("K", "B"):
        a, b = getattr(in_memory.model, name), getattr(streamed.model, name)
        assert a.tobytes() == b.tobytes(), name
    for key in in_memory.history:
        # the validation set is read in groups here
        if key not in ("val_rollout_nrmse", "val_refit_nrmse"):
            assert in_memory.history[key] == streamed.history[key], key
    for key in ("val_rollout_nrmse", "val_refit_nrmse"):
        np.testing.assert_allclose(streamed.history[key], in_memory.history[key], rtol=1e-5)
