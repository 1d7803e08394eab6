"""The study's task on the peg: windows of each drop, outcomes, and their comparison.

The paper considers free flight, a corner on the chamfer AC and a corner on the rounded C,
"reasonable for small tilt angles", and the insertion depth at the first two-point
contact. So a drop's *task window* ends a short settle after its first two-point contact
(or at its end without one), and earlier where its tilt leaves the study's domain; the
headline error is scored up to the first two-point contact (``eval_end``).

Outcome of a drop (true or predicted states): ``wedged`` if it has a two-point contact
and moves down less than ``wedge_slide_max`` during the settle after it; ``inserted`` if
it slides on past its two-point contact, or has none and ends inside the hole;
``not_inserted`` otherwise.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from koopcli.systems.peg.contact import inserted_batch
from koopcli.systems.peg.geometry import PegGeometry
from koopcli.systems.peg.metrics import two_point_contact

OUTCOMES = ("inserted", "wedged", "not_inserted")


def first_index(flags: np.ndarray) -> np.ndarray:
    """First True along axis 1 of (n_traj, n_steps) flags, -1 where none."""
    has = flags.any(axis=1)
    return np.where(has, flags.argmax(axis=1), -1)


def task_windows(
    geometry: PegGeometry,
    x: np.ndarray,
    settle_samples: int | None,
    tilt_max: float | None,
) -> dict[str, np.ndarray]:
    """Windows of drops ``x`` (n_traj, n_steps, 6); ``tilt_max`` in rad.

    Returns (n_traj,) arrays: ``first_two_point`` (sample index, -1 if none), ``task_end``,
    ``eval_end`` (inclusive sample indices) and ``left_domain`` (bool).
    """
    n_traj, n_steps = x.shape[:2]
    last = n_steps - 1
    flag, _ = two_point_contact(geometry, x)
    first = first_index(flag)
    if tilt_max is None:
        exit_at = np.full(n_traj, -1)
    else:
        exit_at = first_index(np.abs(x[..., 2]) > tilt_max)
    if settle_samples is None:
        task_end = np.full(n_traj, last)
        eval_end = task_end.copy()
    else:
        task_end = np.where(first >= 0, np.minimum(first + settle_samples, last), last)
        eval_end = np.where(first >= 0, np.maximum(first, 1), last)
    # only a drop that tilts out before its task is over leaves the study's domain
    left = (exit_at >= 0) & (exit_at <= task_end)
    bound = np.where(left, np.maximum(exit_at - 1, 1), last)
    task_end = np.minimum(task_end, bound)
    eval_end = np.minimum(eval_end, bound)
    return {
        "first_two_point": first.astype(np.int64),
        "task_end": task_end.astype(np.int64),
        "eval_end": eval_end.astype(np.int64),
        "left_domain": left,
    }


def classify(
    geometry: PegGeometry,
    x: np.ndarray,
    task_end: np.ndarray,
    settle_samples: int,
    slide_max: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Outcome index (into ``OUTCOMES``) and depth at the first two-point contact (m, NaN
    without one) of each drop ``x`` (n_traj, n_steps, 6), read within ``[0, task_end]``."""
    n_traj, n_steps = x.shape[:2]
    finite = np.all(np.isfinite(x[..., :3]), axis=-1)
    inside = np.arange(n_steps)[None, :] <= task_end[:, None]
    safe = np.where(finite[..., None], x, 0.0)
    flag, depth = two_point_contact(geometry, safe)
    flag &= inside & finite
    first = first_index(flag)
    rows = np.arange(n_traj)
    depth_first = np.where(first >= 0, depth[rows, np.maximum(first, 0)], np.nan)
    end_state = np.ascontiguousarray(safe[rows, task_end])
    in_hole = np.empty(n_traj, dtype=np.bool_)
    inserted_batch(geometry.as_array(), end_state, in_hole)
    in_hole &= finite[rows, task_end]
    outcome = np.where(in_hole, 0, 2)
    for i in np.flatnonzero(first >= 0):
        stop = min(first[i] + settle_samples, int(task_end[i]))
        settle = x[i, first[i] : stop + 1, 1]
        if not np.all(np.isfinite(settle)):
            outcome[i] = 2  # a prediction that diverges is no outcome of the physics
            continue
        slide = settle[0] - np.min(settle)
        outcome[i] = 1 if not slide > slide_max else 0
    return outcome.astype(np.int64), depth_first


def outcome_metrics(
    geometry: PegGeometry,
    x_pred: np.ndarray,
    x_true: np.ndarray,
    task_end: np.ndarray,
    settle_samples: int,
    slide_max: float,
) -> dict[str, Any]:
    """Predicted vs true outcomes and depths, with the confusion table and the base rate."""
    true_o, true_d = classify(geometry, x_true, task_end, settle_samples, slide_max)
    pred_o, pred_d = classify(geometry, x_pred, task_end, settle_samples, slide_max)
    confusion = [[int(np.sum((true_o == a) & (pred_o == b))) for b in range(3)] for a in range(3)]
    counts = np.bincount(true_o, minlength=3)
    both = np.isfinite(true_d) & np.isfinite(pred_d)
    return {
        "classes": list(OUTCOMES),
        "true": [OUTCOMES[i] for i in true_o],
        "predicted": [OUTCOMES[i] for i in pred_o],
        "confusion": confusion,
        "accuracy": float(np.mean(true_o == pred_o)),
        "base_rate": float(counts.max() / max(counts.sum(), 1)),
        "majority_class": OUTCOMES[int(counts.argmax())],
        "true_depth": [float(d) if np.isfinite(d) else None for d in true_d],
        "predicted_depth": [float(d) if np.isfinite(d) else None for d in pred_d],
        "depth_mae_mm": float(np.mean(np.abs(pred_d[both] - true_d[both])) * 1e3)
        if both.any()
        else None,
        "n_depth_pairs": int(both.sum()),
        "n_diverged": int((~np.all(np.isfinite(x_pred), axis=(1, 2))).sum()),
    }
