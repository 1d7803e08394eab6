"""The study's task on the peg (``peg_task``): task windows of each drop, the outcome
classes inserted / wedged / not_inserted read with a band around the walls (issue 21),
the gaps to the hole walls they are read from, and the contact phases."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from koopcli.systems.peg import Peg, PegConfig
from koopcli.systems.peg import task as peg_task
from koopcli.systems.peg.clearance import hole_gaps
from koopcli.systems.peg.contact import inserted_batch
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


# --- the gap helper -----------------------------------------------------------------------


def upright(peg: Peg, dx: float = 0.0, below_c: float = 0.01, theta: float = 0.0) -> np.ndarray:
    """An upright peg with its bottom ``below_c`` below C, moved ``dx`` to the right."""
    geo = peg.geometry
    x = np.zeros(6)
    x[0], x[1], x[2] = dx, -geo.chamfer_depth - below_c + geo.peg_length / 2, theta
    return x


def test_gaps_of_an_upright_peg_are_half_the_clearance_each(drops) -> None:
    peg, _ = drops
    c = peg.geometry.clearance
    gl, gr, at_l, at_r = hole_gaps(peg.geometry, upright(peg))
    assert gl == pytest.approx(c / 2, abs=1e-12) and gr == pytest.approx(c / 2, abs=1e-12)
    assert 0.0 <= at_l <= peg.geometry.peg_length and 0.0 <= at_r <= peg.geometry.peg_length
    for d in (2e-4, -3e-4, 7e-4):  # 7e-4: 0.2 mm into the right wall
        gl, gr, _, _ = hole_gaps(peg.geometry, upright(peg, d))
        assert gl == pytest.approx(c / 2 + d, abs=1e-12)
        assert gr == pytest.approx(c / 2 - d, abs=1e-12)
    # the bottom corners meet the walls first: a small tilt closes one gap by w/2 (1-cos)
    # + ..., the centred upright peg is the widest gap; any tilt narrows the sum of gaps
    gl, gr, _, _ = hole_gaps(peg.geometry, upright(peg, theta=math.radians(1.0)))
    assert gl + gr < c


def test_gaps_are_large_above_the_hole_and_infinite_for_a_diverged_pose(drops) -> None:
    peg, _ = drops
    above = upright(peg, below_c=-peg.geometry.chamfer_depth - 0.01)  # 1 cm above the top
    gl, gr, _, _ = hole_gaps(peg.geometry, above)
    assert gl > 0.01 and gr > 0.01  # the far bottom corner to the other side's C: 26 mm
    bad = upright(peg)
    bad[1] = np.nan
    gl, gr, at_l, at_r = hole_gaps(peg.geometry, bad)
    assert np.isinf(gl) and np.isinf(gr) and np.isnan(at_l) and np.isnan(at_r)


def test_no_gap_on_either_side_is_the_exact_two_point_contact(regime) -> None:
    peg, x, _ = regime
    gl, gr, _, _ = hole_gaps(peg.geometry, x)
    flag, _ = two_point_contact(peg.geometry, x)
    assert flag.sum() > 1000
    np.testing.assert_array_equal((gl <= 0) & (gr <= 0), flag)


# --- outcomes -----------------------------------------------------------------------------

OLD_KEPT_MAX = 0.8  # today's exact-contact rule keeps 37% under these shifts (240 drops)


@pytest.fixture(scope="module")
def regime() -> tuple[Peg, np.ndarray, np.ndarray]:
    """60 drops of the paper's regime (tilts +-3 deg, landing fractions 0.1-0.9), their
    states and task ends."""
    peg = Peg(PegConfig(duration=0.2))
    x0 = peg.sample_initial_states(60, np.random.default_rng(5))
    result = peg.simulate(x0, peg.config.time_grid())
    return peg, result.x, peg.task_windows(result)["task_end"]


def classify(peg: Peg, x: np.ndarray, task_end, band: float | None = None):
    end = np.broadcast_to(np.asarray(task_end), (x.shape[0],)).astype(np.int64)
    out = peg_task.classify(peg.geometry, x, end, SETTLE, peg.config.wedge_slide_max, band)
    return [peg_task.OUTCOMES[o] for o in out.outcome], out


def exact_rule(peg: Peg, x: np.ndarray, task_end: np.ndarray) -> np.ndarray:
    """Today's classifier (before issue 21): wedged only on an exact two-point contact."""
    geo, n_traj, n_steps = peg.geometry, x.shape[0], x.shape[1]
    flag, _ = two_point_contact(geo, x)
    flag &= np.arange(n_steps)[None, :] <= task_end[:, None]
    first = peg_task.first_index(flag)
    rows = np.arange(n_traj)
    in_hole = np.empty(n_traj, dtype=np.bool_)
    inserted_batch(geo.as_array(), np.ascontiguousarray(x[rows, task_end]), in_hole)
    outcome = np.where(in_hole, 0, 2)
    for i in np.flatnonzero(first >= 0):
        settle = x[i, first[i] : min(first[i] + SETTLE, int(task_end[i])) + 1, 1]
        outcome[i] = 1 if not settle[0] - settle.min() > peg.config.wedge_slide_max else 0
    return outcome


