"""The block with an input, EDMDc, and the controllers against exact answers."""

from __future__ import annotations

import numpy as np
import pytest

from koopcli.control import (
    PID,
    KoopmanMPC,
    MPCWeights,
    PIDGains,
    run_closed_loop,
    summarise,
    tracking_metrics,
    tune_pid,
)
from koopcli.control.edmdc import fit_edmdc
from koopcli.control.metrics import constraint_violations, rms_error, settle_time
from koopcli.models import LinearKoopman
from koopcli.observables import state_lift
from koopcli.observables.identity import IdentityLift
from koopcli.systems.block import BlockConfig, SlidingBlock, random_excitation
from koopcli.systems.block.nmpc import BlockNMPC

PAPER = dict(breakaway_force=4.905, coulomb_force=3.924)


def free_block(mass: float = 2.0) -> SlidingBlock:
    return SlidingBlock(
        BlockConfig(
            mass=mass,
            stiffness=0.0,
            breakaway_force=0.0,
            coulomb_force=0.0,
            viscous_coefficient=0.0,
        )
    )


# -- the block with an input ----------------------------------------------------------


def test_zero_input_is_the_autonomous_block_bit_for_bit() -> None:
    block = SlidingBlock(BlockConfig(duration=1.0, dt=0.01, **PAPER))
    t = block.config.time_grid()
    x0 = block.sample_initial_states(4, np.random.default_rng(5))
    ref = block.simulate(x0, t).x
    got = block.simulate_input(x0, t, np.zeros((4, t.size - 1)))
    assert got.tobytes() == ref.tobytes()
    one = block.simulate(x0[:1], t[:2]).x[0, -1]
    assert block.step(x0[0], 0.0, float(t[1])).tobytes() == one.tobytes()


def test_constant_force_on_a_free_block_is_uniform_acceleration() -> None:
    block, m, u = free_block(2.0), 2.0, 3.0
    t = np.arange(101) * 0.01
    x0 = np.array([0.3, -0.4])
    x = block.simulate_input(x0, t, np.full(100, u))[0]
    np.testing.assert_allclose(x[:, 0], 0.3 - 0.4 * t + u * t**2 / (2 * m), atol=1e-8)
    np.testing.assert_allclose(x[:, 1], -0.4 + u * t / m, atol=1e-8)


def test_zero_order_hold_is_an_impulse_per_interval() -> None:
    block, m, dt = free_block(1.5), 1.5, 0.02
    u = random_excitation(1, 60, dt, 4.0, np.random.default_rng(1), hold_range=(0.02, 0.2))[0]
    x = block.simulate_input(np.zeros(2), np.arange(61) * dt, u)[0]
    # momentum after each interval is the sum of the held impulses u_j dt
    np.testing.assert_allclose(m * x[1:, 1], np.cumsum(u) * dt, atol=1e-8)
    s = np.zeros(2)
    for uj in u:
        s = block.step(s, uj, dt)
    np.testing.assert_allclose(s, x[-1], atol=1e-7)


def test_excitation_is_seeded_bounded_and_piecewise_constant() -> None:
    a = random_excitation(5, 300, 0.01, 9.81, np.random.default_rng(3))
    b = random_excitation(5, 300, 0.01, 9.81, np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    assert a.shape == (5, 300) and np.all(np.abs(a) <= 9.81)
    jumps = (np.diff(a, axis=1) != 0).sum(axis=1)
    assert np.all(jumps < 300 / 4) and np.all(jumps > 2)  # holds of 5..50 steps
    assert np.any(a == 0.0)


def test_input_shape_is_checked() -> None:
    block = free_block()
    with pytest.raises(ValueError, match="one force per output interval"):
        block.simulate_input(np.zeros((2, 2)), np.arange(5) * 0.1, np.zeros((2, 5)))


def test_scalar_friction_is_eq6() -> None:
    fr = SlidingBlock(BlockConfig(**PAPER)).friction
    v = np.linspace(-1.0, 1.0, 41)
    got = np.array([fr.force_and_slope(float(vi)) for vi in v])
    np.testing.assert_allclose(got[:, 0], fr.force(v), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(got[:, 1], fr.slope(v), rtol=1e-12, atol=1e-12)


# -- EDMDc ------------------------------------------------------------------------------


def linear_data(A, B, n_traj=6, n_steps=40, seed=0):
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n_traj, n_steps - 1, B.shape[1]))
    x = np.empty((n_traj, n_steps, A.shape[0]))
    x[:, 0] = rng.normal(size=(n_traj, A.shape[0]))
    for k in range(n_steps - 1):
        x[:, k + 1] = x[:, k] @ A.T + u[:, k] @ B.T
    return x, u


