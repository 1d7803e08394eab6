"""Helpers for the deep-model tests (torch)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from koopcli.models.base import ChunkedTrainingSet, LinearKoopman, TrainingSet
from koopcli.models.deep.net import DeepKoopmanNet
from koopcli.models.spectral import state_units_to_scaled
from koopcli.observables import Concat
from koopcli.observables.encoder import EncoderLift
from koopcli.observables.rbf import RbfLift


def net_from_model(model: LinearKoopman) -> DeepKoopmanNet:
    """A float64 torch twin of a fitted deep model (for checks that both lifts agree)."""
    assert isinstance(model.lift, Concat)
    enc = next(p for p in model.lift.parts if isinstance(p, EncoderLift))
    rbf = next((p for p in model.lift.parts if isinstance(p, RbfLift)), None)
    net = DeepKoopmanNet(
        enc.n_in, enc.n_out, enc.hidden_widths, enc.activation, enc.scaling, rbf
    ).double()
    linears = [m for m in net.encoder if isinstance(m, nn.Linear)]
    with torch.no_grad():
        for lin, w, b in zip(linears, enc.weights, enc.biases, strict=True):
            lin.weight.copy_(torch.as_tensor(w))
            lin.bias.copy_(torch.as_tensor(b))
        net.K.weight.copy_(torch.as_tensor(state_units_to_scaled(model.K, enc.scaling.std)))
    return net


def friction_block(n_traj: int, n_steps: int, seed: int, dt: float = 0.02) -> np.ndarray:
    """RK4 of x'' = -k x - F tanh(v / 0.05) (a block on a spring with smooth friction)."""
    k, force = 10.0, 2.0

    def rhs(s):
        return np.stack([s[:, 1], -k * s[:, 0] - force * np.tanh(s[:, 1] / 0.05)], axis=1)

    rng = np.random.default_rng(seed)
    s = rng.uniform(-2.0, 2.0, size=(n_traj, 2))
    out = np.empty((n_traj, n_steps, 2))
    out[:, 0] = s
    h = dt / 4  # four RK4 substeps per sample
    for t in range(1, n_steps):
        for _ in range(4):
            k1 = rhs(s)
            k2 = rhs(s + 0.5 * h * k1)
            k3 = rhs(s + 0.5 * h * k2)
            k4 = rhs(s + h * k3)
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out[:, t] = s
    return out


@dataclass
class ReadLog:
    """What a :func:`chunked` training set was asked for: the size of every
    ``read_rows`` request and the number of passes over the blocks."""

    requests: list[int] = field(default_factory=list)
    passes: int = 0


def chunked(data: TrainingSet, block_rows: int = 8) -> tuple[ChunkedTrainingSet, ReadLog]:
    """A :class:`ChunkedTrainingSet` over the arrays of ``data`` (as the zarr store would
    give them, ``block_rows`` trajectories per block) and the log of what it read."""
    x, u, log = data.x, data.u, ReadLog()

    def blocks(a: np.ndarray, count: bool) -> Iterator[np.ndarray]:
        if count:
            log.passes += 1
        for lo in range(0, a.shape[0], block_rows):
            yield a[lo : lo + block_rows].copy()

    def read_rows(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        idx = np.asarray(idx)
        assert np.all(np.diff(idx) > 0), "read_rows wants sorted unique indices"
        log.requests.append(int(idx.size))
        return x[idx].copy(), None if u is None else u[idx].copy()

    return ChunkedTrainingSet(
        blocks=lambda: blocks(x, True),
        length=data.length,
        n_state=data.n_state,
        input_blocks=None if u is None else (lambda: blocks(u, False)),
        n_input=data.n_input,
        read_rows=read_rows,
    ), log
