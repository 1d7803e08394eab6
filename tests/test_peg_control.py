"""Peg insertion through contact: the task rules, the batched plant, the baselines and the
closed loop, against exact answers where they exist (free flight is ballistic; an upright
peg on the hole axis falls straight in), and the params that pick the peg's task."""

from __future__ import annotations

import math

import numpy as np
import pytest

from koopcli.control.config import PegControlConfig
from koopcli.control.mpc import KoopmanMPC, MPCWeights
from koopcli.control.passive import Passive
from koopcli.errors import ParamsError
from koopcli.models.base import LinearKoopman
from koopcli.observables import state_lift
from koopcli.params import load_params
from koopcli.systems.peg.closed_loop import run_lockstep, run_metrics
from koopcli.systems.peg.insertion_rules import InsertionRules as PegTask
from koopcli.systems.peg.insertion_rules import draw_starts
from koopcli.systems.peg.mppi import PegMPPI
from koopcli.systems.peg.pd import CompliantPD, PDGains
from koopcli.systems.peg.plant import PegPlant
from koopcli.systems.peg.system import Peg, PegConfig
from koopcli.systems.peg.task import depth_below_c

DT = 5e-4
U_MAX = np.array([0.3, 0.5])


@pytest.fixture(scope="module")
def peg() -> Peg:
    return Peg(PegConfig())


@pytest.fixture(scope="module")
def plant(peg: Peg) -> PegPlant:
    cfg = peg.config
    atol = np.array([cfg.atol] * 3 + [cfg.velocity_atol] * 3)
    return PegPlant(peg.geometry.as_array(), peg.physics.as_array(peg.geometry),
                    cfg.peg_mass, cfg.gravity, cfg.rtol, atol, DT, 5)


@pytest.fixture(scope="module")
def task(peg: Peg) -> PegTask:
    return PegTask(peg.geometry, 8e-3, 10, peg.config.wedge_slide_max)


def _upright(peg: Peg, x: float, height: float, ydot: float = 0.0) -> np.ndarray:
    """A start with the bottom ``height`` above the top surface, centre at ``x``."""
    return np.array([x, height + 0.5 * peg.geometry.peg_length, 0.0, 0.0, ydot, 0.0])


def test_reference_puts_the_bottom_at_the_insertion_depth(peg: Peg, task: PegTask) -> None:
    ref = task.reference()
    assert depth_below_c(peg.geometry, ref[None])[0] == pytest.approx(8e-3, abs=1e-15)
    assert ref[[0, 2, 3, 4, 5]].tolist() == [0.0] * 5
    assert task.inserted(ref[None])[0]
    above = ref.copy()
    above[1] += 1e-4  # 0.1 mm short of the depth
    assert not task.inserted(above[None])[0]
    outside = ref.copy()
    outside[0] = peg.geometry.half_hole + 1e-4
    assert not task.inserted(outside[None])[0]


def test_outcome_reads_missed_on_the_top_surface(peg: Peg, task: PegTask) -> None:
    x = np.repeat(_upright(peg, 15e-3, 0.0)[None], 20, axis=0)  # resting on the top
    assert task.outcome(x, failed=False) == "missed"
    assert task.outcome(x, failed=True) == "missed"
    deep = np.repeat(task.reference()[None], 3, axis=0)
    assert task.outcome(deep, failed=False) == "inserted"


def test_starts_lie_in_the_box_out_of_contact(peg: Peg) -> None:
    rng = np.random.default_rng(3)
    s = draw_starts(peg.geometry, 40, rng, (1e-3, 6e-3), (4e-3, 9e-3), math.radians(3),
                    (-0.05, 0.05), (-0.2, 0.0))
    assert np.all((np.abs(s[:, 0]) >= 1e-3) & (np.abs(s[:, 0]) <= 6e-3))
    assert np.all(np.abs(s[:, 2]) <= math.radians(3))
    lowest = depth_below_c(peg.geometry, s) + peg.geometry.chamfer_depth  # -height
    assert np.all((-lowest >= 4e-3 - 1e-12) & (-lowest <= 9e-3 + 1e-12))
    # stratified: one |x| per tenth of the range
    bins = np.floor((np.abs(s[:, 0]) - 1e-3) / 5e-3 * 40).astype(int)
    assert sorted(bins.tolist()) == list(range(40))
    again = draw_starts(peg.geometry, 40, np.random.default_rng(3), (1e-3, 6e-3),
                        (4e-3, 9e-3), math.radians(3), (-0.05, 0.05), (-0.2, 0.0))
    assert np.array_equal(s, again)


def test_free_flight_step_is_ballistic_under_the_force(peg: Peg, plant: PegPlant) -> None:
    x0 = np.array([[1e-3, 0.08, 0.01, 0.02, -0.1, 0.3]])
    u = np.array([[0.2, -0.4]])
    x1, force = plant.step(x0, u)
    m, g = peg.config.peg_mass, peg.config.gravity
    ax, ay = u[0, 0] / m, u[0, 1] / m - g
    want = x0[0] + DT * np.array([x0[0, 3], x0[0, 4], x0[0, 5], ax, ay, 0.0])
    want[:2] += 0.5 * DT**2 * np.array([ax, ay])
    np.testing.assert_allclose(x1[0], want, rtol=0, atol=1e-12)
    assert force[0] == 0.0


