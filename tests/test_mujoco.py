"""MuJoCo scenes as a system: the shipped peg and chamfer, free flight, the actuator,
per-drop determinism (chunks give the batch's bytes), bad params, and the example study."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("mujoco")

from koopcli.io.artefacts import read_trajectories  # noqa: E402
from koopcli.params import parse_params  # noqa: E402
from koopcli.systems.mujoco import SCENE, MujocoConfig, MujocoScene  # noqa: E402

from .conftest import koop, write_params  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
G = 9.81


def scene(**over) -> MujocoScene:
    return MujocoScene(MujocoConfig.model_validate({"duration": 0.1, **over}))


def test_free_flight_is_ballistic_until_contact() -> None:
    sim = scene(duration=0.05)
    x0 = np.array([[0.001, 0.06, 0.0, 0.1, 0.0, 0.0]])  # bottom 30 mm above the hole
    result = sim.simulate(x0, sim.config.time_grid())
    t = result.t
    assert not result.per_sample["contact"].any()
    # semi-implicit Euler at 0.5 ms: O(timestep) from the exact parabola
    np.testing.assert_allclose(result.x[0, :, 1], 0.06 - G * t**2 / 2, atol=5e-4 * G * t[-1])
    np.testing.assert_allclose(result.x[0, :, 4], -G * t, atol=1e-9 + 1e-3 * G)
    np.testing.assert_allclose(result.x[0, :, 0], 0.001 + 0.1 * t, atol=1e-12)
    np.testing.assert_allclose(result.x[0, :, 2], 0.0, atol=1e-12)


def test_the_actuator_pushes_the_peg_as_F_over_m() -> None:
    sim = scene(duration=0.04, excitation={"u_max": [1.0]})
    t = sim.config.time_grid()
    x0 = np.array([[0.0, 0.07, 0.0, 0.0, 0.0, 0.0]])
    u = np.full((1, t.size - 1, 1), 0.5)  # N on 0.1 kg: 5 m/s^2
    result = sim.simulate_with_input(x0, t, u)
    np.testing.assert_allclose(result.x[0, :, 3], 5.0 * t, rtol=1e-6, atol=1e-9)
    free = sim.simulate(x0, t)
    np.testing.assert_array_equal(sim.simulate_with_input(x0, t, 0 * u).x, free.x)


def test_a_centred_upright_drop_goes_into_the_hole() -> None:
    sim = scene(duration=0.3)
    x0 = np.array([[0.0, 0.04, 0.0, 0.0, 0.0, 0.0]])
    result = sim.simulate(x0, sim.config.time_grid())
    # the peg bottom (z - 30 mm) ends on the hole floor, 40 mm deep
    assert result.x[0, -1, 1] - 0.03 == pytest.approx(-0.04, abs=1e-3)
    assert result.per_sample["contact"][0, -1]
    assert abs(result.x[0, -1, 0]) < 1e-3


def test_each_drop_is_stepped_alone_so_chunks_give_the_batch() -> None:
    sim = scene(duration=0.1)
    x0 = sim.sample_initial_states(4, np.random.default_rng(0))
    t = sim.config.time_grid()
    batch = sim.simulate(x0, t)
    alone = np.concatenate([sim.simulate(x0[i:i + 1], t).x for i in range(4)])
    np.testing.assert_array_equal(batch.x, alone)
    assert batch.x.tobytes() == MujocoScene(sim.config).simulate(x0, t).x.tobytes()


def test_the_streamed_artefact_does_not_depend_on_the_chunking(tmp_path: Path) -> None:
    from koopcli.stages import simulate as stage

    raw = small_study()
    params = parse_params(raw)
    stage.run(params, "peg_mj", tmp_path / "a.zarr", drops_per_chunk=2)
    stage.run(params, "peg_mj", tmp_path / "b.zarr")
    a = read_trajectories(tmp_path / "a.zarr", "peg_mj")
    b = read_trajectories(tmp_path / "b.zarr", "peg_mj")
    for split in ("train", "val"):
        np.testing.assert_array_equal(getattr(a, split).x, getattr(b, split).x)
        np.testing.assert_array_equal(getattr(a, split).per_sample["contact"],
                                      getattr(b, split).per_sample["contact"])


def small_study() -> dict:
    raw = yaml.safe_load((ROOT / "studies" / "mujoco_peg.yaml").read_text())
    raw["simulate"]["peg_mj"].update({"n_train": 12, "n_val": 4, "duration": 0.1})
    raw["models"] = ["freeze", "dmd", "poly"]
    raw["multistep"] = []
    raw["cluster_rbf"]["peg_mj"]["rbf"]["n_centers"] = 10
    raw["train"]["peg_mj"] = {k: v for k, v in raw["train"]["peg_mj"].items()
                              if k in ("stride", "freeze", "dmd", "poly", "rbf")}
    raw["evaluate"] = {"horizons": [10, 25], "n_boot": 200,
                       "measured": {"horizons": [5, 10], "starts_per_drop": 2}}
    return raw


def test_the_example_study_runs_end_to_end(tmp_path: Path) -> None:
    params = write_params(tmp_path / "params.yaml", small_study())
    common = ["--system", "peg_mj", "--params", params, "--data-dir", tmp_path / "data"]
    steps = [["simulate", *common], ["cluster-rbf", *common, "--model", "rbf"]]
    steps += [["train", *common, "--model", m] for m in ("freeze", "dmd", "poly", "rbf")]
    steps += [["evaluate", *common], ["export", *common, "--model", "rbf", "--format", "json"]]
    for step in steps:
        result = koop(*step)
        assert result.exit_code == 0, (step, result.output)
    metrics = json.loads((tmp_path / "data" / "peg_mj" / "metrics.json").read_text())
    assert set(metrics["models"]) == {"freeze", "dmd", "poly", "rbf"}
    doc = json.loads((tmp_path / "data" / "peg_mj" / "export" / "rbf.json").read_text())
    assert doc["state_names"] == ["x", "z", "theta", "xdot", "zdot", "thetadot"]


def test_the_shipped_study_file_validates() -> None:
    raw = yaml.safe_load((ROOT / "studies" / "mujoco_peg.yaml").read_text())
    params = parse_params(raw, "studies/mujoco_peg.yaml")
    assert params.module("peg_mj") == "mujoco" and SCENE.is_file()


def _simulate_with(tmp_path: Path, over: dict):
    """``koop simulate`` of the small MuJoCo study with ``over`` merged into its entry."""
    raw = small_study()
    raw["simulate"]["peg_mj"].update(over)
    params = write_params(tmp_path / "params.yaml", raw)
    return koop("simulate", "--system", "peg_mj", "--params", params, "--data-dir",
                tmp_path / "data")


@pytest.mark.parametrize(("over", "needle"), [
    ({"state_names": ["x"]}, "state_names and state_units need 6 entries"),
    ({"qpos_low": [0.0]}, "qpos_low and qpos_high need one bound per state_qpos index"),
    ({"pose": ["y"]}, "pose: ['y'] are not states"),
    ({"excitation": {"u_max": [1.0, 2.0]}},
     "excitation.u_max has 2 bound(s) for 1 actuator(s) ['fx']"),
])
def test_bad_scene_params_exit_2(tmp_path: Path, over: dict, needle: str) -> None:
    result = _simulate_with(tmp_path, over)
    assert result.exit_code == 2, result.output
    assert needle in result.stderr, result.stderr


@pytest.mark.parametrize(("over", "needle"), [
    ({"mjcf": "nowhere.xml"}, "nowhere.xml: MJCF file not found"),
    ({"dt": 0.0013}, "is not a whole number of MuJoCo steps"),
    ({"state_qpos": [0, 1, 7], "qpos_low": [0, 0, 0], "qpos_high": [0, 0, 0]},
     "state_qpos [7] out of range; the scene has 3"),
    ({"actuators": ["fy"], "excitation": {"u_max": [1.0], "step_multiple": 2}},
     "no actuator 'fy'"),
])
def test_scene_mismatches_exit_2_and_write_nothing(tmp_path: Path, over: dict,
                                                   needle: str) -> None:
    result = _simulate_with(tmp_path, over)
    assert result.exit_code == 2, result.output
    errors = [line for line in result.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and needle in errors[0], result.stderr
    assert not (tmp_path / "data" / "peg_mj" / "trajectories.zarr").exists()
    assert not (tmp_path / "data").exists()  # no empty entry folder either (issue 32)


def test_a_broken_mjcf_file_exit_2(tmp_path: Path) -> None:
    (tmp_path / "bad.xml").write_text("<mujoco><worldbody><geom type='nosuch'/></worldbody>"
                                      "</mujoco>")
    raw = small_study()
    raw["simulate"]["peg_mj"]["mjcf"] = str(tmp_path / "bad.xml")
    params = write_params(tmp_path / "params.yaml", raw)
    result = koop("simulate", "--system", "peg_mj", "--params", params, "--data-dir",
                  tmp_path / "data")
    assert result.exit_code == 2, result.output
    assert "bad.xml: MuJoCo cannot load it" in result.stderr


def test_a_dask_cluster_writes_the_in_process_bytes(tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    from koopcli.stages import simulate as stage

    from .test_cli import tree_digest

    raw = small_study()
    raw["simulate"]["peg_mj"].update({"n_train": 6, "n_val": 2,
                                      "excitation": {"u_max": [0.5], "step_multiple": 2}})
    params = parse_params(raw)
    local, remote = tmp_path / "local.zarr", tmp_path / "remote.zarr"
    stage.run(params, "peg_mj", local, drops_per_chunk=3)
    summary = stage.run(params, "peg_mj", remote, workers=2, drops_per_chunk=3)
    assert summary["workers"] == 2
    assert tree_digest(remote) == tree_digest(local)
    assert read_trajectories(local, "peg_mj").train.u.shape == (6, 50, 1)


# --- actuators without names (gymnasium's hopper): by index or by the joint they drive --

UNNAMED = """<mujoco>
  <option timestep="0.001" gravity="0 0 0"/>
  <worldbody>
    <body name="ball">
      <joint name="slide_x" type="slide" axis="1 0 0"/>
      <joint name="slide_z" type="slide" axis="0 0 1"/>
      <geom type="sphere" size="0.05" mass="2"/>
    </body>
  </worldbody>
  <actuator>
    <motor joint="slide_x"/>
    <motor joint="slide_z" gear="2"/>
  </actuator>
