"""Contact-aware evaluation of peg predictions: phases and insertion outcomes.

Predicted states are judged with the same geometry and detectors as simulated ones
(``peg_metrics``), so a model's insertion depth is what a user of its predictions would
read off them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from koopcli.systems.peg.geometry import PegGeometry
from koopcli.systems.peg.metrics import first_two_point_depth, is_inserted


def contact_phases(contact: np.ndarray) -> dict[str, np.ndarray]:
    """Masks (n_traj, n_steps) from true contact labels (n_traj, n_steps).

    ``free_flight``: before the first contact; ``in_contact``: a label > 0;
    ``after_first_impact``: every sample from the first contact on.
    """
    touching = contact > 0
    started = np.cumsum(touching, axis=1) > 0
    return {
        "free_flight": ~started,
        "in_contact": touching,
        "after_first_impact": started,
    }


def insertion_outcomes(
    geometry: PegGeometry,
    x_pred: np.ndarray,
    true_depth: np.ndarray,
    true_inserted: np.ndarray,
) -> dict[str, Any]:
    """Predicted vs true insertion depth and inserted/not-inserted confusion.

    ``x_pred`` (n_traj, n_steps, 6); ``true_depth`` (n_traj,) m, NaN where no two-point
    contact happens; ``true_inserted`` (n_traj,) bool. Depths in the result are in m,
    their mean absolute error in mm (over drops where both depths exist).
    """
    finite = np.all(np.isfinite(x_pred), axis=(1, 2))
    safe = np.where(finite[:, None, None], x_pred, 0.0)
    depth = np.where(finite, first_two_point_depth(geometry, safe), np.nan)
    inserted = np.where(finite, is_inserted(geometry, safe), False)
    truth = np.asarray(true_inserted, dtype=bool)
    both = np.isfinite(depth) & np.isfinite(true_depth)
    return {
        "predicted_depth": [None if not np.isfinite(d) else float(d) for d in depth],
        "true_depth": [None if not np.isfinite(d) else float(d) for d in true_depth],
        "depth_mae_mm": float(np.mean(np.abs(depth[both] - true_depth[both])) * 1e3)
        if both.any()
        else None,
        "n_depth_pairs": int(both.sum()),
        "predicted_inserted": [bool(v) for v in inserted],
        "confusion": {
            "true_inserted_pred_inserted": int(np.sum(truth & inserted)),
            "true_inserted_pred_not": int(np.sum(truth & ~inserted)),
            "true_not_pred_inserted": int(np.sum(~truth & inserted)),
            "true_not_pred_not": int(np.sum(~truth & ~inserted)),
        },
        "accuracy": float(np.mean(truth == inserted)),
        "n_diverged": int((~finite).sum()),
    }