def test_passive_upright_drop_on_the_axis_falls_straight_in(
        peg: Peg, plant: PegPlant, task: PegTask) -> None:
    h = 5e-3
    run = run_lockstep(plant, [Passive(2)], _upright(peg, 0.0, h)[None], task, 400)[0]
    assert run.outcome == "inserted"
    fall = h + peg.geometry.chamfer_depth + 8e-3
    t_exact = math.sqrt(2 * fall / peg.config.gravity)
    assert run.n_run == math.ceil(t_exact / DT)  # the first interval that ends below
    m = run_metrics(run, DT, U_MAX)
    assert m["success"] and m["violations"] == 0 and m["peak_contact_force_n"] == 0.0
    assert np.isnan(run.x[run.n_run + 1:]).all()  # stopped once inserted


def test_pd_pushes_towards_the_axis_and_clips() -> None:
    pd = CompliantPD(PDGains(kp=100.0, kd=0.0, k_theta=0.0, fy=-0.2), U_MAX)
    ref = np.zeros(6)
    assert pd.control(np.array([1e-3, 0, 0, 0, 0, 0]), ref).tolist() == [-0.1, -0.2]
    assert pd.control(np.array([-1e-2, 0, 0, 0, 0, 0]), ref).tolist() == [0.3, -0.2]


def test_violations_count_forces_beyond_the_bounds(
        peg: Peg, plant: PegPlant, task: PegTask) -> None:
    class TooStrong(Passive):
        def control(self, x: np.ndarray, target: np.ndarray) -> np.ndarray:
            return np.array([0.0, 0.6])

    run = run_lockstep(plant, [TooStrong(2)], _upright(peg, 0.0, 5e-3)[None], task, 10)[0]
    assert run_metrics(run, DT, U_MAX)["violations"] == 10


def _double_integrator(m: float, g: float) -> LinearKoopman:
    """The peg in free flight, exactly: a linear model on the state lifted with a constant
    (gravity enters through it)."""
    lift = state_lift(6)
    n = 7
    K = np.eye(n)
    for i in range(3):
        K[i, i + 3] = DT
    K[1, 6] = -0.5 * g * DT**2
    K[4, 6] = -g * DT
    B = np.zeros((n, 2))
    B[0, 0] = B[1, 1] = 0.5 * DT**2 / m
    B[3, 0] = B[4, 1] = DT / m
    C = np.hstack([np.eye(6), np.zeros((6, 1))])
    return LinearKoopman(K=K, C=C, lift=lift, B=B)


def test_koopman_mpc_centres_the_peg_in_flight(peg: Peg, plant: PegPlant, task: PegTask
                                               ) -> None:
    model = _double_integrator(peg.config.peg_mass, peg.config.gravity)
    w = MPCWeights(np.diag([1e6, 1e4, 1e3, 10, 10, 0.1]), np.eye(2), 0.1 * np.eye(2))
    mpc = KoopmanMPC(model, 20, w, U_MAX, max_iter=200)
    x0 = _upright(peg, 4e-3, 15e-3)[None]
    mpc_run = run_lockstep(plant, [mpc], x0, task, 30)[0]
    free = run_lockstep(plant, [Passive(2)], x0, task, 30)[0]
    # 4 mm off with 15 ms to go: the exact model pushes at the bound, so the peg moves
    # (nearly) the bang-bang distance u_max t^2 / 2m while the passive peg stays put
    bang = 0.5 * U_MAX[0] / peg.config.peg_mass * (30 * DT) ** 2
    assert free.x[30, 0] == 4e-3
    assert 4e-3 - mpc_run.x[30, 0] > 0.9 * bang
    assert mpc_run.u[0, 0] == pytest.approx(-U_MAX[0], abs=1e-3)
    assert run_metrics(mpc_run, DT, U_MAX)["violations"] == 0


def test_mppi_moves_towards_the_axis_and_repeats(peg: Peg, plant: PegPlant, task: PegTask
                                                 ) -> None:
    def run() -> np.ndarray:
        mppi = PegMPPI(plant, 10, 5, 12, np.array([1e6, 1e4, 1e3, 10, 10, 0.1]),
                       np.ones(2), U_MAX, 0.5 * U_MAX, 0.1, 1, seed=4)
        return run_lockstep(plant, [mppi], _upright(peg, 4e-3, 15e-3)[None], task, 20)[0].x

    a = run()
    assert a[20, 0] < 4e-3 - 1e-5  # pushed towards x = 0 (passive keeps x)
    assert np.array_equal(a, run())


def test_shipped_params_pick_the_peg_task() -> None:
    p = load_params("params.yaml")
    cfg = p.control("peg_u")
    assert isinstance(cfg, PegControlConfig) and cfg.n_tasks >= 50
    assert p.control("block_u").task == "block" and p.control("block_u").n_tasks >= 30


def test_a_peg_task_on_the_block_is_refused(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import yaml

    raw = yaml.safe_load(open("params.yaml").read())
    raw["control"]["block_u"] = {"entry": "block_u", "task": "peg"}
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(ParamsError, match="task 'peg' does not run on system 'block'"):
        load_params(path)


def test_peg_config_rejects_a_bad_box() -> None:
    with pytest.raises(ValueError, match="start_offset"):
        PegControlConfig(task="peg", start_offset=(3e-3, 1e-3))
    with pytest.raises(ValueError, match="ref_replan"):
        PegControlConfig(task="peg", ref_horizon=12, ref_replan=5)


def test_a_peg_control_typo_names_the_field(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import yaml

    raw = yaml.safe_load(open("params.yaml").read())
    raw["control"]["peg_u"]["horizn"] = 20
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(ParamsError, match=r"control\.peg_u\.horizn: "):
        load_params(path)
