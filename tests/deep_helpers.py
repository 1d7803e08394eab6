"""Helpers for the deep-model tests (torch)."""

from __future__ import annotations

import torch
from torch import nn

from koopcli.models.base import LinearKoopman
from koopcli.models.deep_net import DeepKoopmanNet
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