def test_edmdc_recovers_a_linear_system_exactly() -> None:
    A = np.array([[0.9, 0.2, 0.0], [-0.1, 0.95, 0.05], [0.0, 0.1, 0.8]])
    B = np.array([[0.0, 1.0], [0.5, 0.0], [0.2, -0.3]])
    x, u = linear_data(A, B)
    model = fit_edmdc(IdentityLift(3), x, u, ridge=0.0)
    np.testing.assert_allclose(model.K, A, atol=1e-10)
    np.testing.assert_allclose(model.B, B, atol=1e-10)
    np.testing.assert_allclose(model.rollout(x[:, 0], x.shape[1] - 1, u), x, atol=1e-9)
    back = LinearKoopman.from_arrays(model.to_arrays(), model.attrs())
    np.testing.assert_array_equal(back.K, model.K)
    np.testing.assert_array_equal(back.B, model.B)


def test_edmdc_on_the_state_lift_holds_an_affine_input_map() -> None:
    A = np.array([[1.0, 0.1], [-0.2, 0.9]])
    B = np.array([[0.0], [0.1]])
    x, u = linear_data(A, B)
    x = x + 0.0  # affine offset through the constant: x_{t+1} = A x + B u + c
    c = np.array([0.05, -0.02])
    for k in range(x.shape[1] - 1):
        x[:, k + 1] = x[:, k] @ A.T + u[:, k] @ B.T + c
    model = fit_edmdc(state_lift(2), x, u[..., 0], ridge=0.0)
    np.testing.assert_allclose(model.K[:2, :2], A, atol=1e-10)
    np.testing.assert_allclose(model.K[:2, 2], c, atol=1e-10)
    np.testing.assert_allclose(model.B[:2], B, atol=1e-10)
    np.testing.assert_array_equal(model.C, np.eye(2, 3))


# -- MPC on a known double integrator -----------------------------------------------------


def double_integrator(dt: float = 0.05) -> LinearKoopman:
    K = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[0.5 * dt * dt], [dt]])
    return LinearKoopman(K, np.eye(2), IdentityLift(2), B)


def di_plant(dt: float = 0.05):
    m = double_integrator(dt)
    return lambda x, u, _dt: m.K @ x + m.B[:, 0] * u


@pytest.mark.parametrize("form", ["condensed", "sparse"])
def test_mpc_drives_a_double_integrator_to_target_within_bounds(form: str) -> None:
    weights = MPCWeights.diagonal([10.0, 1.0], 1e-3, 1e-3)
    mpc = KoopmanMPC(double_integrator(), 20, weights, u_max=1.0, form=form, eps=1e-6)
    run = run_closed_loop(di_plant(), mpc, np.array([0.0, 0.0]), 1.0, 120, 0.05)
    assert abs(run.x[-1, 0] - 1.0) < 1e-2 and abs(run.x[-1, 1]) < 1e-2
    assert np.all(np.abs(run.u) <= 1.0 + 1e-6)
    assert np.abs(run.u).max() > 0.99  # the bound is active: it binds, not the weights
    assert tracking_metrics(run, 1.0).violations == 0


def test_condensed_and_sparse_forms_agree() -> None:
    weights = MPCWeights.diagonal([10.0, 1.0], 1e-2, 1e-2)
    plans = []
    for form in ("condensed", "sparse"):
        mpc = KoopmanMPC(double_integrator(), 15, weights, 1.0, form=form, eps=1e-8)
        mpc.control(np.array([0.2, -0.1]), 0.5)
        plans.append(mpc.last_plan)
    np.testing.assert_allclose(plans[0], plans[1], atol=1e-4)


