"""The study's task on the peg: windows of each drop, outcomes, and their comparison.

The paper considers free flight, a corner on the chamfer AC and a corner on the rounded C,
"reasonable for small tilt angles", and the insertion depth at the first two-point
contact. So a drop's *task window* ends a short settle after its first two-point contact
(or at its end without one), and earlier where its tilt leaves the study's domain; the
headline error is scored up to the first two-point contact (``eval_end``). The windows
use the exact contact of :func:`~koopcli.systems.peg.metrics.two_point_contact`.

Outcomes are read with a tolerance instead, the same rule on true and predicted states,
so that a prediction missing both walls by a few micrometres is not scored as a different
outcome. A *band two-point contact* is a sample where both sides of the peg are within
``band`` (m; default :data:`BAND_FRACTION` of the clearance) of the hole boundary on
their side, its wall or rounded C (:func:`~koopcli.systems.peg.clearance.hole_gaps`;
penetration counts). The *outcome window* is the settle that ends the task,
``[task_end - settle_samples, task_end]``: for a true drop whose window was not cut, the
settle after its first two-point contact. A drop is

* ``not_inserted`` if any state up to ``task_end`` is not finite (a diverged
  prediction; counted), or if at ``task_end`` the peg is not in the hole: not both
  bottom corners below the level of C with the centre of mass between the walls (a
  prediction that drifts out of the hole, one still above it, one that toppled);
* ``wedged`` if it has a band two-point contact in the outcome window, moves down less
  than ``slide_max`` over that window (its first height minus its lowest), and its
  lower bottom corner has not come within ``band`` of the hole bottom by ``task_end``
  (a peg resting on the bottom, leaning on both walls, is in);
* ``inserted`` otherwise: in the hole, having slid on or without a two-point contact.

The outcome is read in the window that ends the task and not a settle after the first band
contact: a true drop comes within 0.25 mm of both walls a median 4.6 ms (1.7 mm of travel)
before it touches both, so a stall read from there calls nearly every wedged drop inserted,
and the depth read there moves by 0.8 mm under a 0.1 mm sideways shift.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from koopcli.systems.peg.clearance import hole_gaps
from koopcli.systems.peg.contact import inserted_batch
from koopcli.systems.peg.geometry import PegGeometry
from koopcli.systems.peg.metrics import two_point_contact

OUTCOMES = ("inserted", "wedged", "not_inserted")

BAND_FRACTION = 0.25
"""Default band of a two-point contact as a fraction of the clearance (0.25 mm of 1 mm)."""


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


def default_band(geometry: PegGeometry) -> float:
    """The band of a two-point contact, :data:`BAND_FRACTION` of the clearance, m."""
    return BAND_FRACTION * geometry.clearance


def band_two_point(
    geometry: PegGeometry, x: np.ndarray, band: float
) -> tuple[np.ndarray, np.ndarray]:
    """Whether each state is within ``band`` (m) of the hole boundary on both sides.

    Parameters
    ----------
    geometry : PegGeometry
    x : ndarray, shape (..., 6)
    band : float
        Largest gap to each side's wall or rounded C that counts as touching it, m
        (0: exact contact, as :func:`~koopcli.systems.peg.metrics.two_point_contact`).

    Returns
    -------
    flag : ndarray of bool, shape (...)
    depth : ndarray of float64, shape (...)
        Insertion depth of the contact: distance along the peg axis from its bottom face
        to the higher of the two sides' nearest approaches, m; NaN where ``flag`` is false.
    """
    gap_l, gap_r, at_l, at_r = hole_gaps(geometry, x)
    flag = (gap_l <= band) & (gap_r <= band)
    return flag, np.where(flag, np.fmax(at_l, at_r), np.nan)


def _lowest_corner(geometry: PegGeometry, x: np.ndarray) -> np.ndarray:
    """Height of the lower bottom corner of each state (..., 6), m."""
    th = x[..., 2]
    return (
        x[..., 1]
        - 0.5 * geometry.peg_length * np.cos(th)
        - 0.5 * geometry.peg_width * np.abs(np.sin(th))
    )


def depth_below_c(geometry: PegGeometry, x: np.ndarray) -> np.ndarray:
    """How far the peg's lower bottom corner is below the level of C, m (negative above),
    for states (..., 6)."""
    return -geometry.chamfer_depth - _lowest_corner(geometry, x)


class DropOutcomes(NamedTuple):
    """What :func:`classify` reads off each drop; every field has shape (n_traj,)."""

    outcome: np.ndarray
    """Index into :data:`OUTCOMES`, int64."""
    depth: np.ndarray
    """Insertion depth, m: at the first band two-point contact in the outcome window, or
    without one the lower bottom corner's depth below C at ``task_end``; NaN if diverged."""
    contact: np.ndarray
    """bool: a band two-point contact in the outcome window."""
    diverged: np.ndarray
    """bool: a non-finite state up to ``task_end``."""