def metrics(peg: Peg, pred: np.ndarray, x: np.ndarray, end: np.ndarray) -> dict:
    out = peg.outcome_metrics(pred, x, {"task_end": end}, 1e-4)
    json.dumps(out, allow_nan=False)
    return out


def test_the_truth_classifies_as_itself(regime) -> None:
    peg, x, end = regime
    out = metrics(peg, x[None], x, end)
    counts = {k: out["true"].count(k) for k in peg_task.OUTCOMES}
    assert counts["wedged"] >= 10 and counts["inserted"] >= 10, counts
    assert out["accuracy"] == 1.0 and out["accuracy_members"] == [1.0]
    assert out["accuracy_low"] == out["accuracy_high"] == 1.0
    c = np.array(out["confusion"])
    assert c.sum() == x.shape[0] and np.all(c == np.diag(np.diag(c)))
    assert out["depth_mae_mm"] == 0.0 and out["n_depth_pairs"] == x.shape[0]
    assert out["n_contact_mismatch"] == 0 and out["n_diverged"] == 0
    assert out["band_m"] == pytest.approx(0.25 * peg.geometry.clearance)
    assert out["predicted_depth"] == out["true_depth"] and None not in out["true_depth"]
    # a single (n_traj, n_steps, 6) set is one member
    assert metrics(peg, x, x, end) == out


def shifted(peg: Peg, x: np.ndarray, which: str) -> np.ndarray:
    """The drops moved by a tenth of the clearance in x or y, or tilted by the angle
    that moves a bottom corner that far (both signs: ``which`` is e.g. ``"x-"``)."""
    c = peg.geometry.clearance
    j = {"x": 0, "y": 1, "theta": 2}[which[:-1]]
    step = 0.1 * c if j < 2 else 0.1 * c / (peg.geometry.peg_length / 2)
    out = x.copy()
    out[..., j] += step if which[-1] == "+" else -step
    return out


@pytest.fixture(scope="module")
def exact_outcomes(regime) -> tuple[np.ndarray, np.ndarray]:
    """The regime's true outcomes by today's rule and by the band rule with no band."""
    peg, x, end = regime
    return exact_rule(peg, x, end), classify(peg, x, end, band=0.0)[1].outcome


@pytest.mark.parametrize("which", ["x+", "x-", "y+", "y-", "theta+", "theta-"])
def test_a_near_miss_keeps_its_outcome(regime, exact_outcomes, which) -> None:
    peg, x, end = regime
    near = shifted(peg, x, which)
    out = metrics(peg, near, x, end)
    assert out["accuracy"] >= 0.95, out["confusion"]
    assert out["depth_mae_mm"] < 0.25  # 0.02-0.10 mm over 240 drops
    if which[0] == "y":
        return  # a shift in y keeps most exact contacts (95-98% kept over 240 drops)
    # today's rule flips the wedged drops to inserted when the shift is sideways ...
    old = np.mean(exact_rule(peg, near, end) == exact_outcomes[0])
    assert old < OLD_KEPT_MAX, old
    # ... and so does the band rule with no band
    zero = classify(peg, near, end, band=0.0)[1].outcome
    assert np.mean(zero == exact_outcomes[1]) < OLD_KEPT_MAX


