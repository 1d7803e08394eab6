"""Where a deep fit's training windows come from: memory, or a store read chunk by chunk.

:func:`split_data` cuts the training set into its train and validation trajectories and
returns :class:`DataParts`: the state scaling of the train part, window sources for the
epoch loop (:class:`MemoryWindows` on tensors of the whole part, :class:`ChunkedWindows`
reading only the trajectories a draw touches), the train part for the export's refit, and
the validation trajectories for the exported model's rollout error. Both routes gather the
same windows from the same ids, so they train the same net bit for bit.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
import torch

from koopcli.models.base import ChunkedTrainingSet, TrainingSet
from koopcli.models.deep.loss import nrmse_value, rollout_nrmse, rollout_sq_error
from koopcli.models.deep.net import DeepKoopmanNet
from koopcli.models.deep.windows import WindowSampler
from koopcli.models.linear_fit import TrainingData
from koopcli.observables.rbf import RbfLift
from koopcli.observables.scaling import StateScaling

Trajectories = tuple[np.ndarray, np.ndarray | None, np.ndarray]
"""States (n, n_steps, n_state), inputs (n, n_steps - 1, n_input) or ``None``, lengths (n,)."""


class Batch(NamedTuple):
    """Windows of one update: states (B, k+1, n_state), RBF targets (B, k+1, n_rbf) or
    ``None``, inputs (B, k, n_input) or ``None``; on the device in training precision."""

    x: torch.Tensor
    rbf: torch.Tensor | None
    u: torch.Tensor | None


@dataclass(frozen=True)
class Layout:
    """How a part's windows become tensors: horizon, RBF set, precision and device."""

    k: int
    rbf: RbfLift | None
    dtype: torch.dtype
    device: torch.device

    def tensor(self, a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(a, dtype=self.dtype, device=self.device)


class WindowSource(ABC):
    """The windows of one part (train or validation) of the training trajectories."""

    sampler: WindowSampler

    @abstractmethod
    def batches(self, ids: torch.Tensor, size: int) -> Iterator[Batch]:
        """The windows ``ids`` in consecutive batches of ``size`` (the last may be short)."""

    @abstractmethod
    def rollout_error(self, net: DeepKoopmanNet) -> float:
        """Rollout NRMSE of ``net`` over every trajectory of the part (``rollout_nrmse``)."""


class MemoryWindows(WindowSource):
    """A part held on the device as whole tensors (the RBF targets of every sample too)."""

    def __init__(self, part: TrainingSet, layout: Layout) -> None:
        self.layout = layout
        self.sampler = WindowSampler(part.length, layout.k)
        self.x = layout.tensor(part.x)
        # The RBF targets are data: computed once in float64, never part of the graph.
        self.r = layout.tensor(layout.rbf.transform(part.x)) if layout.rbf is not None else None
        self.u = layout.tensor(part.u) if part.u is not None else None
        self.length = torch.as_tensor(part.length, device=layout.device)

    def batches(self, ids: torch.Tensor, size: int) -> Iterator[Batch]:
        s, k = self.sampler, self.layout.k
        for b in ids.split(size):
            yield Batch(
                s.gather(self.x, b),
                s.gather(self.r, b) if self.r is not None else None,
                s.gather(self.u, b, steps=k) if self.u is not None else None,
            )

    def rollout_error(self, net: DeepKoopmanNet) -> float:
        return rollout_nrmse(net, self.x, self.length, self.u)


class ChunkedWindows(WindowSource):
    """A part read through ``part.rows`` a group of at most ``group_rows`` trajectories at
    a time: a draw holds its windows (float64) and one group, never the whole part."""

    def __init__(self, part: ChunkedTrainingSet, layout: Layout, group_rows: int) -> None:
        self.part, self.layout = part, layout
        self.group_rows = max(1, int(group_rows))
        self.sampler = WindowSampler(part.length, layout.k)

    def windows(self, ids: torch.Tensor) -> tuple[np.ndarray, np.ndarray | None]:
        """States (len(ids), k+1, n_state) and inputs (len(ids), k, n_input) of ``ids``."""
        k, part = self.layout.k, self.part
        traj_t, start_t = self.sampler.locate(ids)
        traj, start = traj_t.numpy(), start_t.numpy()
        x = np.empty((traj.size, k + 1, part.n_state))
        u = np.empty((traj.size, k, part.n_input)) if part.n_input else None
        order = np.argsort(traj, kind="stable")
        sorted_traj = traj[order]
        need = np.unique(sorted_traj)
        steps = np.arange(k + 1)
        for lo in range(0, need.size, self.group_rows):
            group = need[lo : lo + self.group_rows]
            xr, ur = part.rows(group)
            # the windows of this group are a run of the ids sorted by trajectory
            sel = order[np.searchsorted(sorted_traj, group[0], side="left")
                        : np.searchsorted(sorted_traj, group[-1], side="right")]
            row = np.searchsorted(group, traj[sel])[:, None]
            at = start[sel][:, None] + steps
            x[sel] = xr[row, at]
            if u is not None:
                u[sel] = ur[row, at[:, :k]]
        return x, u

    def batches(self, ids: torch.Tensor, size: int) -> Iterator[Batch]:
        x, u = self.windows(ids)
        lay = self.layout
        for lo in range(0, x.shape[0], size):
            xb = x[lo : lo + size]
            yield Batch(
                lay.tensor(xb),
                lay.tensor(lay.rbf.transform(xb)) if lay.rbf is not None else None,
                lay.tensor(u[lo : lo + size]) if u is not None else None,
            )

    def rollout_error(self, net: DeepKoopmanNet) -> float:
        lay = self.layout
        total, count = 0.0, 0
        for x, u, length in row_groups(self.part, self.group_rows):
            args = (lay.tensor(x), torch.as_tensor(length, device=lay.device),
                    lay.tensor(u) if u is not None else None)
            if x.shape[0] == self.part.length.size:  # one group: exactly the in-memory value
                return rollout_nrmse(net, *args)
            err, n = rollout_sq_error(net, *args)
            total, count = total + float(err), count + n
        return nrmse_value(total, count)


def row_groups(part: ChunkedTrainingSet, group_rows: int) -> Iterator[Trajectories]:
    """Every trajectory of ``part`` with its inputs and length, ``group_rows`` at a time."""
    n = part.length.size
    for lo in range(0, n, group_rows):
        idx = np.arange(lo, min(lo + group_rows, n))
        x, u = part.rows(idx)
        yield np.asarray(x, dtype=np.float64), u, part.length[idx]


# -- the split ------------------------------------------------------------------------------
Part = Literal["train", "val"]


class DataParts(ABC):
    """The train and validation parts of a deep fit's data: ``train`` is what the export's
    refit reads, ``scaling`` the state scaling of its samples, ``n_steps`` the samples per
    trajectory on the model step."""

    train: TrainingData
    scaling: StateScaling
    n_steps: int

    @abstractmethod
    def windows(self, which: Part, layout: Layout) -> WindowSource:
        """The window source of the ``train`` or ``val`` part."""

    @abstractmethod
    def val_trajectories(self) -> Iterable[Trajectories]:
        """The validation trajectories, in groups (one group in memory)."""

    @abstractmethod
    def train_subset(self, n: int) -> TrainingSet:
        """At most ``n`` training trajectories, evenly spread (the monitor's refit set)."""


@dataclass
class MemoryParts(DataParts):
    """Both parts held in memory."""

    train: TrainingSet
    val: TrainingSet
    scaling: StateScaling
    n_steps: int

    def windows(self, which: Part, layout: Layout) -> WindowSource:
        return MemoryWindows(self.train if which == "train" else self.val, layout)

    def val_trajectories(self) -> Iterable[Trajectories]:
        return [(self.val.x, self.val.u, self.val.length)]

    def train_subset(self, n: int) -> TrainingSet:
        idx = spread_indices(self.train.length.size, n)
        u = None if self.train.u is None else self.train.u[idx]
        return TrainingSet(self.train.x[idx], self.train.length[idx], u=u)


@dataclass
class ChunkedParts(DataParts):
    """Both parts read through ``read_rows``, ``group_rows`` trajectories at a time."""

    train: ChunkedTrainingSet
    val: ChunkedTrainingSet
    scaling: StateScaling
    n_steps: int
    group_rows: int

    def windows(self, which: Part, layout: Layout) -> WindowSource:
        return ChunkedWindows(self.train if which == "train" else self.val, layout,
                              self.group_rows)

    def val_trajectories(self) -> Iterable[Trajectories]:
        return row_groups(self.val, self.group_rows)

    def train_subset(self, n: int) -> TrainingSet:
        # read once, group by group, and held (memory of n trajectories), not a pass over
        # the blocks every epoch
        idx = spread_indices(self.train.length.size, n)
        assert self.train.read_rows is not None
        reads = [self.train.read_rows(idx[lo : lo + self.group_rows])
                 for lo in range(0, idx.size, self.group_rows)]
        x = np.concatenate([np.asarray(r[0], dtype=np.float64) for r in reads])
        u = (None if reads[0][1] is None
             else np.concatenate([np.asarray(r[1], dtype=np.float64) for r in reads]))
        return TrainingSet(x, self.train.length[idx], u=u)


def spread_indices(n_total: int, n: int) -> np.ndarray:
    """``min(n, n_total)`` sorted, unique indices of ``range(n_total)``, evenly spread."""
    if n >= n_total:
        return np.arange(n_total)
    return np.unique(np.linspace(0, n_total - 1, n).round().astype(np.int64))


def split_data(
    data: TrainingData, train_idx: np.ndarray, val_idx: np.ndarray, group_samples: int
) -> DataParts:
    """Cut ``data`` into its train / validation trajectories (sorted indices).

    A :class:`ChunkedTrainingSet` stays on disk: its parts are views read through
    ``read_rows``, in groups of about ``group_samples`` samples (at least one trajectory),
    and the scaling is accumulated over its blocks in the order ``StateScaling.fit`` sums.
    """
    if isinstance(data, ChunkedTrainingSet):
        if data.read_rows is None:
            raise ValueError("training from zarr needs a training set that reads single "
                             "trajectories (read_rows)")
        train, val = part_view(data, train_idx), part_view(data, val_idx)
        n_steps = int(data.length.max())  # a first guess for the temporaries of the scaling
        scaling, n_steps = chunked_scaling(train, max(1, group_samples // n_steps))
        rows = max(1, group_samples // max(n_steps, 1))
        return ChunkedParts(train, val, scaling, n_steps, rows)
    x_all = np.asarray(data.x, dtype=np.float64)
    if x_all.ndim != 3:
        raise ValueError(f"trajectories must be (n_traj, n_steps, n_state), got {x_all.shape}")
    u_all = None if data.u is None else np.asarray(data.u, dtype=np.float64)

    def part(idx: np.ndarray) -> TrainingSet:
        return TrainingSet(x_all[idx], data.length[idx], u=None if u_all is None else u_all[idx])

    train = part(train_idx)
    return MemoryParts(train, part(val_idx), StateScaling.fit(train.samples()), x_all.shape[1])


def _kept_blocks(blocks: Iterable[np.ndarray], keep: np.ndarray) -> Iterator[np.ndarray]:
    """The rows of consecutive ``blocks`` marked in ``keep`` (n_traj,) bool."""
    lo = 0
    for block in blocks:
        sel = keep[lo : lo + block.shape[0]]
        lo += block.shape[0]
        if sel.any():
            yield block[sel]


def part_view(data: ChunkedTrainingSet, idx: np.ndarray) -> ChunkedTrainingSet:
    """The trajectories ``idx`` (sorted, unique) of ``data``, still read chunk by chunk."""
    idx = np.asarray(idx, dtype=np.int64)
    keep = np.zeros(data.length.size, dtype=bool)
    keep[idx] = True
    source_blocks, source_inputs, read = data.blocks, data.input_blocks, data.read_rows
    assert read is not None

    def read_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        return read(idx[np.asarray(rows, dtype=np.int64)])

    return ChunkedTrainingSet(
        blocks=lambda: _kept_blocks(source_blocks(), keep),
        length=data.length[idx],
        n_state=data.n_state,
        input_blocks=None if source_inputs is None
        else (lambda: _kept_blocks(source_inputs(), keep)),
        n_input=data.n_input,
        read_rows=read_rows,
    )


def _samples(data: ChunkedTrainingSet, max_rows: int) -> Iterator[tuple[int, np.ndarray]]:
    """Per run of at most ``max_rows`` trajectories of a block: the samples per trajectory
    and the samples inside the task windows (n, n_state), in trajectory order."""
    i = 0
    for block in data.blocks():
        for lo in range(0, block.shape[0], max_rows):
            rows = np.asarray(block[lo : lo + max_rows], dtype=np.float64)
            n = data.length[i : i + rows.shape[0]]
            i += rows.shape[0]
            mask = np.arange(rows.shape[1])[None, :] < n[:, None]
            yield int(rows.shape[1]), rows[mask]


def _running_sum(total: np.ndarray | None, rows: np.ndarray) -> np.ndarray:
    # numpy reduces axis 0 of a C-ordered (n, d >= 2) array row after row, so carrying the
    # total as the first row repeats StateScaling.fit's sum bit for bit (for d = 1 numpy
    # sums pairwise and the result agrees to rounding only)
    if total is None:
        return rows.sum(axis=0)
    return np.concatenate([total[None], rows]).sum(axis=0)


def chunked_scaling(data: ChunkedTrainingSet, max_rows: int = 1024
                    ) -> tuple[StateScaling, int]:
    """``StateScaling.fit`` of every task-window sample of ``data``, in two passes over its
    blocks (mean, then squared deviations, as ``np.std``) taken ``max_rows`` trajectories
    at a time, and the samples per trajectory."""
    total, count, n_steps = None, 0, 0
    for steps, rows in _samples(data, max_rows):
        n_steps = steps
        if rows.shape[0]:
            total, count = _running_sum(total, rows), count + rows.shape[0]
    if total is None:
        raise ValueError("the training windows hold no samples")
    mean = total / count
    sq = None
    for _, rows in _samples(data, max_rows):
        if rows.shape[0]:
            dev = rows - mean
            sq = _running_sum(sq, dev * dev)
    std = np.sqrt(sq / count)
    return StateScaling(mean=mean, std=np.where(std > 0, std, 1.0)), n_steps
