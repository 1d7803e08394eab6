"""Training of the DKN and combined models: eq. (4), recovery, repeatability, resume."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from koopcli.errors import TrainingDivergedError  # noqa: E402
from koopcli.models.base import FitContext, LinearKoopman, TrainingSet  # noqa: E402
from koopcli.models.combined import Combined, CombinedConfig  # noqa: E402
from koopcli.models.deep.loss import LossWeights, multistep_loss  # noqa: E402
from koopcli.models.deep.net import DeepKoopmanNet  # noqa: E402
from koopcli.models.deep.windows import WindowSampler  # noqa: E402
from koopcli.models.dkn import Dkn, DknConfig  # noqa: E402
from koopcli.observables import Concat  # noqa: E402
from koopcli.observables.encoder import EncoderLift  # noqa: E402
from koopcli.observables.rbf import RbfLift  # noqa: E402
from koopcli.observables.scaling import StateScaling  # noqa: E402
from tests.deep_helpers import friction_block, net_from_model  # noqa: E402

# A fit small enough for a test: seconds on 2 cores.
TINY = dict(
    n_observables=8,
    hidden_widths=(16,),
    k=8,
    batch_size=64,
    windows_per_epoch=512,
    max_epochs=6,
    patience=50,
    val_fraction=0.2,
    val_windows=256,
    lr=3e-3,
    refit=False,
)


@pytest.fixture(scope="module")
def block_data() -> np.ndarray:
    return friction_block(30, 61, seed=0)


@pytest.fixture(scope="module")
def block_rbf(block_data) -> RbfLift:
    x = block_data.reshape(-1, 2)
    scaling = StateScaling.fit(x)
    centers = x[np.random.default_rng(0).choice(len(x), 6, replace=False)]
    return RbfLift(centers=centers, scaling=scaling, eps=1.0)


def linear_data(n_traj: int = 20, n_steps: int = 40) -> tuple[np.ndarray, np.ndarray]:
    theta, r = 0.2, 0.97
    A = r * np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    x = np.empty((n_traj, n_steps, 2))
    x[:, 0] = np.random.default_rng(5).uniform(-1, 1, size=(n_traj, 2))
    for t in range(1, n_steps):
        x[:, t] = x[:, t - 1] @ A.T
    return A, x


def test_eq4_loss_matches_a_hand_computation():
    scaling = StateScaling(mean=np.zeros(1), std=np.ones(1))
    rbf = RbfLift(centers=np.zeros((1, 1)), scaling=scaling, eps=1.0)
    net = DeepKoopmanNet(1, 1, (), "linear", scaling, rbf).double()
    with torch.no_grad():
        net.encoder[0].weight.fill_(2.0)  # g(x) = 2 x + 1
        net.encoder[0].bias.fill_(1.0)
        # z_s = [x, 1, g, RBF]: the constant and the RBF are held, x and g halve
        net.K.weight.copy_(torch.diag(torch.tensor([0.5, 1.0, 0.5, 1.0], dtype=torch.float64)))
    x = torch.tensor([[[1.0], [0.5], [0.0]], [[0.0], [0.0], [0.0]]], dtype=torch.float64)
    r = torch.exp(-(x**2))
    w = LossWeights(gamma_y=1.0, gamma_g=0.1, gamma_rbf=0.2, gamma_d=0.9)
    with torch.no_grad():
        loss, terms = multistep_loss(net, x, r, k=2, w=w)
    # window 1: z0 = [1, 1, 3, e^-1] -> [.5, 1, 1.5, e^-1] -> [.25, 1, .75, e^-1];
    #   targets [.5, 1, 2, e^-.25], [0, 1, 1, 1].
    # window 2: z0 = [0, 1, 1, 1] -> [0, 1, .5, 1] -> [0, 1, .25, 1]; targets [0, 1, 1, 1].
    # The g block holds the constant with g (two columns; the constant's error is 0).
    e1, e4 = math.exp(-1.0), math.exp(-0.25)
    y1, y2 = (0.0 + 0.0) / 2, (0.25**2 + 0.0) / 2
    g1, g2 = (0.5**2 + 0.5**2) / 4, (0.25**2 + 0.75**2) / 4
    r1, r2 = ((e1 - e4) ** 2 + 0.0) / 2, ((e1 - 1.0) ** 2 + 0.0) / 2
    want = (1.0 * y1 + 0.1 * g1 + 0.2 * r1) + 0.9 * (1.0 * y2 + 0.1 * g2 + 0.2 * r2)
    assert float(loss) == pytest.approx(want, rel=1e-14)
    assert float(terms["y"]) == pytest.approx(y1 + 0.9 * y2, rel=1e-14)
    assert float(terms["g"]) == pytest.approx(g1 + 0.9 * g2, rel=1e-14)
    assert float(terms["rbf"]) == pytest.approx(r1 + 0.9 * r2, rel=1e-14)


def test_no_gradient_reaches_the_fixed_rbf_targets(block_rbf):
    net = DeepKoopmanNet(2, 3, (4,), "tanh", block_rbf.scaling, block_rbf).double()
    n = 2 + 3
    with torch.no_grad():
        # RBF rows of K read only the RBF block, so the predicted RBFs do not depend on
        # the encoder; then the RBF term must give the encoder no gradient at all.
        net.K.weight[n:, :n] = 0.0
        net.K.weight[:n, n:] = 0.0
    x_np = np.random.default_rng(0).normal(size=(5, 4, 2))
    x = torch.as_tensor(x_np)
    r = torch.as_tensor(block_rbf.transform(x_np))
    w = LossWeights(1.0, 0.1, 0.1, 0.95)
    _, terms = multistep_loss(net, x, r, k=3, w=w)
    enc_params = list(net.encoder.parameters())
    grads = torch.autograd.grad(terms["rbf"], enc_params, allow_unused=True, retain_graph=True)
    assert all(g is None or torch.count_nonzero(g) == 0 for g in grads)
    assert not r.requires_grad
    # ...while the learned-observable targets do carry gradient (they use the encoder)
    grads_g = torch.autograd.grad(terms["g"], enc_params)
    assert any(torch.count_nonzero(g) > 0 for g in grads_g)
    # and no parameter of the net belongs to the RBFs
    names = {name for name, _ in net.named_parameters()}
    assert all(name.startswith(("encoder.", "K.")) for name in names)


def test_affine_encoder_recovers_a_linear_system():
    A, x = linear_data()
    cfg = DknConfig(
        n_observables=2,
        hidden_widths=(),
        activation="linear",
        k=5,
        batch_size=64,
        windows_per_epoch=1024,
        max_epochs=15,
        patience=100,
        lr=2e-2,
        refit=False,
        precision="float64",
    )
    fit = Dkn(cfg).fit(TrainingSet.full(x), FitContext(seed=0))
    eig = np.sort_complex(np.linalg.eigvals(A))
    lam = fit.model.spectrum()
    # A's eigenvalues are among K's (the other modes are the affine g's own)
    for mu in eig:
        assert np.min(np.abs(lam - mu)) < 2e-3
    pred = fit.model.rollout(x[:, 0], x.shape[1] - 1)
    assert np.max(np.abs(pred - x)) < 2e-2
    # the least-squares refit on the same (exactly linear) lift is exact
    exact = Dkn(cfg.model_copy(update={"refit": True, "refit_ridge": 0.0, "max_epochs": 1})).fit(
        TrainingSet.full(x), FitContext(seed=0)
    )
    np.testing.assert_allclose(exact.model.rollout(x[:, 0], x.shape[1] - 1), x, atol=1e-10, rtol=0)


def test_training_lowers_the_multistep_validation_loss(block_data):
    fit = Dkn(DknConfig(**TINY)).fit(TrainingSet.full(block_data), FitContext(seed=1))
    h = fit.history
    assert len(h["epoch"]) == TINY["max_epochs"]
    assert set(h) >= {
        "epoch",
        "train_loss",
        "val_loss",
        "loss_y",
        "loss_g",
        "loss_rbf",
        "lr",
        "spectral_radius",
    }
    assert min(h["val_loss"]) < 0.5 * h["val_loss"][0]
    assert h["train_loss"][-1] < h["train_loss"][0]
    assert fit.info["spectral_radius"] <= 1.0 + 1e-9
    # without a refit, early stopping watches the eq. (4) validation loss
    assert fit.info["monitor"] == "eq4"
    assert fit.info["best_epoch"] == int(np.argmin(h["val_loss"])) + 1
    # patience 50 never runs out in 6 epochs: the cap ends the fit
    assert fit.info["stop_reason"] == "max_epochs" and not fit.info["stopped_early"]
    assert fit.info["stopped_epoch"] == fit.info["epochs_run"] == TINY["max_epochs"]
    # a long rollout stays bounded
    long = fit.model.rollout(block_data[:, 0], 2000)
    assert np.all(np.isfinite(long)) and np.max(np.abs(long)) < 10 * np.max(np.abs(block_data))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA GPU on this machine")
def test_training_on_cuda_learns_as_on_the_cpu(block_data):
    """The GPU path trains and exports a float64 model like the CPU path (not bit-identical:
    CUDA kernels sum in another order), with a validation error of the same size."""
    data = TrainingSet.full(block_data)
    on_cpu = Dkn(DknConfig(**TINY)).fit(data, FitContext(seed=1, device="cpu"))
    on_gpu = Dkn(DknConfig(**TINY, device="cuda")).fit(data, FitContext(seed=1, device="cuda"))
    assert on_gpu.model.K.dtype == np.float64 and np.all(np.isfinite(on_gpu.model.K))
    assert min(on_gpu.history["val_loss"]) < 0.5 * on_gpu.history["val_loss"][0]
    assert min(on_gpu.history["val_loss"]) < 2 * min(on_cpu.history["val_loss"])


def encoder_of(model: LinearKoopman) -> EncoderLift:
    assert isinstance(model.lift, Concat)
    return next(p for p in model.lift.parts if isinstance(p, EncoderLift))


def test_combined_fit_lifts_with_the_given_rbfs_and_matches_torch(block_data, block_rbf):
    cfg = CombinedConfig(**{**TINY, "max_epochs": 2, "refit": True})
    fit = Combined(cfg).fit(TrainingSet.full(block_data), FitContext(seed=0, rbf=block_rbf))
    model = fit.model
    assert isinstance(model, LinearKoopman) and model.n_lift == 2 + 1 + 8 + 6
    assert [p.kind for p in model.lift.parts] == ["identity", "constant", "encoder", "rbf"]
    np.testing.assert_array_equal(model.lift.parts[3].centers, block_rbf.centers)
    x = block_data[:3, :5]
    z = model.lift.transform(x)
    np.testing.assert_array_equal(z[..., 11:], block_rbf.transform(x))
    with torch.no_grad():
        z_torch = net_from_model(model).lift(torch.as_tensor(x)).numpy()
    np.testing.assert_allclose(z, z_torch, rtol=1e-13, atol=1e-14)
    with pytest.raises(ValueError, match="RBF"):
        Combined(cfg).fit(TrainingSet.full(block_data), FitContext(seed=0))


def test_dkn_numpy_lift_equals_the_torch_lift(block_data):
    fit = Dkn(DknConfig(**{**TINY, "max_epochs": 1})).fit(
        TrainingSet.full(block_data), FitContext(seed=2)
    )
    x = block_data[:4]
    with torch.no_grad():
        net = net_from_model(fit.model)
        z_torch = net.lift(torch.as_tensor(x)).numpy()
        # and the torch K on the scaled lift is the stored K in state units
        zs = net.lift_scaled(torch.as_tensor(x[:, 0]))
        step_torch = net.K(zs).numpy()
    np.testing.assert_allclose(fit.model.lift.transform(x), z_torch, rtol=1e-13, atol=1e-14)
    step = fit.model.rollout(x[:, 0], 1)[:, 1]
    np.testing.assert_allclose(
        step, step_torch[:, :2] * encoder_of(fit.model).scaling.std, rtol=1e-10, atol=1e-12
    )


def test_saved_model_predicts_bit_identically(block_data):
    fit = Dkn(DknConfig(**{**TINY, "max_epochs": 1})).fit(
        TrainingSet.full(block_data), FitContext(seed=0)
    )
    arrays, attrs = fit.model.to_arrays(), fit.model.attrs()

    def leaves(tree):
        for v in tree.values():
            yield from (leaves(v) if isinstance(v, dict) else [v])

    assert all(np.asarray(a).dtype == np.float64 for a in leaves(arrays))
    back = LinearKoopman.from_arrays(arrays, attrs)
    x0 = block_data[:, 0]
    np.testing.assert_array_equal(back.rollout(x0, 100), fit.model.rollout(x0, 100))


def test_same_seed_same_model_other_seed_other_model(block_data):
    cfg = DknConfig(**{**TINY, "max_epochs": 2})
    data = TrainingSet.full(block_data)
    a = Dkn(cfg).fit(data, FitContext(seed=3))
    b = Dkn(cfg).fit(data, FitContext(seed=3))
    c = Dkn(cfg).fit(data, FitContext(seed=4))
    np.testing.assert_array_equal(a.model.K, b.model.K)
    np.testing.assert_array_equal(encoder_of(a.model).weights[0], encoder_of(b.model).weights[0])
    assert a.history["train_loss"] == b.history["train_loss"]
    assert not np.array_equal(a.model.K, c.model.K)


def test_interrupted_fit_resumes_and_a_new_fingerprint_starts_over(block_data, tmp_path):
    cfg = DknConfig(**{**TINY, "max_epochs": 4})
    straight = Dkn(cfg).fit(TrainingSet.full(block_data), FitContext(seed=0))

    def stop_at_2(epoch, total, info):
        if epoch == 2:
            raise KeyboardInterrupt

    ctx = dict(seed=0, workdir=tmp_path, fingerprint="abc")
    with pytest.raises(KeyboardInterrupt):
        Dkn(cfg).fit(TrainingSet.full(block_data), FitContext(progress=stop_at_2, **ctx))
    seen = []
    resumed = Dkn(cfg).fit(
        TrainingSet.full(block_data), FitContext(progress=lambda e, n, i: seen.append(e), **ctx)
    )
    assert resumed.info["resumed_from_epoch"] == 2 and seen == [3, 4]
    np.testing.assert_array_equal(resumed.model.K, straight.model.K)
    assert resumed.history["val_loss"] == straight.history["val_loss"]

    seen.clear()
    fresh = Dkn(cfg).fit(
        TrainingSet.full(block_data),
        FitContext(
            seed=0, workdir=tmp_path, fingerprint="changed", progress=lambda e, n, i: seen.append(e)
        ),
    )
    assert fresh.info["resumed_from_epoch"] == 0 and seen == [1, 2, 3, 4]
    np.testing.assert_array_equal(fresh.model.K, straight.model.K)


def test_too_high_a_learning_rate_raises_training_diverged(block_data):
    cfg = DknConfig(**{**TINY, "lr": 10.0, "grad_clip": None})
    with pytest.raises(TrainingDivergedError, match=r"epoch \d+.*lr=10.*lower it"):
        Dkn(cfg).fit(TrainingSet.full(block_data), FitContext(seed=0))


def test_too_short_trajectories_name_the_horizon(block_data):
    from koopcli.errors import ParamsError

    with pytest.raises(ParamsError, match="k\\+1=21"):
        Dkn(DknConfig(k=20)).fit(TrainingSet.full(block_data[:, :10]), FitContext(seed=0))


@pytest.mark.parametrize("schedule", ["cosine", "plateau", "constant"])
def test_every_lr_schedule_runs_and_is_recorded(block_data, schedule):
    cfg = DknConfig(**{**TINY, "max_epochs": 3, "lr_schedule": schedule, "plateau_patience": 0})
    lrs = Dkn(cfg).fit(TrainingSet.full(block_data), FitContext(seed=0)).history["lr"]
    assert lrs[0] == cfg.lr and len(lrs) == 3
    if schedule == "cosine":
        assert lrs[0] > lrs[1] > lrs[2]
    if schedule == "constant":
        assert lrs == [cfg.lr] * 3


def test_without_a_validation_split_the_last_best_train_epoch_is_kept(block_data):
    cfg = DknConfig(**{**TINY, "max_epochs": 3, "val_fraction": 0.0})
    fit = Dkn(cfg).fit(TrainingSet.full(block_data), FitContext(seed=0))
    assert fit.info["n_val_trajectories"] == 0 and fit.info["epochs_run"] == 3
    assert all(math.isnan(v) for v in fit.history["val_loss"])


def test_training_windows_stay_inside_each_task_window():
    lengths = np.array([5, 2, 7, 3])
    sampler = WindowSampler(lengths, k=2)
    assert sampler.n_windows == 3 + 0 + 5 + 1
    # data[i, t] = 100 i + t: a window's values name its trajectory and steps
    data = torch.as_tensor(100.0 * np.arange(4)[:, None] + np.arange(7)[None, :])
    windows = sampler.gather(data, torch.arange(sampler.n_windows)).numpy()
    traj, step = np.divmod(windows.astype(int), 100)
    assert np.all(traj == traj[:, :1]), "a window crosses trajectories"
    np.testing.assert_array_equal(np.diff(step, axis=1), 1)
    assert np.all(step[:, -1] < lengths[traj[:, 0]]), "a window runs past its task window"
    assert sorted(map(tuple, windows[:, 0].reshape(-1, 1).astype(int))) == sorted(
        [(0,), (1,), (2,), (200,), (201,), (202,), (203,), (204,), (300,)]
    )
    gen = torch.Generator().manual_seed(0)
    drawn = sampler.draw(50, gen)
    assert int(drawn.min()) >= 0 and int(drawn.max()) < sampler.n_windows
    np.testing.assert_array_equal(sampler.spread(100).numpy(), np.arange(9))
    assert len(sampler.spread(4)) == 4


def test_fit_trains_only_inside_the_task_windows(block_data):
    # samples past each window are NaN: a fit that read them would diverge or raise
    x = block_data.copy()
    length = np.full(x.shape[0], 30)
    x[:, 30:] = np.nan
    cfg = DknConfig(**{**TINY, "max_epochs": 2, "refit": True})
    with np.errstate(invalid="ignore"):  # the final validation rollout is compared on masks
        fit = Dkn(cfg).fit(TrainingSet(x, length), FitContext(seed=0))
    assert np.all(np.isfinite(fit.model.K))
    assert all(np.isfinite(v) for v in fit.history["train_loss"])


def test_a_full_disk_keeps_the_previous_checkpoint_and_names_the_file(tmp_path, monkeypatch):
    import errno

    from koopcli.errors import ArtefactError
    from koopcli.models.deep import checkpoint as deep_checkpoint

    path = deep_checkpoint.checkpoint_path(tmp_path, "dkn")
    deep_checkpoint.save_checkpoint(path, {"epoch": 1})
    before = path.read_bytes()

    def full_disk(obj, f, *args, **kwargs):
        Path(f).write_bytes(b"half a checkpoint")  # a partial write, then the disk is full
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(deep_checkpoint.torch, "save", full_disk)
    with pytest.raises(ArtefactError) as info:
        deep_checkpoint.save_checkpoint(path, {"epoch": 2})
    message = str(info.value)
    assert "\n" not in message and str(path) in message and ".tmp" not in message
    assert "No space left on device" in message and "free disk space and rerun" in message
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]
    assert path.read_bytes() == before
    monkeypatch.undo()
    assert torch.load(path, weights_only=True) == {"epoch": 1}


def test_checkpoint_torch_write_failure_is_one_error(tmp_path, monkeypatch):
    from koopcli.models.deep import checkpoint as deep_checkpoint

    path = deep_checkpoint.checkpoint_path(tmp_path, "dkn")

    def torn(obj, f, *args, **kwargs):
        Path(f).write_bytes(b"half")
        raise RuntimeError("[enforce fail at inline_container.cc] PytorchStreamWriter failed "
                           "writing file data/0: file write failed")

    monkeypatch.setattr(deep_checkpoint.torch, "save", torn)
    from koopcli.errors import ArtefactError

    with pytest.raises(ArtefactError, match="check the free disk space and rerun"):
        deep_checkpoint.save_checkpoint(path, {"epoch": 2})
    assert list(tmp_path.iterdir()) == []


def test_checkpoint_temporary_files_are_unique(tmp_path, monkeypatch):
    from koopcli.models.deep import checkpoint as deep_checkpoint

    seen = []
    save = torch.save

    def spy(obj, f, *args, **kwargs):
        seen.append(Path(f))
        return save(obj, f, *args, **kwargs)

    monkeypatch.setattr(deep_checkpoint.torch, "save", spy)
    path = deep_checkpoint.checkpoint_path(tmp_path, "combined")
    deep_checkpoint.save_checkpoint(path, {"epoch": 1})
    deep_checkpoint.save_checkpoint(path, {"epoch": 2})
    assert len(set(seen)) == 2 and all(p.parent == path.parent and p != path for p in seen)
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_checkpoints_are_staged_as_every_output_is(tmp_path):
    """Issue 33: a checkpoint is written through ``koopcli.atomic.staged``: what a killed run
    left beside it is removed, and a second writer of the same checkpoint is refused."""
    import subprocess
    import sys
    import textwrap

    from koopcli.errors import ArtefactError
    from koopcli.models.deep import checkpoint as deep_checkpoint

    path = deep_checkpoint.checkpoint_path(tmp_path, "dkn")
    (tmp_path / f".{path.name}.tmp-0badf00d").write_bytes(b"a killed run's half")
    deep_checkpoint.save_checkpoint(path, {"epoch": 1})
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]
    hold = textwrap.dedent("""
        import sys, time
        from pathlib import Path
        from koopcli.atomic import output_lock
        with output_lock(Path(sys.argv[1])):
            print("locked", flush=True)
            time.sleep(60)
    """)
    holder = subprocess.Popen([sys.executable, "-c", hold, str(path)], stdout=subprocess.PIPE,
                              text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(ArtefactError, match="another koop process is writing it"):
            deep_checkpoint.save_checkpoint(path, {"epoch": 2})
    finally:
        holder.kill()
        holder.wait()
    assert torch.load(path, weights_only=True) == {"epoch": 1}


def test_a_converging_fit_stops_by_patience_before_its_cap():
    _, x = linear_data()
    cfg = DknConfig(
        n_observables=2, hidden_widths=(), activation="linear", k=5, batch_size=64,
        windows_per_epoch=256, max_epochs=200, patience=3, min_delta=1e-2, val_fraction=0.2,
        lr=2e-2, lr_schedule="plateau", plateau_patience=1, refit=False, precision="float64",
    )
    fit = Dkn(cfg).fit(TrainingSet.full(x), FitContext(seed=0))
    info, val = fit.info, fit.history["val_loss"]
    assert info["stop_reason"] == "patience" and info["stopped_early"]
    assert info["stopped_epoch"] == info["epochs_run"] == len(val) < cfg.max_epochs
    # it stopped `patience` epochs after the best, none of which beat it by min_delta
    assert info["stopped_epoch"] == info["best_epoch"] + cfg.patience
    best = val[info["best_epoch"] - 1]
    assert best == info["best_val_loss"]
    assert all(v >= best * (1 - cfg.min_delta) for v in val[info["best_epoch"]:])
    assert min(val) < 1e-2 * val[0]


def test_min_delta_left_out_of_the_dump_at_its_default():
    assert "min_delta" not in DknConfig().model_dump()
    assert DknConfig(min_delta=0.01).model_dump()["min_delta"] == 0.01


def test_divergence_after_a_finished_epoch_keeps_the_best_state(block_data, monkeypatch):
    from koopcli.models.deep import trainer as deep_trainer

    # a constant lr: the cosine's depends on max_epochs
    cfg = DknConfig(**{**TINY, "max_epochs": 5, "lr_schedule": "constant"})
    data = TrainingSet.full(block_data)
    straight = Dkn(cfg.model_copy(update={"max_epochs": 2})).fit(data, FitContext(seed=0))
    epoch_of = deep_trainer.Trainer.train_epoch

    def blow_up_at_3(self, epoch):
        if epoch == 3:
            raise self._diverged(epoch, math.nan)
        return epoch_of(self, epoch)

    monkeypatch.setattr(deep_trainer.Trainer, "train_epoch", blow_up_at_3)
    fit = Dkn(cfg).fit(data, FitContext(seed=0))
    assert fit.info["stop_reason"] == "diverged" and fit.info["stopped_epoch"] == 3
    assert fit.info["epochs_run"] == 2 and len(fit.history["epoch"]) == 2
    assert fit.history["val_loss"] == straight.history["val_loss"]
    assert fit.info["best_epoch"] == straight.info["best_epoch"]
    np.testing.assert_array_equal(fit.model.K, straight.model.K)


def test_the_monitor_scores_what_is_exported(block_data):
    """The watched value of an epoch is the validation rollout NRMSE of that epoch's net,
    refitted on the monitor's training trajectories: with all of them, the export itself."""
    from koopcli.models.deep.source import spread_indices

    cfg = DknConfig(**{**TINY, "max_epochs": 3, "refit": True, "monitor_trajectories": 10_000})
    fit = Dkn(cfg).fit(TrainingSet.full(block_data), FitContext(seed=3))
    h = fit.history
    assert fit.info["monitor"] == "refit_rollout"
    best = fit.info["best_epoch"]
    assert best == int(np.argmin(h["val_refit_nrmse"])) + 1
    assert fit.info["best_val_loss"] == min(h["val_refit_nrmse"])
    # the best epoch's net is the exported one, refitted on every training trajectory
    assert fit.info["val_rollout_nrmse"] == pytest.approx(h["val_refit_nrmse"][best - 1],
                                                          rel=1e-9)
    assert list(spread_indices(10, 4)) == [0, 3, 6, 9]
    assert list(spread_indices(3, 8)) == [0, 1, 2]


