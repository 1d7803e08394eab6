"""Inputs through the pipeline (issue 12): simulate records u, EDMD fits [K B] (EDMDc),
rollouts replay u, evaluate and the report say which models used it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from koopcli.errors import ParamsError
from koopcli.io.artefacts import read_model, read_trajectories
from koopcli.models import LinearKoopman, TrainingSet
from koopcli.models.base import ChunkedTrainingSet
from koopcli.models.linear_fit import fit_edmd
from koopcli.observables import state_lift
from koopcli.observables.identity import IdentityLift
from koopcli.params import load_params, parse_params
from koopcli.simulation import simulate_in_memory
from koopcli.stages import simulate
from koopcli.systems import get_system
from koopcli.systems.block import BlockConfig, SlidingBlock
from koopcli.systems.excitation import (
    ExcitationConfig,
    excitation_inputs,
    random_excitation,
    strided_inputs,
)

from .conftest import koop, tiny_params_dict, write_params

U_MAX = 9.81


def input_params(tmp_path: Path, n_train: int = 10, n_val: int = 4) -> Path:
    """The tiny block study with a recorded random force."""
    raw = tiny_params_dict()
    raw["simulate"]["block"].update(n_train=n_train, n_val=n_val,
                                    excitation={"u_max": [U_MAX]})
    return write_params(tmp_path / "params.yaml", raw)


# --- excitation ---------------------------------------------------------------------------


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n_int=st.integers(1, 80),
       bounds=st.lists(st.floats(0.0, 20.0), min_size=1, max_size=3))
def test_excitation_is_bounded_and_one_channel_is_random_excitation(
        seed: int, n_int: int, bounds: list[float]) -> None:
    cfg = ExcitationConfig(u_max=tuple(bounds))
    u = excitation_inputs(cfg, 3, n_int, 0.01, np.random.default_rng(seed))
    assert u.shape == (3, n_int, len(bounds))
    assert np.all(np.abs(u) <= np.asarray(bounds) + 1e-12)
    one = excitation_inputs(ExcitationConfig(u_max=(bounds[0],)), 3, n_int, 0.01,
                            np.random.default_rng(seed))[..., 0]
    ref = random_excitation(3, n_int, 0.01, bounds[0], np.random.default_rng(seed))
    assert one.tobytes() == ref.tobytes()


def test_excitation_config_refuses_bad_bounds() -> None:
    with pytest.raises(ValueError, match="u_max"):
        ExcitationConfig(u_max=())
    with pytest.raises(ValueError, match="u_max"):
        ExcitationConfig(u_max=(-1.0,))
    with pytest.raises(ValueError, match="hold_range"):
        ExcitationConfig(u_max=(1.0,), hold_range=(0.5, 0.1))


def test_params_refuse_inputs_the_system_does_not_take_and_a_stride(tmp_path: Path) -> None:
    raw = tiny_params_dict()
    raw["simulate"]["block"]["excitation"] = {"u_max": [1.0, 2.0]}
    with pytest.raises(ParamsError, match=r"simulate\.block\.excitation\.u_max"):
        parse_params(raw)
    raw["simulate"]["block"]["excitation"] = {"u_max": [1.0], "step_multiple": 3}
    raw["train"]["block"]["stride"] = 2
    with pytest.raises(ParamsError, match=r"excitation\.step_multiple: 3 is not a multiple"):
        parse_params(raw)
    raw["simulate"]["block"]["excitation"]["step_multiple"] = 4
    parse_params(raw)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), q=st.integers(1, 6), n_int=st.integers(1, 60))
def test_inputs_on_the_model_step(seed: int, q: int, n_int: int) -> None:
    cfg = ExcitationConfig(u_max=(2.0, 1.0), step_multiple=q, hold_range=(0.01, 0.1))
    u = excitation_inputs(cfg, 2, n_int, 0.01, np.random.default_rng(seed))
    assert u.shape == (2, n_int, 2)
    # every level starts on a multiple of q, so any stride dividing q puts one input on
    # each model step: the input of step k is the one at its first interval
    for stride in (s for s in range(1, q + 1) if q % s == 0):
        got = strided_inputs(u, stride)
        n_model = len(range(0, n_int + 1, stride))
        assert got.shape == (2, n_model - 1, 2)
        assert np.array_equal(got, u[:, : (n_model - 1) * stride : stride])


def test_inputs_that_change_inside_a_model_step_are_refused() -> None:
    u = np.zeros((1, 6, 1))
    u[0, 3] = 1.0
    with pytest.raises(ValueError, match="change inside a model step of 2"):
        strided_inputs(u, 2)


# --- the block with an input ----------------------------------------------------------------


def test_block_zero_input_is_simulate_bit_for_bit() -> None:
    block = SlidingBlock(BlockConfig())
    t = np.arange(51) * 0.01
    x0 = block.sample_initial_states(3, np.random.default_rng(1))
    got = block.simulate_with_input(x0, t, np.zeros((3, 50, 1))).x
    assert got.tobytes() == block.simulate(x0, t).x.tobytes()
    with pytest.raises(ValueError, match="n_steps - 1, 1"):
        block.simulate_with_input(x0, t, np.zeros((3, 50)))


def test_streamed_inputs_equal_the_in_memory_path(tmp_path: Path) -> None:
    params = input_params(tmp_path, n_train=7, n_val=3)
    p = load_params(params)
    config = p.simulation("block")
    sim = get_system("block")(config)
    want = simulate_in_memory(sim, p.seed, "block", 7, 3, config.time_grid())
    out = tmp_path / "trajectories.zarr"
    simulate.run(p, "block", out, drops_per_chunk=3)
    data = read_trajectories(out, "block")
    assert data.attrs["input_names"] == ["u"] and data.attrs["input_units"] == ["N"]
    for name, split in (("train", data.train), ("val", data.val)):
        assert split.u.shape == (split.x.shape[0], split.x.shape[1] - 1, 1)
        assert split.u.tobytes() == want[name]["u"].tobytes()
        assert split.x.tobytes() == want[name]["x"].tobytes()
    # the initial states are the autonomous study's (the inputs have a stream of their
    # own), and the forces act: the same starts end elsewhere
    autonomous = SlidingBlock(BlockConfig(**{**config.model_dump(), "excitation": None}))
    free = simulate_in_memory(autonomous, p.seed, "block", 7, 3, config.time_grid())
    # (to an ulp: LSODA's first sample is its own interpolation at t_0)
    np.testing.assert_allclose(free["train"]["x"][:, 0], data.train.x[:, 0], rtol=1e-14,
                               atol=1e-15)
    assert "u" not in free["train"]
    assert np.abs(free["train"]["x"][:, -1, 0] - data.train.x[:, -1, 0]).max() > 1e-2


def test_an_autonomous_set_has_no_u(tmp_path: Path) -> None:
    p = load_params(write_params(tmp_path / "params.yaml", tiny_params_dict()))
    out = tmp_path / "trajectories.zarr"
    simulate.run(p, "block", out)
    data = read_trajectories(out, "block")
    assert data.train.u is None and "input_names" not in data.attrs
    lazy = read_trajectories(out, "block", lazy=True)
    assert lazy.train.training_set().n_input == 0


# --- EDMDc ----------------------------------------------------------------------------------


def linear_data(n_traj: int = 12, n_steps: int = 40, seed: int = 0
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """x_{t+1} = A x_t + b u_t from random starts and inputs: (A, b, x, u)."""
    rng = np.random.default_rng(seed)
    A = np.array([[0.99, 0.05], [-0.05, 0.97]])
    b = np.array([[0.0], [0.1]])
    u = rng.uniform(-1, 1, (n_traj, n_steps - 1, 1))
    x = np.empty((n_traj, n_steps, 2))
    x[:, 0] = rng.uniform(-1, 1, (n_traj, 2))
    for t in range(n_steps - 1):
        x[:, t + 1] = x[:, t] @ A.T + u[:, t] @ b.T
    return A, b, x, u


def test_edmdc_recovers_a_linear_system_with_input() -> None:
    A, b, x, u = linear_data()
    model = fit_edmd(IdentityLift(2), TrainingSet.full(x, u), ridge=0.0)
    assert model.n_input == 1
    np.testing.assert_allclose(model.K, A, atol=1e-10)
    np.testing.assert_allclose(model.B, b, atol=1e-10)
    # the rollout replays u: exact on the data; without u it refuses
    np.testing.assert_allclose(model.rollout(x[:, 0], x.shape[1] - 1, u), x, atol=1e-9)
    with pytest.raises(ValueError, match="give u"):
        model.rollout(x[:, 0], 5)
    with pytest.raises(ValueError, match="u has shape"):
        model.rollout(x[:, 0], 5, u[:, :3])


def test_edmdc_from_chunks_is_the_in_memory_fit_bit_for_bit() -> None:
    _, _, x, u = linear_data(n_traj=9)
    length = np.array([40, 30, 1, 40, 25, 40, 2, 40, 33])
    memory = fit_edmd(state_lift(2), TrainingSet(x, length, u=u), ridge=1e-10)
    chunked = ChunkedTrainingSet(
        lambda: (x[i:i + 4] for i in range(0, 9, 4)), length, 2,
        input_blocks=lambda: (u[i:i + 4] for i in range(0, 9, 4)), n_input=1,
    )
    other = fit_edmd(state_lift(2), chunked, ridge=1e-10)
    assert memory.K.tobytes() == other.K.tobytes()
    assert memory.B.tobytes() == other.B.tobytes()


def test_linear_koopman_with_b_round_trips_its_arrays() -> None:
    A, b, x, u = linear_data(n_traj=3)
    model = LinearKoopman(A, np.eye(2), IdentityLift(2), b)
    again = LinearKoopman.from_arrays(model.to_arrays(), model.attrs())
    assert again.B.tobytes() == b.tobytes()
    autonomous = LinearKoopman(A, np.eye(2), IdentityLift(2))
    assert "B" not in autonomous.to_arrays()
    # a model without B ignores the inputs it is given
    assert np.array_equal(autonomous.rollout(x[:, 0], 5, u), autonomous.rollout(x[:, 0], 5))
    with pytest.raises(ValueError, match="B shape"):
        LinearKoopman(A, np.eye(2), IdentityLift(2), np.zeros((3, 1)))


# --- the stages -------------------------------------------------------------------------------


def test_input_study_trains_edmdc_and_evaluates_with_the_recorded_inputs(tmp_path: Path
                                                                          ) -> None:
    params = input_params(tmp_path, n_train=30, n_val=6)
    data, reports = tmp_path / "data", tmp_path / "reports"
    common = ["--system", "block", "--params", params, "--data-dir", data]
    for step in (["simulate", *common], ["cluster-rbf", *common, "--model", "rbf"],
                 ["cluster-rbf", *common, "--model", "rbf_uniform"],
                 *(["train", *common, "--model", m]
                   for m in ("freeze", "dmd", "knn", "poly", "rbf", "rbf_uniform")),
                 ["evaluate", *common],
                 ["report", "--params", params, "--data-dir", data, "--out-dir", reports]):
        result = koop(*step)
        assert result.exit_code == 0, (step, result.output)
    rbf = read_model(data / "block" / "models" / "rbf.zarr", "block", "rbf").members[0]
    assert rbf.n_input == 1 and rbf.B.shape == (rbf.n_lift, 1)
    metrics = json.loads((data / "block" / "metrics.json").read_text())
    assert metrics["inputs"] == ["u"]
    n_input = {k: v["n_input"] for k, v in metrics["models"].items()}
    assert n_input == {"freeze": 0, "dmd": 1, "knn": 0, "poly": 1, "rbf": 1, "rbf_uniform": 1}
    # knowing the force pays: EDMDc on the RBFs beats the same lift fitted without it
    traj = read_trajectories(data / "block" / "trajectories.zarr", "block")
    blind = fit_edmd(rbf.lift, TrainingSet.full(traj.train.x), ridge=1e-8)
    val = traj.val
    err = lambda pred: np.sqrt(np.mean((pred - val.x) ** 2))  # noqa: E731
    n = val.x.shape[1] - 1
    assert err(rbf.rollout(val.x[:, 0], n, val.u)) < 0.5 * err(blind.rollout(val.x[:, 0], n))
    html = (reports / "report.md").read_text() if (reports / "report.md").exists() else \
        (reports / "report.html").read_text()
    assert "Models with a B" in html and "ignore the input" in html


def test_peg_with_inputs_trains_on_the_strided_model_step(tmp_path: Path) -> None:
    raw = {**tiny_params_dict(), "systems": {"peg": "peg"}, "rbf_models": [],
           "models": ["freeze", "dmd"]}
    raw["simulate"] = {"peg": {"n_train": 4, "n_val": 2, "duration": 0.03, "dt": 1e-4,
                               "excitation": {"u_max": [0.3, 0.5], "hold_range": [0.005, 0.01],
                                              "step_multiple": 5}}}
    raw.pop("cluster_rbf")
    raw["train"] = {"peg": {"stride": 5, "freeze": {}, "dmd": {}}}
    raw["evaluate"]["horizons"] = [10]
    params = write_params(tmp_path / "params.yaml", raw)
    data = tmp_path / "data"
    common = ["--system", "peg", "--params", params, "--data-dir", data]
    for step in (["simulate", *common], ["train", *common, "--model", "freeze"],
                 ["train", *common, "--model", "dmd"], ["evaluate", *common]):
        result = koop(*step)
        assert result.exit_code == 0, (step, result.output)
    traj = read_trajectories(data / "peg" / "trajectories.zarr", "peg")
    assert traj.attrs["input_names"] == ["Fx", "Fy"]
    assert traj.train.u.shape == (4, 300, 2)
    dmd = read_model(data / "peg" / "models" / "dmd.zarr", "peg", "dmd").members[0]
    assert dmd.B.shape == (7, 2)
    strided = traj.val.strided(5)
    assert strided.u.shape == (2, 60, 2)
    assert np.array_equal(strided.u, traj.val.u[:, ::5])
    metrics = json.loads((data / "peg" / "metrics.json").read_text())
    assert metrics["inputs"] == ["Fx", "Fy"] and metrics["models"]["dmd"]["n_input"] == 2


@pytest.mark.parametrize(("module", "duration", "digest"), [
    ("block", 0.5, "cb758eed50a72927d382515c3ace1088f61e47bc31bf9acee02dbdd0af165ccf"),
    ("peg", 0.03, "0166137d6d0325462d9f464029bd034459c28070f1f2778f67f5abf9e5e97320"),
])
def test_autonomous_drops_keep_the_bytes_they_had_before_inputs(
        module: str, duration: float, digest: str) -> None:
    # sha256 of x of 3 default drops (seed 0) from the code before inputs existed. Since
    # issue 21 the streams are keyed by the study entry, not the module; an entry named
    # after its module (`block`, `peg`) draws what the module-keyed streams drew, so these
    # digests stand (the variants block_u, peg_u and peg_wide got new drops)
    import hashlib

    cls = get_system(module)
    config = cls.Config(duration=duration)
    out = simulate_in_memory(cls(config), 0, module, 2, 1, config.time_grid())
    got = hashlib.sha256(out["train"]["x"].tobytes() + out["val"]["x"].tobytes()).hexdigest()
    assert got == digest