</mujoco>
"""


def unnamed_scene(tmp_path: Path, actuators: list) -> MujocoScene:
    (tmp_path / "unnamed.xml").write_text(UNNAMED)
    return MujocoScene(MujocoConfig.model_validate({
        "mjcf": str(tmp_path / "unnamed.xml"), "state_qpos": [0, 1], "state_qvel": [0, 1],
        "state_names": ["x", "z", "xdot", "zdot"], "state_units": ["m", "m", "m/s", "m/s"],
        "pose": ["x", "z"], "qpos_low": [0, 0], "qpos_high": [0, 0], "qvel_low": [0, 0],
        "qvel_high": [0, 0], "actuators": actuators, "duration": 0.02, "dt": 0.001,
        "excitation": {"u_max": [1.0] * len(actuators)}}))


def test_actuators_without_names_are_driven_by_joint_or_index(tmp_path: Path) -> None:
    """u[0] drives the joint slide_z (gear 2: 2 N per unit on 2 kg), u[1] the actuator of
    index 0 (slide_x): each axis accelerates as its own force over the mass."""
    sim = unnamed_scene(tmp_path, ["slide_z", 0])
    assert sim.input_names == ("slide_z", "actuator0")
    t = sim.config.time_grid()
    u = np.zeros((1, t.size - 1, 2))
    u[..., 0], u[..., 1] = 0.5, 1.0   # z: 0.5 * 2 N / 2 kg; x: 1 N / 2 kg
    x = sim.simulate_with_input(np.zeros((1, 4)), t, u).x[0]
    np.testing.assert_allclose(x[:, 3], 0.5 * t, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(x[:, 2], 0.5 * t, rtol=1e-9, atol=1e-12)
    swapped = unnamed_scene(tmp_path, [0, "slide_z"])
    np.testing.assert_array_equal(swapped.simulate_with_input(np.zeros((1, 4)), t,
                                                              u[..., ::-1]).x[0], x)


@pytest.mark.parametrize(("actuators", "needle"), [
    (["thigh_joint"], "no actuator 'thigh_joint' (actuators: 0: (no name) on joint slide_x, "
                      "1: (no name) on joint slide_z)"),
    ([2], "no actuator of index 2"),
    (["slide_x", 0], "names one actuator twice"),
])
def test_an_actuator_the_scene_lacks_lists_what_it_has(tmp_path: Path, actuators: list,
                                                       needle: str) -> None:
    from koopcli.errors import SimulationError

    sim = unnamed_scene(tmp_path, actuators)
    with pytest.raises(SimulationError) as info:
        sim.model()
    assert needle in str(info.value)