def test_a_prediction_drifting_out_of_the_hole_is_not_inserted(regime) -> None:
    peg, x, end = regime
    truth = peg_task.classify(peg.geometry, x, end, SETTLE, peg.config.wedge_slide_max)
    keep = np.flatnonzero(truth.outcome != 2)
    drift = x[keep].copy()
    below = peg_task.depth_below_c(peg.geometry, drift) > 0
    steps = np.arange(x.shape[1])
    for row, i in enumerate(keep):
        entry = int(np.argmax(below[row]))  # the lower corner passes C: the peg enters
        ramp = np.clip((steps - entry) / max(end[i] - entry, 1), 0.0, 1.0)
        drift[row, :, 0] += 0.03 * ramp  # 3 cm sideways by task_end
    out = metrics(peg, drift, x[keep], end[keep])
    assert out["predicted"] == ["not_inserted"] * keep.size
    assert out["n_diverged"] == 0 and out["accuracy"] == 0.0


@pytest.mark.parametrize("bad", [np.nan, np.inf], ids=["nan", "inf"])
def test_a_diverged_prediction_is_not_inserted_and_counted(regime, bad) -> None:
    peg, x, end = regime
    pred = x.copy()
    pred[0, 5:] = bad
    pred[1, end[1] // 2 :, 3] = bad  # a velocity alone
    pred[2, end[2] + 1 :] = bad  # after the task: not read
    out = metrics(peg, pred, x, end)
    assert out["n_diverged"] == 2
    assert out["predicted"][:2] == ["not_inserted"] * 2
    assert out["predicted"][2:] == out["true"][2:]
    assert out["predicted_depth"][:2] == [None, None]
    # a diverged drop is scored, at the cap (the hole depth), not dropped
    assert out["depth_cap_m"] == peg.geometry.hole_depth
    assert out["depth_mae_mm"] == pytest.approx(2 * 40.0 / x.shape[0])


def test_every_member_scored_and_the_majority_vote(regime) -> None:
    peg, x, end = regime
    truth = classify(peg, x, end)[0]
    wedged = [i for i, o in enumerate(truth) if o == "wedged"]
    inserted = [i for i, o in enumerate(truth) if o == "inserted"]
    w, v, ins = wedged[0], wedged[1], inserted[0]
    slid = x.copy()  # drop w slides on from the start of its outcome window: inserted
    start = end[w] - SETTLE
    ramp = np.clip((np.arange(x.shape[1]) - start) / SETTLE, 0.0, 1.0)
    slid[w, :, 1] -= 3 * peg.config.wedge_slide_max * ramp
    nan = x.copy()
    nan[[w, v, ins], 1:] = np.nan
    # votes of the members (slid, nan, x): w inserted / not_inserted / wedged, a three-way
    # tie that goes to the class listed first, inserted; v wedged / not_inserted / wedged;
    # ins inserted / not_inserted / inserted
    pred = np.stack([slid, nan, x])
    out = metrics(peg, pred, x, end)
    n = x.shape[0]
    assert classify(peg, slid[[w]], end[[w]])[0] == ["inserted"]
    assert out["n_members"] == 3
    np.testing.assert_allclose(out["accuracy_members"], [1 - 1 / n, 1 - 3 / n, 1.0])
    assert out["accuracy_low"] == pytest.approx(1 - 3 / n) and out["accuracy_high"] == 1.0
    assert [out["predicted"][i] for i in (w, v, ins)] == ["inserted", "wedged", "inserted"]
    assert out["accuracy"] == pytest.approx(1 - 1 / n)
    assert out["n_diverged"] == 3
    c = np.array(out["confusion"])
    assert c[1, 0] == 1 and c.sum() == n and np.trace(c) == n - 1
    # a tie between two members goes to the class listed first
    two = metrics(peg, np.stack([nan, x]), x, end)
    assert [two["predicted"][i] for i in (w, ins)] == ["wedged", "inserted"]
    with pytest.raises(ValueError, match="n_members"):
        peg.outcome_metrics(pred[:, :, :-1], x, {"task_end": end}, 1e-4)


def straight_drop(peg: Peg, n_steps: int = 101, depth_below_c: float = 5e-3) -> np.ndarray:
    """A centred, upright peg moved straight down from 1 cm above the top surface until its
    bottom is ``depth_below_c`` below C: never touches, ends in the hole."""
    geo = peg.geometry
    half = geo.peg_length / 2
    y = np.linspace(0.01 + half, -geo.chamfer_depth - depth_below_c + half, n_steps)
    x = np.zeros((1, n_steps, 6))
    x[0, :, 1] = y
    return x


def test_a_straight_drop_into_the_hole_is_inserted_only_at_its_end(drops) -> None:
    peg, _ = drops
    x = straight_drop(peg)
    assert classify(peg, x, 100)[0] == ["inserted"]
    outcome, out = classify(peg, x, 10)  # read before it is down: not inserted
    assert outcome == ["not_inserted"] and not out.contact[0]
    # without a two-point contact the depth is the lower corner's below C at task_end
    assert classify(peg, x, 100)[1].depth[0] == pytest.approx(5e-3, abs=1e-12)
    assert out.depth[0] < 0  # still above C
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
    outcome, out = classify(peg, held, end)
    assert outcome == ["wedged"] * len(first)
    assert np.all(out.contact) and np.all(out.depth > 0)
    # the depth is the exact one where the contact is exact
    _, depth = two_point_contact(peg.geometry, x[np.arange(len(first)), first])
    np.testing.assert_allclose(out.depth, depth, atol=1e-12)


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


def test_resting_on_the_hole_bottom_is_inserted(drops) -> None:
    peg, _ = drops
    geo = peg.geometry
    # leaning on both walls, lower corner on the bottom, still: in, not wedged
    theta = math.radians(1.5)
    x = upright(peg, below_c=geo.hole_depth - geo.chamfer_depth, theta=theta)
    x[1] += 0.5 * geo.peg_width * math.sin(theta)
    gl, gr, _, _ = hole_gaps(geo, x)
    x[0] += 0.5 * (gr - gl)  # the same gap on both sides
    gl, gr, _, _ = hole_gaps(geo, x)
    assert gl == pytest.approx(gr, abs=1e-6) and abs(gl) <= peg_task.default_band(geo)
    still = np.repeat(x[None, None], 2 * SETTLE, axis=1)
    assert classify(peg, still, 2 * SETTLE - 1)[0] == ["inserted"]
    # the same pose held 5 mm above the bottom is wedged
    still[..., 1] += 5e-3
    assert classify(peg, still, 2 * SETTLE - 1)[0] == ["wedged"]


def test_perfect_and_frozen_predictions(drops) -> None:
    peg, result = drops
    w = peg.task_windows(result)
    out = peg.outcome_metrics(result.x[None], result.x, w, 1e-4)
    assert out["classes"] == ["inserted", "wedged", "not_inserted"]
    assert out["accuracy"] == 1.0 and out["n_diverged"] == 0
    c = np.array(out["confusion"])
    assert c.shape == (3, 3) and c.sum() == 6 and np.all(c == np.diag(np.diag(c)))
    assert out["predicted"] == out["true"]
    assert out["base_rate"] == pytest.approx(c.diagonal().max() / 6)
    assert out["majority_class"] == out["classes"][int(c.diagonal().argmax())]
    assert out["depth_mae_mm"] == pytest.approx(0.0, abs=1e-12)
    # freezing at x0 never enters the hole: not inserted, and its depth miss is counted
    frozen = np.repeat(result.x[:, :1], result.x.shape[1], axis=1)
    out = peg.outcome_metrics(frozen[None], result.x, w, 1e-4)
    assert out["predicted"] == ["not_inserted"] * 6
    assert out["n_depth_pairs"] == 6 and out["n_contact_mismatch"] >= 3
    miss = np.abs(np.array(out["predicted_depth"]) - np.array(out["true_depth"]))
    assert out["depth_mae_mm"] == pytest.approx(np.mean(miss) * 1e3) and np.all(miss > 0.005)


@pytest.mark.parametrize("bad", [np.nan, -np.inf], ids=["nan", "-inf"])
def test_diverging_in_the_settle_is_not_an_outcome_of_the_physics(drops, bad) -> None:
    peg, x, first = drops_with_contact(drops)
    pred = x.copy()
    pred[0, first[0] + 1 :] = bad
    end = np.minimum(first + SETTLE, x.shape[1] - 1)
    outcome, out = classify(peg, pred, end)
    assert outcome[0] == "not_inserted" and out.diverged[0] and np.isnan(out.depth[0])


def test_phase_masks_come_from_the_stored_labels(drops) -> None:
    peg, result = drops
    masks = peg.phase_masks(result.x, result.per_sample)
    touching = result.per_sample["contact"] > 0
    np.testing.assert_array_equal(masks["in_contact"], touching)
    assert np.all(masks["free_flight"] | masks["after_first_impact"])
    np.testing.assert_array_equal(peg.focus_mask(result.x, result.per_sample), touching)
    # without stored labels they are recomputed from the states, identically
    np.testing.assert_array_equal(peg.focus_mask(result.x, {}), touching)
