"""The study's task on the peg (``peg_task``): task windows of each drop, the outcome
classes inserted / wedged / not_inserted, and the contact phases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from koopcli.systems.peg import Peg, PegConfig
from koopcli.systems.peg import task as peg_task
from koopcli.systems.peg.metrics import two_point_contact
from koopcli.systems.peg.outcomes import contact_phases

SETTLE = 50  # 5 ms at dt = 0.1 ms


def test_contact_phases_by_hand() -> None:
    labels = np.array([[0, 0, 1, 0, 2, 0], [0, 0, 0, 0, 0, 0]], dtype=np.int8)
    phases = contact_phases(labels)
    np.testing.assert_array_equal(phases["free_flight"][0], [1, 1, 0, 0, 0, 0])
    np.testing.assert_array_equal(phases["in_contact"][0], [0, 0, 1, 0, 1, 0])
    np.testing.assert_array_equal(phases["after_first_impact"][0], [0, 0, 1, 1, 1, 1])
    assert phases["free_flight"][1].all() and not phases["after_first_impact"][1].any()


def test_first_index() -> None:
    flags = np.array([[0, 0, 1, 1], [0, 0, 0, 0], [1, 0, 0, 0]], dtype=bool)
    np.testing.assert_array_equal(peg_task.first_index(flags), [2, -1, 0])


@pytest.fixture(scope="module")
def drops() -> tuple[Peg, object]:
    peg = Peg(PegConfig(duration=0.2))
    x0 = peg.sample_initial_states(6, np.random.default_rng(11))
    return peg, peg.simulate(x0, peg.config.time_grid())


def test_task_windows_end_a_settle_after_the_first_two_point_contact(drops) -> None:
    peg, result = drops
    assert peg.settle_samples(1e-4) == SETTLE
    w = peg.task_windows(result)
    assert set(w) == {"first_two_point", "task_end", "eval_end", "left_domain"}
    n_traj, n_steps = result.x.shape[:2]
    for key in ("first_two_point", "task_end", "eval_end"):
        assert w[key].shape == (n_traj,) and w[key].dtype == np.int64
    assert w["left_domain"].dtype == bool
    first, end, ev = w["first_two_point"], w["task_end"], w["eval_end"]
    assert (first >= 0).sum() >= 3, "the fixture should hold drops with a two-point contact"
    assert np.all((1 <= ev) & (ev <= end) & (end <= n_steps - 1))
    has = first >= 0
    assert np.all(end[has] <= first[has] + SETTLE)
    assert np.all(ev[has] <= first[has])
    inside = ~w["left_domain"]
    np.testing.assert_array_equal(ev[has & inside], first[has & inside])
    np.testing.assert_array_equal(
        end[has & inside], np.minimum(first + SETTLE, n_steps - 1)[has & inside]
    )
    np.testing.assert_array_equal(end[~has & inside], n_steps - 1)
    # the first two-point contact is where the detector first fires
    flag, _ = two_point_contact(peg.geometry, result.x)
    np.testing.assert_array_equal(first, peg_task.first_index(flag))


def test_a_tiny_tilt_limit_cuts_the_windows_where_the_tilt_leaves(drops) -> None:
    peg, result = drops
    tilt = math.radians(0.05)
    w = peg_task.task_windows(peg.geometry, result.x, SETTLE, tilt)
    exit_at = peg_task.first_index(np.abs(result.x[..., 2]) > tilt)
    np.testing.assert_array_equal(w["left_domain"], exit_at >= 0)
    assert w["left_domain"].sum() >= 5  # initial tilts are up to 3 deg
    left = w["left_domain"]
    assert np.all(w["task_end"][left] <= np.maximum(exit_at[left] - 1, 1))
    assert np.all(w["eval_end"][left] <= w["task_end"][left])
    # every state inside a cut window is inside the domain (but sample 0, 1 are kept)
    for i in np.flatnonzero(left):
        if exit_at[i] > 1:
            assert np.all(np.abs(result.x[i, : w["task_end"][i] + 1, 2]) <= tilt)


def test_without_settle_or_tilt_limit_the_whole_drop_is_the_task(drops) -> None:
    peg, result = drops
    w = peg_task.task_windows(peg.geometry, result.x, None, None)
    last = result.x.shape[1] - 1
    np.testing.assert_array_equal(w["task_end"], last)
    np.testing.assert_array_equal(w["eval_end"], last)
    assert not w["left_domain"].any()
    cfg = PegConfig(duration=0.2, settle_after_two_point=None, domain_tilt_max_deg=None)
    np.testing.assert_array_equal(Peg(cfg).task_windows(result)["task_end"], last)


# --- outcomes ---------------------------------------------------------------------------


def straight_drop(peg: Peg, n_steps: int = 101, depth_below_c: float = 5e-3) -> np.ndarray:
    """A centred, upright peg moved straight down from 1 cm above the top surface until its
    bottom is ``depth_below_c`` below C: never touches, ends in the hole."""
    geo = peg.geometry
    half = geo.peg_length / 2
    y = np.linspace(0.01 + half, -geo.chamfer_depth - depth_below_c + half, n_steps)
    x = np.zeros((1, n_steps, 6))
    x[0, :, 1] = y
    return x


def classify(peg: Peg, x: np.ndarray, task_end) -> tuple[list[str], np.ndarray]:
    end = np.broadcast_to(np.asarray(task_end), (x.shape[0],)).astype(np.int64)
    outcome, depth = peg_task.classify(peg.geometry, x, end, SETTLE, peg.config.wedge_slide_max)
    return [peg_task.OUTCOMES[o] for o in outcome], depth


def test_a_straight_drop_into_the_hole_is_inserted_only_at_its_end(drops) -> None:
    peg, _ = drops
    x = straight_drop(peg)
    flag, _ = two_point_contact(peg.geometry, x)
    assert not flag.any()
    assert classify(peg, x, 100)[0] == ["inserted"]
    outcome, depth = classify(peg, x, 10)  # read before it is down: not inserted
    assert outcome == ["not_inserted"] and np.isnan(depth[0])
    # off to the side of the hole it cannot be inserted
    side = x.copy()
    side[..., 0] = peg.geometry.half_hole + peg.geometry.chamfer_width + 0.02
    assert classify(peg, side, 100)[0] == ["not_inserted"]


def drops_with_contact(drops) -> tuple[Peg, np.ndarray, np.ndarray]:
    peg, result = drops
    first = peg.task_windows(result)["first_two_point"]
    keep = first >= 0
    return peg, result.x[keep], first[keep]


def test_held_after_the_two_point_contact_is_wedged(drops) -> None:
    peg, x, first = drops_with_contact(drops)
    held = x.copy()
    for i, f in enumerate(first):
        held[i, f:] = x[i, f]
    end = np.minimum(first + SETTLE, x.shape[1] - 1)
    outcome, depth = classify(peg, held, end)
    assert outcome == ["wedged"] * len(first)
    assert np.all(np.isfinite(depth)) and np.all(depth > 0)


def test_sliding_on_after_the_two_point_contact_is_inserted(drops) -> None:
    peg, x, first = drops_with_contact(drops)
    slid = x.copy()
    slide = 3 * peg.config.wedge_slide_max
    for i, f in enumerate(first):
        slid[i, f:] = x[i, f]
        steps = np.arange(slid.shape[1] - f)
        slid[i, f:, 1] -= slide * np.minimum(steps / SETTLE, 1.0)
    end = np.minimum(first + SETTLE, x.shape[1] - 1)
    assert classify(peg, slid, end)[0] == ["inserted"] * len(first)


def test_diverged_prediction_counts_as_not_inserted(drops) -> None:
    peg, result = drops
    w = peg.task_windows(result)
    pred = result.x.copy()
    pred[0, 1:] = np.inf
    pred[1, 1:] = np.nan
    outcome, depth = peg_task.classify(
        peg.geometry, pred, w["task_end"], SETTLE, peg.config.wedge_slide_max
    )
    out = peg.outcome_metrics(pred, result.x, w, 1e-4)
    assert outcome[0] == outcome[1] == peg_task.OUTCOMES.index("not_inserted")
    assert np.isnan(depth[:2]).all()
    assert out["n_diverged"] == 2
    assert out["predicted"][:2] == ["not_inserted", "not_inserted"]
    assert out["predicted_depth"][:2] == [None, None]


def test_perfect_prediction_scores_perfectly(drops) -> None:
    peg, result = drops
    w = peg.task_windows(result)
    out = peg.outcome_metrics(result.x, result.x, w, 1e-4)
    assert out["classes"] == ["inserted", "wedged", "not_inserted"]
    assert out["accuracy"] == 1.0 and out["n_diverged"] == 0
    c = np.array(out["confusion"])
    assert c.shape == (3, 3) and c.sum() == 6 and np.all(c == np.diag(np.diag(c)))
    assert out["predicted"] == out["true"]
    assert out["base_rate"] == pytest.approx(c.diagonal().max() / 6)
    assert out["majority_class"] == out["classes"][int(c.diagonal().argmax())]
    if out["n_depth_pairs"]:
        assert out["depth_mae_mm"] == pytest.approx(0.0, abs=1e-12)
    # freezing at x0 never reaches a two-point contact: nothing is wedged or inserted
    frozen = np.repeat(result.x[:, :1], result.x.shape[1], axis=1)
    out = peg.outcome_metrics(frozen, result.x, w, 1e-4)
    assert out["predicted"] == ["not_inserted"] * 6
    assert out["n_depth_pairs"] == 0 and out["depth_mae_mm"] is None


def test_phase_masks_come_from_the_stored_labels(drops) -> None:
    peg, result = drops
    masks = peg.phase_masks(result.x, result.per_sample)
    touching = result.per_sample["contact"] > 0
    np.testing.assert_array_equal(masks["in_contact"], touching)
    assert np.all(masks["free_flight"] | masks["after_first_impact"])
    np.testing.assert_array_equal(peg.focus_mask(result.x, result.per_sample), touching)
    # without stored labels they are recomputed from the states, identically
    np.testing.assert_array_equal(peg.focus_mask(result.x, {}), touching)


@pytest.mark.parametrize("bad", [np.nan, -np.inf], ids=["nan", "-inf"])
def test_diverging_in_the_settle_is_not_an_outcome_of_the_physics(drops, bad) -> None:
    peg, x, first = drops_with_contact(drops)
    pred = x.copy()
    pred[0, first[0] + 1 :] = bad
    end = np.minimum(first + SETTLE, x.shape[1] - 1)
    assert classify(peg, pred, end)[0][0] == "not_inserted"
