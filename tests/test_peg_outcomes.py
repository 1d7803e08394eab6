"""Contact-aware evaluation of peg predictions: phases and insertion outcomes."""

from __future__ import annotations

import numpy as np
import pytest

from koopcli.systems.peg import Peg, PegConfig
from koopcli.systems.peg_outcomes import contact_phases, insertion_outcomes


def test_contact_phases_by_hand() -> None:
    labels = np.array([[0, 0, 1, 0, 2, 0], [0, 0, 0, 0, 0, 0]], dtype=np.int8)
    phases = contact_phases(labels)
    np.testing.assert_array_equal(phases["free_flight"][0], [1, 1, 0, 0, 0, 0])
    np.testing.assert_array_equal(phases["in_contact"][0], [0, 0, 1, 0, 1, 0])
    np.testing.assert_array_equal(phases["after_first_impact"][0], [0, 0, 1, 1, 1, 1])
    assert phases["free_flight"][1].all() and not phases["after_first_impact"][1].any()


@pytest.fixture(scope="module")
def drops() -> tuple[Peg, object]:
    peg = Peg(PegConfig(duration=0.3))
    x0 = peg.sample_initial_states(6, np.random.default_rng(11))
    return peg, peg.simulate(x0, peg.config.time_grid())


def test_perfect_prediction_scores_perfectly(drops) -> None:
    peg, result = drops
    out = peg.outcome_metrics(result.x, result.x, result.per_trajectory)
    assert out["accuracy"] == 1.0 and out["n_diverged"] == 0
    c = out["confusion"]
    assert c["true_inserted_pred_not"] == 0 and c["true_not_pred_inserted"] == 0
    assert sum(c.values()) == 6
    if out["n_depth_pairs"]:
        assert out["depth_mae_mm"] == pytest.approx(0.0, abs=1e-12)


def test_diverged_prediction_counts_as_not_inserted(drops) -> None:
    peg, result = drops
    pred = result.x.copy()
    pred[0, 50:] = np.inf
    out = insertion_outcomes(
        peg.geometry,
        pred,
        result.per_trajectory["insertion_depth"],
        result.per_trajectory["inserted"],
    )
    assert out["n_diverged"] == 1
    assert out["predicted_depth"][0] is None and out["predicted_inserted"][0] is False


def test_phase_masks_come_from_the_stored_labels(drops) -> None:
    peg, result = drops
    masks = peg.phase_masks(result.x, result.per_sample)
    touching = result.per_sample["contact"] > 0
    np.testing.assert_array_equal(masks["in_contact"], touching)
    assert np.all(masks["free_flight"] | masks["after_first_impact"])
