"""Random smooth excitation for identifying the block with an input (EDMDc data)."""

from __future__ import annotations

import numpy as np


def random_excitation(
    n_traj: int,
    n_intervals: int,
    dt: float,
    u_max: float,
    rng: np.random.Generator,
    hold_range: tuple[float, float] = (0.05, 0.5),
    p_zero: float = 0.2,
) -> np.ndarray:
    """Piecewise-constant forces, N, shape (n_traj, n_intervals).

    Each trajectory is a run of levels drawn uniformly in ``[-u_max, u_max]`` (a level is 0
    with probability ``p_zero``, so the data also show the free block stopping and
    sticking), each held for a time drawn uniformly in ``hold_range`` s and rounded to whole
    intervals of ``dt`` s (at least one). Every draw comes from ``rng``.
    """
    if u_max < 0 or not 0 < hold_range[0] <= hold_range[1] or not 0 <= p_zero <= 1:
        raise ValueError(
            f"need u_max >= 0, 0 < hold_range[0] <= hold_range[1], 0 <= p_zero <= 1; got "
            f"u_max={u_max}, hold_range={hold_range}, p_zero={p_zero}"
        )
    out = np.empty((n_traj, n_intervals))
    for i in range(n_traj):
        j = 0
        while j < n_intervals:
            hold = max(1, int(round(rng.uniform(*hold_range) / dt)))
            level = 0.0 if rng.random() < p_zero else rng.uniform(-u_max, u_max)
            out[i, j : j + hold] = level
            j += hold
    return out