def test_the_eq4_monitor_and_a_fit_without_refit_watch_the_validation_loss(block_data):
    for update in ({"monitor": "eq4", "refit": True}, {"refit": False}):
        cfg = DknConfig(**{**TINY, "max_epochs": 3, **update})
        fit = Dkn(cfg).fit(TrainingSet.full(block_data), FitContext(seed=1))
        assert fit.info["monitor"] == "eq4"
        assert all(math.isnan(v) for v in fit.history["val_refit_nrmse"])
        assert fit.info["best_epoch"] == int(np.argmin(fit.history["val_loss"])) + 1


def test_an_epoch_whose_lift_cannot_be_refitted_is_no_better_epoch(block_data, monkeypatch):
    """A lift the monitor's refit fails on (non-finite, singular) scores inf, not a crash;
    the fit goes on and keeps the best epoch that could be refitted."""
    from koopcli.models.deep import fit as deep_fit

    real_export = deep_fit.export_model
    calls = {"n": 0}

    def fails_on_the_second(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise np.linalg.LinAlgError("SVD did not converge")
        return real_export(*args, **kwargs)

    monkeypatch.setattr(deep_fit, "export_model", fails_on_the_second)
    cfg = DknConfig(**{**TINY, "max_epochs": 3, "refit": True, "patience": 5})
    fit = Dkn(cfg).fit(TrainingSet.full(block_data), FitContext(seed=3))
    scores = fit.history["val_refit_nrmse"]
    assert scores[1] == math.inf and all(math.isfinite(v) for v in (scores[0], scores[2]))
    assert fit.info["best_epoch"] in (1, 3)
