"""Training windows: runs of ``k+1`` consecutive samples inside each task window."""

from __future__ import annotations

import numpy as np
import torch


class WindowSampler:
    """All windows of ``k+1`` consecutive samples inside each trajectory's task window.

    ``lengths`` (n_traj,) are the samples of each trajectory in the window; a trajectory
    shorter than ``k+1`` contributes no window. Memory is of ``n_traj``, not of the window
    count: a window id is located by a search in the cumulative start counts.
    """

    def __init__(self, lengths: np.ndarray, k: int) -> None:
        starts = np.maximum(np.asarray(lengths, dtype=np.int64) - k, 0)
        self.k = k
        self.offsets = torch.arange(k + 1)
        # flat window id -> (trajectory, start) through the cumulative start counts
        self._cum = torch.as_tensor(
            np.concatenate([[0], np.cumsum(starts)]).astype(np.int64), dtype=torch.long
        )

    @property
    def n_windows(self) -> int:
        return int(self._cum[-1])

    def draw(self, n: int, gen: torch.Generator) -> torch.Tensor:
        """``n`` flat window ids drawn uniformly with replacement."""
        return torch.randint(self.n_windows, (n,), generator=gen)

    def spread(self, n: int) -> torch.Tensor:
        """At most ``n`` window ids evenly spread over all windows (deterministic)."""
        if n >= self.n_windows:
            return torch.arange(self.n_windows)
        return torch.linspace(0, self.n_windows - 1, n).round().long()

    def locate(self, ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Trajectory and first sample of each window ``ids`` (len(ids),), both long."""
        # the last trajectory whose first window id is <= id (those without windows repeat
        # their neighbour's count, so the search skips them)
        traj = torch.searchsorted(self._cum, ids, right=True) - 1
        return traj, ids - self._cum[traj]

    def gather(self, data: torch.Tensor, ids: torch.Tensor, steps: int | None = None
               ) -> torch.Tensor:
        """Windows (len(ids), steps, ...) of ``data`` (n_traj, n_steps, ...); ``steps``
        defaults to ``k+1`` (``k`` for the inputs of each window)."""
        traj, start = self.locate(ids)
        offsets = self.offsets if steps is None else self.offsets[:steps]
        dev = data.device
        return data[traj.to(dev)[:, None], (start[:, None] + offsets).to(dev)]
