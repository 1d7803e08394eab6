"""The peg's insertion decided in contact (issue 31): starts on the chamfer, the upright
success rule and the wedge rule, the ceiling planner on a couple of tasks, and the plumbing
that runs two control blocks on one entry (params, registry, stage, report)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from koopcli.control.passive import Passive
from koopcli.control.task import Streams
from koopcli.errors import ParamsError
from koopcli.params import load_params, parse_params
from koopcli.systems import TASK_SYSTEMS, TASKS
from koopcli.systems.peg.contact import gap_lower_bound, sd_batch
from koopcli.systems.peg.contact_task import ContactConfig, ContactTask
from koopcli.systems.peg.insertion_rules import UprightRules, draw_on_chamfer
from koopcli.systems.peg.system import Peg, PegConfig
from koopcli.systems.peg.task import depth_below_c
from tests.conftest import koop, output_digests, write_params

ROOT = Path(__file__).resolve().parents[1]

TILT = (math.radians(1.5), math.radians(3.0))


@pytest.fixture(scope="module")
def peg() -> Peg:
    return Peg(PegConfig(excitation={"u_max": [0.3, 0.5], "hold_range": [0.01, 0.03],
                                     "step_multiple": 5}))


def _task(peg: Peg, **over: object) -> ContactTask:
    cfg = ContactConfig(task="peg_contact", **{"n_tasks": 4, "ref_n_tasks": 2, **over})
    return ContactTask(cfg, peg, dt=5e-4, entry="peg_contact",
                       streams=Streams(0, "peg_contact"), stride=5)


def _lower_corner(peg: Peg, x: np.ndarray) -> np.ndarray:
    """The bottom corner (n, 2) of each start (n, 6) on its chamfer's side (left first)."""
    geo = peg.geometry
    side = np.where(np.arange(x.shape[0]) % 2 == 0, -1.0, 1.0)
    bx, by = side * 0.5 * geo.peg_width, -0.5 * geo.peg_length
    c, s = np.cos(x[:, 2]), np.sin(x[:, 2])
    return np.stack([x[:, 0] + c * bx - s * by, x[:, 1] + s * bx + c * by], axis=1)