# -- PID ------------------------------------------------------------------------------------


def test_pid_clamps_and_does_not_wind_up() -> None:
    pid = PID(PIDGains(100.0, 50.0, 0.0), dt=0.1, u_max=2.0)
    for _ in range(50):
        assert pid.control(np.array([0.0, 0.0]), 1.0) == 2.0
    assert pid.integral == 0.0  # saturated the way the error pushes: no integration
    pid = PID(PIDGains(1.0, 0.5, 0.0), dt=0.1, u_max=10.0)
    pid.control(np.array([0.0, 0.0]), 1.0)
    assert pid.integral == pytest.approx(0.1)


def test_tuned_pid_holds_a_double_integrator() -> None:
    def score(pid):
        run = run_closed_loop(di_plant(), pid, np.zeros(2), 1.0, 200, 0.05)
        return tracking_metrics(run, 1.0).rms_error

    gains, best, tried = tune_pid(score, 0.05, 1.0, [0.5, 2.0, 8.0], [0.0, 0.2], [0.5, 2.0, 4.0])
    assert len(tried) == 18 and best == min(s for _, s in tried)
    run = run_closed_loop(di_plant(), PID(gains, 0.05, 1.0), np.zeros(2), 1.0, 200, 0.05)
    assert tracking_metrics(run, 1.0).success


# -- metrics -------------------------------------------------------------------------------


def test_metrics_on_synthetic_signals() -> None:
    t = np.arange(11) * 0.1
    x = np.array([0.0, 0.5, 0.9, 1.05, 0.97, 1.01, 1.0, 1.0, 1.0, 1.0, 1.0])
    assert settle_time(t, x, 1.0, 0.02) == pytest.approx(0.5)
    assert settle_time(t, x, 1.0, 0.1) == pytest.approx(0.2)
    assert settle_time(t, x + 1.0, 1.0, 0.02) == np.inf
    assert rms_error(np.array([1.0, -1.0, 3.0]), 1.0) == pytest.approx(np.sqrt(8 / 3))
    assert constraint_violations(np.array([0.5, 1.0, 1.1, -2.0, np.nan]), 1.0) == 3


# -- NMPC on the true block ----------------------------------------------------------------


def test_nmpc_gradient_and_internal_model_match_the_true_block() -> None:
    block = SlidingBlock(BlockConfig(**PAPER))
    nmpc = BlockNMPC(block, 0.01, 10, (100.0, 1.0), 1e-4, 1e-3, 9.81, n_sub=4)
    rng = np.random.default_rng(2)
    u, x0 = rng.uniform(-8, 8, 10), np.array([0.4, -0.6])
    truth = block.simulate_input(x0, np.arange(11) * 0.01, u)[0]
    np.testing.assert_allclose(nmpc.rollout(x0, u), truth, atol=2e-3)
    _, g = nmpc.cost_and_grad(u, x0, 0.7)
    eye, h = np.eye(10), 1e-6
    num = [
        (nmpc.cost_and_grad(u + h * e, x0, 0.7)[0] - nmpc.cost_and_grad(u - h * e, x0, 0.7)[0])
        / (2 * h)
        for e in eye
    ]
    np.testing.assert_allclose(g, num, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="raise n_sub"):
        BlockNMPC(block, 0.05, 10, (1.0, 1.0), 0.0, 0.0, 9.81, n_sub=1)


# -- closed loop on the block --------------------------------------------------------------


def test_koopman_mpc_closed_loop_smoke_on_the_block() -> None:
    from koopcli.observables.rbf import Rbf, RbfConfig

    block = SlidingBlock(BlockConfig(**PAPER))
    rng = np.random.default_rng(0)
    dt, u_max, n = 0.01, 9.81, 100
    x0 = block.sample_initial_states(12, rng)
    U = random_excitation(12, n, dt, u_max, rng)
    X = block.simulate_input(x0, np.arange(n + 1) * dt, U)
    cfg = RbfConfig(
        n_centers=30,
        eps=0.6,
        placement="kmeans",
        kmeans_n_init=1,
        max_samples=5000,
        replicates=1,
    )
    model = fit_edmdc(state_lift(2, Rbf(cfg).fit(X.reshape(-1, 2), rng)), X, U, 1e-8)
    assert model.n_lift == 33
    mpc = KoopmanMPC(model, 20, MPCWeights.diagonal([100.0, 1.0], 1e-4, 1e-3), u_max)
    run = run_closed_loop(block.step, mpc, np.array([-0.8, 0.0]), 0.3, 80, dt)
    m = tracking_metrics(run, u_max, band=0.05, tol=0.05)
    assert not run.failed and m.violations == 0
    assert abs(run.x[-1, 0] - 0.3) < 0.5 * 1.1  # moved toward the target from 1.1 away
    assert np.isfinite(m.solve_median_s)
    s = summarise([run], u_max)
    assert s["n_runs"] == 1 and s["violations"] == 0


