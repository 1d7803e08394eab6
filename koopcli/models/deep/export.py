"""Export of a trained net to float64 numpy arrays: the fitted :class:`LinearKoopman`.

The exported model evaluates without torch; ``K`` (with ``B`` when the data carry inputs:
EDMDc) is optionally refitted by least squares on the exported lift, then the spectrum of
``K`` clipped, then mapped to state units.
"""

from __future__ import annotations

import numpy as np
from torch import nn

from koopcli.models.base import LinearKoopman, state_output_map
from koopcli.models.deep.config import DeepKoopmanConfig
from koopcli.models.deep.net import DeepKoopmanNet
from koopcli.models.linear_fit import TrainingData, accumulate_gram, solve_koopman
from koopcli.models.spectral import (
    clip_spectral_radius,
    scaled_to_state_units,
    spectral_radius,
    state_units_to_scaled,
)
from koopcli.observables import state_lift
from koopcli.observables.encoder import EncoderLift
from koopcli.observables.rbf import RbfLift
from koopcli.observables.scaling import StateScaling


def numpy_encoder(net: DeepKoopmanNet, activation: str, scaling: StateScaling) -> EncoderLift:
    """Float64 numpy copy of the encoder of ``net``."""
    linears = [m for m in net.encoder if isinstance(m, nn.Linear)]
    return EncoderLift(
        weights=tuple(m.weight.detach().double().cpu().numpy() for m in linears),
        biases=tuple(m.bias.detach().double().cpu().numpy() for m in linears),
        activation=activation,
        scaling=scaling,
    )


def export_model(
    net: DeepKoopmanNet,
    train: TrainingData,
    scaling: StateScaling,
    rbf: RbfLift | None,
    cfg: DeepKoopmanConfig,
) -> tuple[LinearKoopman, dict[str, float]]:
    """Float64 arrays of the trained ``net`` (K optionally refitted, then clipped).

    ``train`` (in memory or read chunk by chunk) gives the refit's pairs. A net with inputs
    exports ``B`` (n_lift, n_input) in state units: refitted with ``K`` (EDMDc), or the
    learned ``T B_s`` (``T = diag(std, 1, ..)``); the spectral bound acts on ``K`` only.
    """
    encoder = numpy_encoder(net, cfg.activation, scaling)
    lift = state_lift(train.n_state, encoder, *([rbf] if rbf is not None else []))
    K_s = net.K.weight.detach().double().cpu().numpy()
    n = K_s.shape[0]
    B = None
    if net.n_input:
        t = np.ones(n)
        t[: scaling.std.size] = scaling.std
        B = net.B.weight.detach().double().cpu().numpy() * t[:, None]
    info = {"spectral_radius_trained": spectral_radius(K_s)}
    if cfg.refit:
        G, A, _ = accumulate_gram(lift, train)
        M = solve_koopman(G, A, cfg.refit_ridge)
        K_s = state_units_to_scaled(M[:, :n], scaling.std)
        if net.n_input:
            B = M[:, n:]
        info["spectral_radius_refit"] = spectral_radius(K_s)
    if cfg.spectral_radius_max is not None:
        K_s = clip_spectral_radius(K_s, cfg.spectral_radius_max)
    K = scaled_to_state_units(K_s, scaling.std)
    info["spectral_radius"] = spectral_radius(K)
    C = state_output_map(train.n_state, K.shape[0])
    return LinearKoopman(K, C, lift, B), info