def test_starts_lie_just_above_the_chamfer_out_of_contact(peg: Peg) -> None:
    geo = peg.geometry
    s = draw_on_chamfer(geo, 40, np.random.default_rng(2), (0.1, 0.9), (1e-4, 5e-4), TILT,
                        (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    g = geo.as_array()
    assert all(gap_lower_bound(g, row) > 0.0 for row in s)       # nothing touches ...
    corner = np.ascontiguousarray(_lower_corner(peg, s))
    sd, normal, feature = np.empty(40), np.empty((40, 2)), np.empty(40, np.int64)
    sd_batch(g, corner, sd, normal, feature)
    assert np.all(sd < 2.5e-3) and np.mean(sd < 5.5e-4) > 0.9   # ... but little flight
    upper = draw_on_chamfer(geo, 40, np.random.default_rng(2), (0.5, 0.9), (1e-4, 5e-4), TILT,
                            (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    corner_up = np.ascontiguousarray(_lower_corner(peg, upper))
    sd_batch(g, corner_up, sd, normal, feature)
    # the shipped family: the corner the vertical gap above the chamfer, whose normal is
    # the chamfer angle off the vertical
    cos = math.cos(geo.chamfer_angle)
    assert np.all((sd > 0.99e-4 * cos) & (sd < 5.01e-4 * cos))
    reach = np.abs(corner[:, 0]) - geo.half_hole                 # over the chamfer, C to A
    assert np.all((reach > 0.05 * geo.chamfer_width) & (reach < 0.95 * geo.chamfer_width))
    assert np.all(np.sign(corner[::2, 0]) == -1) and np.all(np.sign(corner[1::2, 0]) == 1)
    tilt = np.abs(s[:, 2])
    assert np.all((tilt >= TILT[0]) & (tilt <= TILT[1]))
    assert (s[:, 2] > 0).any() and (s[:, 2] < 0).any()
    assert np.all(s[:, 3:] == 0.0)


def test_upright_rule_needs_the_depth_and_the_tilt(peg: Peg) -> None:
    rules = UprightRules(peg.geometry, 8e-3, 10, peg.config.wedge_slide_max, math.radians(1.0))
    ref = rules.reference()
    assert depth_below_c(peg.geometry, ref[None])[0] == pytest.approx(8e-3)
    assert rules.inserted(ref[None])[0]
    tilted = ref.copy()
    tilted[1] -= 2e-3                      # deeper, so a 2 deg tilt keeps the depth
    tilted[2] = math.radians(2.0)
    assert not rules.inserted(tilted[None])[0]
    tilted[2] = math.radians(0.9)
    assert rules.inserted(tilted[None])[0]
    # at the depth and at rest but tilted 2 deg, touching neither wall: in the hole, not
    # inserted upright, not wedged: late (the report says what late means for this task)
    run = np.repeat(tilted[None], 12, axis=0)
    run[:, 2] = math.radians(2.0)
    assert rules.outcome(run, failed=False) == "late"
    assert rules.outcome(np.repeat(ref[None], 3, axis=0), failed=False) == "inserted"


def test_each_block_draws_its_tasks_from_its_own_named_stream(peg: Peg) -> None:
    """Two blocks of the same task on one entry draw their own tasks (the stream is the
    block's name), and one block draws the same tasks every run; tuning tasks come from
    another stream than the held-out ones."""
    cfg = ContactConfig(task="peg_contact", n_tasks=6, ref_n_tasks=2)

    def starts(name: str) -> tuple[np.ndarray, np.ndarray]:
        task = ContactTask(cfg, peg, dt=5e-4, entry=name, streams=Streams(0, name), stride=5)
        return task.held_out().starts, task.tuning().starts

    held, tuning = starts("peg_contact")
    again, _ = starts("peg_contact")
    other, _ = starts("peg_contact_b")
    np.testing.assert_array_equal(held, again)
    assert not np.allclose(held, other)
    assert not np.allclose(held[: len(tuning)], tuning[: len(held)])


def test_a_stalled_two_point_contact_is_wedged_and_a_sliding_one_is_not(peg: Peg) -> None:
    """The wedge rule on real runs: the last states of passive drops that stall on two
    points read wedged; the same states sliding down faster than the rule allows do not."""
    task = _task(peg, n_tasks=8, ref_n_tasks=2)
    held = task.held_out()
    runs = task.run_fresh(lambda: Passive(2), held, np.arange(held.n))
    wedged = [r for r in runs if r.outcome == "wedged"]
    assert wedged, [r.outcome for r in runs]
    rules = task.rules
    for r in wedged:
        end = r.x[: r.n_run + 1][-(rules.wedge_window + 1):]
        assert rules.outcome(end, failed=False) == "wedged"
        sliding = end.copy()
        sliding[:, 1] -= np.linspace(0.0, 2.0 * rules.slide_max, end.shape[0])
        assert rules.outcome(sliding, failed=False) != "wedged"


def test_a_passive_drop_on_the_chamfer_wedges_or_slides_in_tilted(peg: Peg) -> None:
    """From the chamfer without a force, some tasks fail: the outcome is contact's."""
    task = _task(peg, n_tasks=8, ref_n_tasks=2)
    held = task.held_out()
    runs = task.run_fresh(lambda: Passive(2), held, np.arange(held.n))
    outcomes = [r.outcome for r in runs]
    assert "inserted" in outcomes and "wedged" in outcomes
    # no flight to speak of: every run touches within 12 ms (the largest gap, 0.5 mm, falls
    # in 10 ms)
    for r in runs:
        assert np.nanmax(r.force[:24]) > 0.0


def test_the_ceiling_planner_inserts_upright_where_the_passive_drop_does_not(
        peg: Peg) -> None:
    task = _task(peg, n_tasks=8, ref_n_tasks=8)
    held = task.held_out()
    passive = task.run_fresh(lambda: Passive(2), held, np.arange(held.n))
    failed = [i for i, r in enumerate(passive) if r.outcome != "inserted"][:2]
    assert failed, "the passive drop inserted every task"
    ceiling = task.ceiling()
    idx = np.asarray(failed)
    runs = task.run_fresh(ceiling.make, held, idx)
    for r in runs:
        assert r.outcome == "inserted", r.outcome
        assert abs(r.x[r.n_run, 2]) <= math.radians(task.cfg.tilt_tol_deg)
        assert np.isfinite(r.solve_s[: r.n_run]).all()


def test_the_config_takes_the_chamfer_starts_not_the_flight_box() -> None:
    cfg = ContactConfig(task="peg_contact")
    assert cfg.n_tasks >= 100 and cfg.u_max[0] < 0.98 and cfg.u_max[1] < 0.98
    assert "start_offset" not in ContactConfig.model_fields
    with pytest.raises(ValueError, match="start_offset"):
        ContactConfig(task="peg_contact", start_offset=(0.0, 1e-3))
    with pytest.raises(ValueError, match="start_fraction"):
        ContactConfig(task="peg_contact", start_fraction=(0.2, 1.4))
    with pytest.raises(ValueError, match="tilt_min_deg"):
        ContactConfig(task="peg_contact", tilt_min_deg=3.0, tilt_max_deg=2.0)


def test_a_tilt_beyond_the_training_drops_is_refused(peg: Peg) -> None:
    cfg = ContactConfig(task="peg_contact", tilt_max_deg=4.0)
    with pytest.raises(ParamsError, match="control.c.tilt_max_deg"):
        ContactTask.check(cfg, peg, "c")
    ContactTask.check(ContactConfig(task="peg_contact"), peg, "c")


def test_the_task_is_registered_on_the_peg() -> None:
    assert TASKS["peg_contact"] is ContactTask
    assert TASK_SYSTEMS["peg_contact"] == "peg" == ContactTask.system


def test_the_shipped_study_runs_the_contact_task_beside_the_flight_one() -> None:
    p = load_params(ROOT / "params.yaml")
    assert p.control_entry("peg_u_contact") == p.control_entry("peg_u") == "peg_u"
    cfg = p.control("peg_u_contact")
    assert isinstance(cfg, ContactConfig) and cfg.n_tasks >= 100
    assert p.control("peg_u").task == "peg"
    assert "dmd" in cfg.models
    assert {m for m in cfg.models if m.endswith("_ms")} >= {"combined_ms", "rbf_ms"}


def _raw_shipped() -> dict:
    return yaml.safe_load((ROOT / "params.yaml").read_text())


@pytest.mark.parametrize(("block", "needle"), [
    ({"task": "peg_contact"}, "control.c.entry: missing"),
    ({"entry": "peg_uu", "task": "peg_contact"}, "did you mean 'peg_u'?"),
    ({"entry": "peg_u", "task": "peg_contatc"}, "did you mean 'peg_contact'?"),
    ({"entry": "block_u", "task": "peg_contact"}, "does not run on system 'block'"),
    ({"entry": "peg_u", "task": "peg_contact", "tilt_tol": 1}, "did you mean 'tilt_tol_deg'"),
])
def test_a_bad_control_block_is_one_clear_error(tmp_path: Path, block: dict,
                                                needle: str) -> None:
    raw = _raw_shipped()
    raw["control"]["c"] = block
    with pytest.raises(ParamsError, match=needle.replace("?", r"\?").replace("'", "'")):
        parse_params(raw, "params.yaml")


def test_a_block_named_after_another_entry_is_refused() -> None:
    raw = _raw_shipped()
    raw["control"]["peg"] = {"entry": "peg_u", "task": "peg_contact"}
    with pytest.raises(ParamsError, match="control.peg.entry: 'peg_u', but 'peg' is itself"):
        parse_params(raw, "params.yaml")


def test_an_unknown_control_name_suggests_the_closest() -> None:
    p = load_params(ROOT / "params.yaml")
    with pytest.raises(ParamsError, match="did you mean 'peg_u_contact'"):
        p.control("peg_u_contac")


# --- the stage: two control blocks on one tiny peg entry ------------------------------

TINY = {
    "models": ["dmd"], "n_tasks": 3, "run_duration": 0.04, "pd_n_tasks": 2,
    "pd_kp": [60.0], "pd_kd": [3.0], "pd_k_theta": [0.0, 10.0], "pd_fy": [-0.5],
    "ref_n_tasks": 2, "ref_horizon": 10, "ref_samples": 6,
}


def _tiny_raw() -> dict:
    return {
        "seed": 0,
        "systems": {"peg": "peg"},
        "models": ["freeze", "dmd"],
        "rbf_models": [],
        "simulate": {"peg": {"n_train": 8, "n_val": 3, "duration": 0.06,
                             "excitation": {"u_max": [0.3, 0.5], "hold_range": [0.01, 0.03],
                                            "step_multiple": 5}}},
        "train": {"peg": {"stride": 5, "freeze": {}, "dmd": {}}},
        "control": {"peg": {"entry": "peg", "task": "peg", **{k: v for k, v in TINY.items()
                                                             if k != "pd_fy"}},
                    "peg_contact": {"entry": "peg", "task": "peg_contact", **TINY}},
    }


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("peg_contact")
    params = write_params(root / "params.yaml", _tiny_raw())
    data = root / "data"
    common = ["--params", params, "--data-dir", data]
    for step in (["simulate", "-s", "peg", *common],
                 *(["train", "-s", "peg", *common, "--model", m] for m in ("dmd", "freeze")),
                 ["control", "--system", "peg", *common],
                 ["control", "--control", "peg_contact", *common]):
        result = koop(*step)
        assert result.exit_code == 0, (step, result.output)
    return params, data


def test_two_blocks_on_one_entry_write_under_their_names(study: tuple[Path, Path]) -> None:
    _, data = study
    flight = json.loads((data / "peg" / "control_metrics.json").read_text())
    contact = json.loads((data / "peg_contact" / "control_metrics.json").read_text())
    assert flight["task"] == "peg" and contact["task"] == "peg_contact"
    assert contact["entry"] == flight["entry"] == "peg"
    assert contact["order"] == ["passive", "pd", "koopman_mpc_dmd", "mppi"]
    assert contact["fingerprint"] != flight["fingerprint"]
    assert (data / "peg_contact" / "control" / "mppi.zarr").is_file()
    assert (data / "peg_contact" / "timing" / "control.json").is_file()
    assert contact["params"]["tilt_tol_deg"] == 1.0 and "entry" not in contact["params"]


def test_the_contact_stage_repeats_its_bytes(study: tuple[Path, Path], tmp_path: Path) -> None:
    params, data = study
    before = output_digests(data / "peg_contact" / "control",
                            data / "peg_contact" / "control_metrics.json")
    out, metrics = tmp_path / "control", tmp_path / "control_metrics.json"
    result = koop("control", "-c", "peg_contact", "--params", params, "--data-dir", data,
                  "--out-dir", out, "--metrics", metrics)
    assert result.exit_code == 0, result.output
    assert output_digests(out, metrics) == before


def test_an_unknown_control_block_is_one_error(study: tuple[Path, Path]) -> None:
    params, data = study
    result = koop("control", "--control", "peg_contat", "--params", params, "--data-dir", data)
    assert result.exit_code == 2
    assert "--control: 'peg_contat' is not a control block" in result.stderr
    assert "did you mean 'peg_contact'?" in result.stderr


def test_the_report_has_a_section_per_block(study: tuple[Path, Path]) -> None:
    from koopcli.report.control import control_section
    from koopcli.report.document import Document

    params, data = study
    p = load_params(params)
    doc = Document("t")
    for name in ("peg", "peg_contact"):
        control_section(doc, p, data, name)
    md = doc.to_markdown()
    assert "Control through contact: peg (task peg on peg)" in md
    assert "Control through contact: peg_contact (task peg_contact on peg)" in md
    assert "decided in contact" in md and "tilt within 1 deg" in md
    assert "stale" not in md


def test_the_lockstep_tuner_chooses_what_one_gain_at_a_time_chooses(peg: Peg) -> None:
    """tune_pd steps every grid point on every start together; one grid point at a time,
    its starts stepped together, must give the same choice and record."""
    import itertools

    from koopcli.systems.peg.closed_loop import run_lockstep
    from koopcli.systems.peg.pd import CompliantPD, PDGains, choose, tune_pd

    task = _task(peg, n_tasks=4, ref_n_tasks=2)
    starts = task.tuning().starts[:3]
    grid = ((240.0, 60.0), (3.0,), (10.0, 0.0), (0.5, -0.5))   # the winner is not first
    n = task.n_steps
    gains_grid = [PDGains(*g) for g in itertools.product(*grid)]
    per_gain = [run_lockstep(task.plant, [CompliantPD(g, task.u_max)] * len(starts), starts,
                             task.rules, n) for g in gains_grid]
    one = choose(gains_grid, per_gain, task.dt, task.u_max)
    together = tune_pd(task.plant, task.rules, starts, n, task.dt, task.u_max, *grid)
    assert one == together
    gains, record = together
    assert record["n_inserted"] > 0 and (gains.kp, gains.k_theta, gains.fy) != (240.0, 10.0, 0.5)