# --- the bilinear model's SQP MPC ------------------------------------------------------------


class _Bilinear:
    """A BilinearKoopman-like model on the state lifted with a constant: ``K``, ``B``, ``N``
    (m, n, n), ``C``, ``lift``, ``n_input``, ``kind``."""

    kind = "bilinear"

    def __init__(self, K: np.ndarray, B: np.ndarray, N: np.ndarray, lift) -> None:  # noqa: ANN001
        self.K, self.B, self.N, self.lift = K, B, N, lift
        self.C = np.eye(K.shape[0])[: lift.n_in]
        self.n_input = B.shape[1]

    def rollout_lifted(self, z0: np.ndarray, plan: np.ndarray) -> np.ndarray:
        z, out = z0, []
        for u in plan:
            z = self.K @ z + self.B @ u + np.tensordot(u, self.N, axes=1) @ z
            out.append(self.C @ z)
        return np.concatenate(out)


def _toy_bilinear(scale: float) -> _Bilinear:
    from koopcli.observables import state_lift

    rng = np.random.default_rng(5)
    lift = state_lift(2)
    K = np.array([[1.0, 0.01, 0.0], [-0.05, 0.98, 0.0], [0.0, 0.0, 1.0]])
    B = np.array([[0.0], [0.01], [0.0]])
    N = scale * rng.normal(size=(1, 3, 3)) * 0.01
    N[:, 2] = 0.0  # the constant stays constant
    return _Bilinear(K, B, N, lift)


def test_bilinear_mpc_sensitivity_matches_finite_differences() -> None:
    from koopcli.control.mpc import BilinearMPC

    model = _toy_bilinear(1.0)
    mpc = BilinearMPC(model, 8, MPCWeights.diagonal([1.0, 0.1], 1e-3), 2.0)  # type: ignore[arg-type]
    z0 = np.array([0.3, -0.2, 1.0])
    plan = np.linspace(-0.5, 0.7, 8)[:, None]
    Y, G = mpc.linearise(z0, plan)
    np.testing.assert_allclose(Y, model.rollout_lifted(z0, plan), rtol=0, atol=1e-14)
    fd = np.empty_like(G)
    for j in range(8):
        d = np.zeros_like(plan)
        d[j] = 1e-6
        fd[:, j] = (model.rollout_lifted(z0, plan + d) - model.rollout_lifted(z0, plan - d)) / 2e-6
    np.testing.assert_allclose(G, fd, rtol=0, atol=1e-8)


def test_bilinear_mpc_without_input_term_is_the_linear_mpc() -> None:
    from koopcli.control.mpc import BilinearMPC
    from koopcli.models.base import LinearKoopman

    toy = _toy_bilinear(0.0)
    w = MPCWeights.diagonal([100.0, 1.0], 1e-3, 1e-3)
    lin = KoopmanMPC(LinearKoopman(toy.K, toy.C, toy.lift, toy.B), 15, w, 1.0, eps=1e-8)
    bil = BilinearMPC(toy, 15, w, 1.0, sqp_iterations=2, eps=1e-8)  # type: ignore[arg-type]
    x = np.array([0.4, 0.1])
    for _ in range(3):  # a few steps: the warm starts and the rate term agree too
        a, b = lin.control(x, 0.0), bil.control(x, 0.0)
        assert b == pytest.approx(a, abs=1e-5)
        x = x + np.array([0.01 * x[1], 0.01 * a])
