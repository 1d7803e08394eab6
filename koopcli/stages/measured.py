"""Prediction from measured states, as an MPC uses a model (pure helpers of ``evaluate``).

From-rest evaluation starts every rollout at a drop's first state. Here the state is
measured at a start index ``s`` inside the drop, lifted, and predicted ``h`` steps ahead
(with the recorded inputs ``u[s : s + h]`` for a model with ``B``).

Starts. For drop ``i`` with evaluation end ``end_i`` (model steps, the from-rest window) and
horizons ``h_min <= ... <= h_max``: the candidates are ``0..end_i - h_max`` when
``end_i >= h_max``, else ``0..max(end_i - h_min, 0)``; ``starts_per_drop`` of them are drawn
uniformly without replacement, or every candidate once when there are fewer (so a slot can
be unused). A horizon ``h`` is scored from start ``s`` only where ``s + h <= last_i``, the
drop's last stored sample inside its task window; the counts are reported.

Rollouts. All (drop, start) queries form one batch per model member; each query runs as far
as its longest scored horizon (for most, ``h_max``).

Scores. Per (drop, start) and horizon the pose nRMSE over steps 1..h (pose states divided by
the training standard deviation, as from rest), and each pose state's RMS error over the same
steps in its display unit (:func:`score_pose_error`); per drop the mean over its scored
starts.
The drop is the unit of the statistics (drops are independent, starts of one drop are not);
a drop with no scored start at ``h`` is not covered there (``NaN``, left out, counted apart
from a diverged one).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from koopcli.models.base import FittedModel

ROLLOUT_CHUNK = 512
"""Starts rolled out at once: bounds the lifted states held (chunk x steps x n_lift)."""


def horizon_key(h: int) -> str:
    return f"h{h}"


def draw_starts(end: np.ndarray, horizons: Sequence[int], per_drop: int,
                rng: np.random.Generator) -> np.ndarray:
    """Start indices (n_drops, per_drop) int64, ``-1`` in unused slots, sorted per drop.

    ``end`` (n_drops,) the drops' evaluation ends in model steps; see the module docstring
    for the rule. Drops are drawn in order from ``rng``, so the result is fixed by its seed.
    """
    end = np.asarray(end, dtype=np.int64)
    h_min, h_max = int(min(horizons)), int(max(horizons))
    starts = np.full((end.shape[0], per_drop), -1, dtype=np.int64)
    for i, e in enumerate(end):
        if e < 0:
            continue  # no window at all
        high = e - h_max if e >= h_max else max(e - h_min, 0)
        n_cand = int(high) + 1
        if n_cand >= per_drop:
            chosen = np.sort(rng.choice(n_cand, size=per_drop, replace=False))
        else:
            chosen = np.arange(n_cand)
        starts[i, : chosen.size] = chosen
    return starts


@dataclass(frozen=True)
class MeasuredBatch:
    """Every used (drop, start) pair as one batch of queries, in row-major (drop, slot)
    order.

    ``starts`` (n_drops, n_slots) as :func:`draw_starts` gives; ``drop``/``slot`` (n_q,) the
    pair of each query; ``x0`` (n_q, n_state) the measured states; ``truth`` (n_q,
    n_steps + 1, n_state) the states after them (``NaN`` past the stored samples); ``u``
    (n_q, n_steps, n_input) the recorded inputs (zeros past the record, never scored) or
    ``None``; ``scored[h]`` (n_drops, n_slots) where horizon ``h`` is scored. ``n_steps`` is
    ``h_max``, or the longest task window if shorter (a longer horizon scores nowhere).
    """

    horizons: tuple[int, ...]
    starts: np.ndarray
    drop: np.ndarray
    slot: np.ndarray
    x0: np.ndarray
    truth: np.ndarray
    u: np.ndarray | None
    scored: dict[int, np.ndarray]

    @property
    def keys(self) -> list[str]:
        return [horizon_key(h) for h in self.horizons]

    @property
    def n_steps(self) -> int:
        """Steps each rollout runs."""
        return int(self.truth.shape[1]) - 1

    @property
    def n_pairs(self) -> int:
        return int(self.drop.size)

    def n_scored(self, h: int) -> int:
        """(drop, start) pairs scored at horizon ``h``."""
        return int(self.scored[h].sum())

    def covered(self, h: int) -> np.ndarray:
        """(n_drops,) bool: drops with at least one start scored at ``h``."""
        return self.scored[h].any(axis=1)

    def reach(self) -> np.ndarray:
        """(n_q,) steps each query is rolled out: its longest scored horizon (0: none)."""
        out = np.zeros(self.n_pairs, dtype=np.int64)
        for h in self.horizons:
            out = np.where(self.scored[h][self.drop, self.slot], h, out)
        return out


def prepare(x: np.ndarray, u: np.ndarray | None, end: np.ndarray, last: np.ndarray,
            horizons: Sequence[int], per_drop: int, rng: np.random.Generator
            ) -> MeasuredBatch:
    """Draw the starts and cut the states and inputs after each.

    ``x`` (n_drops, n_samples, n_state) the validation states on the model step, ``u``
    (n_drops, n_samples - 1, n_input) or ``None``; ``end`` (n_drops,) the evaluation ends
    and ``last`` (n_drops,) the last sample inside each task window, both sample indices.
    Rollouts run ``min(h_max, max(last))`` steps: no start can score beyond.
    """
    horizons = tuple(sorted(int(h) for h in horizons))
    starts = draw_starts(end, horizons, per_drop, rng)
    drop, slot = np.nonzero(starts >= 0)
    s = starts[drop, slot]
    last = np.asarray(last, dtype=np.int64)
    n = max(min(max(horizons), int(last.max(initial=0))), 1)
    cols = s[:, None] + np.arange(n + 1)[None, :]
    stored = cols < x.shape[1]
    truth = np.full((s.size, n + 1, x.shape[-1]), np.nan)
    truth[stored] = x[np.broadcast_to(drop[:, None], cols.shape)[stored], cols[stored]]
    x0 = x[drop, s].astype(np.float64)
    u_win = None
    if u is not None:
        ucols = cols[:, :n]
        recorded = ucols < u.shape[1]
        u_win = np.zeros((s.size, n, u.shape[-1]))
        u_win[recorded] = u[np.broadcast_to(drop[:, None], ucols.shape)[recorded],
                            ucols[recorded]]
    scored = {h: (starts >= 0) & (starts + h <= last[:, None]) for h in horizons}
    return MeasuredBatch(horizons, starts, drop, slot, x0, truth, u_win, scored)


def rollouts(members: Sequence[FittedModel], batch: MeasuredBatch,
             chunk: int = ROLLOUT_CHUNK) -> np.ndarray:
    """Every member's prediction from every measured state: (n_members, n_q, n_steps + 1,
    n_state), ``NaN`` past each query's :meth:`MeasuredBatch.reach`.

    Each query runs as far as its longest scored horizon, in one batch per reach (at most
    one per horizon) and chunks of ``chunk`` queries. Rollouts are causal, so a linear
    model's steps are those of one ``h_max`` rollout; ``knn_state`` then picks neighbours
    with that much future, not ``h_max``. ``ValueError`` from a model passes through.
    """
    n_q = batch.n_pairs
    reach = batch.reach()
    out = np.full((len(members), n_q, batch.n_steps + 1, batch.x0.shape[-1]), np.nan)
    for r in np.unique(reach[reach > 0]):
        rows = np.flatnonzero(reach == r)
        for lo in range(0, rows.size, chunk):
            idx = rows[lo : lo + chunk]
            u = None if batch.u is None else batch.u[idx, :r]
            for k, member in enumerate(members):
                out[k, idx, : r + 1] = member.rollout(batch.x0[idx], int(r), u)
    return out


def pair_pose_nrmse(pred: np.ndarray, batch: MeasuredBatch, std: np.ndarray,
                    pose_idx: Sequence[int]) -> dict[int, np.ndarray]:
    """Pose nRMSE over steps 1..h of each query, per horizon: (n_members, n_q).

    ``pred`` (n_members, n_q, n_steps + 1, n_state); ``std`` (n_state,) the normalisation.
    A horizon longer than the rollout is ``NaN`` (it is scored nowhere).
    """
    idx = list(pose_idx)
    with np.errstate(over="ignore", invalid="ignore"):
        scaled = (pred[..., idx] - batch.truth[None][..., idx]) / np.asarray(std)[idx]
        sq = np.mean(scaled * scaled, axis=-1)  # squared pose nerr per step
        cum = np.cumsum(sq[..., 1:], axis=-1)
        return {h: np.sqrt(cum[..., h - 1] / h) if h <= batch.n_steps
                else np.full(cum.shape[:-1], np.nan) for h in batch.horizons}


def per_drop(pair: np.ndarray, batch: MeasuredBatch, h: int) -> np.ndarray:
    """Mean over each drop's starts scored at ``h`` of ``pair`` (n_members, n_q):
    (n_members, n_drops); ``NaN`` for a drop not covered, non-finite for a divergence."""
    n_drops, n_slots = batch.starts.shape
    full = np.full((pair.shape[0], n_drops, n_slots), np.nan)
    full[:, batch.drop, batch.slot] = pair
    mask = batch.scored[h]
    count = mask.sum(axis=1)
    with np.errstate(over="ignore", invalid="ignore"):
        total = np.where(mask[None], full, 0.0).sum(axis=-1)
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def score(pred: np.ndarray, batch: MeasuredBatch, std: np.ndarray,
          pose_idx: Sequence[int]) -> dict[str, np.ndarray]:
    """Per-drop measured-state errors by horizon key: ``{"h10": (n_members, n_drops)}``."""
    pairs = pair_pose_nrmse(pred, batch, std, pose_idx)
    return {horizon_key(h): per_drop(pairs[h], batch, h) for h in batch.horizons}


def pair_pose_rms(pred: np.ndarray, batch: MeasuredBatch, pose_idx: Sequence[int],
                  scale: Sequence[float]) -> dict[int, np.ndarray]:
    """RMS error over steps 1..h of each pose state of each query, in display units, per
    horizon: (n_members, n_q, n_pose).

    ``pred`` (n_members, n_q, n_steps + 1, n_state); ``scale`` (n_pose,) multiplies the SI
    error into the display unit (``ReportedState.scale``). The same steps as
    :func:`pair_pose_nrmse`; a horizon longer than the rollout is ``NaN``.
    """
    idx = list(pose_idx)
    with np.errstate(over="ignore", invalid="ignore"):
        err = (pred[..., idx] - batch.truth[None][..., idx]) * np.asarray(scale, dtype=float)
        cum = np.cumsum((err * err)[:, :, 1:], axis=2)
        return {h: np.sqrt(cum[:, :, h - 1] / h) if h <= batch.n_steps
                else np.full(cum.shape[:2] + cum.shape[3:], np.nan) for h in batch.horizons}


def score_pose_error(pred: np.ndarray, batch: MeasuredBatch, pose_idx: Sequence[int],
                     scale: Sequence[float]) -> dict[str, np.ndarray]:
    """Per-drop RMS error of each pose state in display units by horizon key:
    ``{"h10": (n_members, n_drops, n_pose)}``, per drop the mean over its scored starts (as
    :func:`score`)."""
    pairs = pair_pose_rms(pred, batch, pose_idx, scale)
    return {horizon_key(h): np.stack([per_drop(pairs[h][..., j], batch, h)
                                      for j in range(pairs[h].shape[-1])], axis=-1)
            for h in batch.horizons}