def classify(
    geometry: PegGeometry,
    x: np.ndarray,
    task_end: np.ndarray,
    settle_samples: int,
    slide_max: float,
    band: float | None = None,
) -> DropOutcomes:
    """Outcome and insertion depth of each drop (the rules are in the module docstring).

    Parameters
    ----------
    geometry : PegGeometry
    x : ndarray, shape (n_traj, n_steps, 6)
        True or predicted states.
    task_end : ndarray of int, shape (n_traj,)
        Last sample of each drop's task (inclusive); nothing after it is read.
    settle_samples : int
        Length of the outcome window in samples (0: ``task_end`` alone).
    slide_max : float
        Downward travel over the outcome window below which a band two-point contact is
        wedged, m.
    band : float, optional
        Gap to each side's wall or rounded C that counts as a contact, m; default
        :func:`default_band`.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 3 or x.shape[-1] != 6:
        raise ValueError(f"x must have shape (n_traj, n_steps, 6), got {x.shape}")
    n_traj, n_steps = x.shape[:2]
    band = default_band(geometry) if band is None else float(band)
    end = np.minimum(np.asarray(task_end, dtype=np.int64), n_steps - 1)
    steps = np.arange(n_steps)[None, :]
    in_task = steps <= end[:, None]
    window = in_task & (steps >= (end - max(int(settle_samples), 0))[:, None])
    finite = np.all(np.isfinite(x), axis=-1)
    diverged = np.any(~finite & in_task, axis=1)
    safe = np.where(finite[..., None], x, 0.0)
    rows = np.arange(n_traj)

    flag, depth_at = band_two_point(geometry, safe, band)
    flag &= window
    contact = flag.any(axis=1)
    first = np.where(contact, flag.argmax(axis=1), 0)
    y = safe[..., 1]
    start = np.maximum(end - max(int(settle_samples), 0), 0)
    slide = y[rows, start] - np.where(window, y, np.inf).min(axis=1)
    lowest = np.where(in_task, _lowest_corner(geometry, safe), np.inf).min(axis=1)
    on_bottom = lowest + geometry.hole_depth <= band
    wedged = contact & ~(slide > slide_max) & ~on_bottom

    end_state = np.ascontiguousarray(safe[rows, end])
    in_hole = np.empty(n_traj, dtype=np.bool_)
    inserted_batch(geometry.as_array(), end_state, in_hole)
    outcome = np.where(in_hole & ~diverged, np.where(wedged, 1, 0), 2)
    depth = np.where(contact, depth_at[rows, first], depth_below_c(geometry, end_state))
    depth[diverged] = np.nan
    contact &= ~diverged
    return DropOutcomes(outcome.astype(np.int64), depth, contact, diverged)


def _plain(values: np.ndarray) -> list[float | None]:
    return [float(v) if np.isfinite(v) else None for v in values]


def outcome_metrics(
    geometry: PegGeometry,
    x_pred: np.ndarray,
    x_true: np.ndarray,
    task_end: np.ndarray,
    settle_samples: int,
    slide_max: float,
    band: float | None = None,
) -> dict[str, Any]:
    """Outcomes and depths of every member's predictions against the truth (JSON-plain).

    Parameters
    ----------
    geometry : PegGeometry
    x_pred : ndarray, shape (n_members, n_traj, n_steps, 6)
        Each member's (training seed's) predicted drops; (n_traj, n_steps, 6) is one
        member.
    x_true : ndarray, shape (n_traj, n_steps, 6)
    task_end, settle_samples, slide_max, band
        As :func:`classify`, the same for truth and predictions.

    Returns
    -------
    dict
        ``classes``; ``true`` and ``predicted`` labels per drop, ``predicted`` the
        majority vote over members (a tie goes to the class listed first in
        ``classes``); ``confusion`` (true x voted, counts); ``accuracy`` of the vote;
        ``accuracy_members`` (one per member), ``accuracy_low``/``accuracy_high`` (their
        min/max); ``base_rate`` and ``majority_class`` (the most common true outcome);
        ``band_m`` (the band, m); ``n_members``. Depths (see :class:`DropOutcomes`):
        ``true_depth`` and ``predicted_depth`` (member 0's), m, ``None`` if diverged;
        ``depth_mae_mm``, the mean over members of the mean over *every* drop of
        ``|predicted - true|``, each error capped at ``depth_cap_m`` (the hole depth),
        which a diverged prediction scores; ``n_depth_pairs`` (drops in that mean: all);
        ``n_contact_mismatch`` (member-drop pairs where exactly one of truth and
        prediction has a band two-point contact in the outcome window); ``n_diverged``
        (member-drop pairs with a non-finite state up to ``task_end``).
    """
    x_true = np.asarray(x_true, dtype=np.float64)
    x_pred = np.asarray(x_pred, dtype=np.float64)
    if x_pred.ndim == x_true.ndim:
        x_pred = x_pred[None]
    if x_pred.ndim != 4 or x_pred.shape[1:] != x_true.shape:
        raise ValueError(
            f"x_pred has shape {x_pred.shape}; it needs (n_members, *{x_true.shape}): one "
            "set of predicted drops per member, on the grid of x_true"
        )
    n_members, n_traj = x_pred.shape[:2]
    band = default_band(geometry) if band is None else float(band)
    cap = float(geometry.hole_depth)
    end = np.asarray(task_end, dtype=np.int64)
    truth = classify(geometry, x_true, end, settle_samples, slide_max, band)
    pred = classify(
        geometry,
        x_pred.reshape(n_members * n_traj, *x_true.shape[1:]),
        np.tile(end, n_members),
        settle_samples,
        slide_max,
        band,
    )
    outcome = pred.outcome.reshape(n_members, n_traj)
    depth = pred.depth.reshape(n_members, n_traj)
    contact = pred.contact.reshape(n_members, n_traj)
    votes = np.stack([np.sum(outcome == k, axis=0) for k in range(len(OUTCOMES))], axis=1)
    voted = votes.argmax(axis=1)  # argmax takes the first of tied classes
    confusion = [
        [int(np.sum((truth.outcome == a) & (voted == b))) for b in range(len(OUTCOMES))]
        for a in range(len(OUTCOMES))
    ]
    counts = np.bincount(truth.outcome, minlength=len(OUTCOMES))
    acc = np.mean(outcome == truth.outcome[None], axis=1)
    with np.errstate(invalid="ignore"):
        err = np.minimum(np.abs(depth - truth.depth[None]), cap)
    err = np.where(np.isfinite(err), err, cap)
    return {
        "classes": list(OUTCOMES),
        "true": [OUTCOMES[i] for i in truth.outcome],
        "predicted": [OUTCOMES[i] for i in voted],
        "confusion": confusion,
        "accuracy": float(np.mean(voted == truth.outcome)),
        "accuracy_members": [float(a) for a in acc],
        "accuracy_low": float(acc.min()),
        "accuracy_high": float(acc.max()),
        "base_rate": float(counts.max() / max(counts.sum(), 1)),
        "majority_class": OUTCOMES[int(counts.argmax())],
        "band_m": band,
        "n_members": int(n_members),
        "true_depth": _plain(truth.depth),
        "predicted_depth": _plain(depth[0]),
        "depth_mae_mm": float(np.mean(err) * 1e3) if err.size else None,
        "depth_cap_m": cap,
        "n_depth_pairs": int(n_traj),
        "n_contact_mismatch": int(np.sum(contact != truth.contact[None])),
        "n_diverged": int(pred.diverged.sum()),
    }
