"""The deep Koopman network in torch: encoder MLP ``g`` and the linear layer ``K``.

Training runs in scaled coordinates ``z_s = [x / std, 1, g((x - mean) / std), RBF(x)]``
(``mean``/``std`` from the training split); ``spectral.scaled_to_state_units`` maps the
learned ``K`` back to state units at export (:mod:`.export`).
"""

from __future__ import annotations

import torch
from torch import nn

from koopcli.observables.rbf import RbfLift
from koopcli.observables.scaling import StateScaling

TORCH_ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "softplus": nn.Softplus,
    "silu": nn.SiLU,
    "linear": nn.Identity,
}


class DeepKoopmanNet(nn.Module):
    """Encoder MLP ``g`` plus the bias-free linear layer ``K`` on ``z_s``.

    ``mean``/``std`` (n_state,) standardise the encoder input; ``rbf`` (optional) is
    the fixed RBF block, evaluated here only by :meth:`lift` (training feeds
    precomputed RBF values, which are constants of the data). With ``n_input > 0`` a
    bias-free linear layer ``B`` (n_input -> n_lift) adds the inputs, in their own units, to
    the scaled step: ``z_s' = K z_s + B u``; without inputs there is no ``B`` at all.
    """

    def __init__(
        self,
        n_state: int,
        n_observables: int,
        hidden_widths: tuple[int, ...],
        activation: str,
        scaling: StateScaling,
        rbf: RbfLift | None = None,
        n_input: int = 0,
    ) -> None:
        super().__init__()
        widths = (n_state, *hidden_widths)
        layers: list[nn.Module] = []
        for w_in, w_out in zip(widths[:-1], widths[1:], strict=True):
            layers += [nn.Linear(w_in, w_out), TORCH_ACTIVATIONS[activation]()]
        layers.append(nn.Linear(widths[-1], n_observables))
        self.encoder = nn.Sequential(*layers)
        self.n_state = n_state
        self.n_observables = n_observables
        self.n_rbf = rbf.n_rbf if rbf is not None else 0
        # the state, the constant 1, the learned observables, the fixed RBFs
        self.n_lift = n_state + 1 + n_observables + self.n_rbf
        self.K = nn.Linear(self.n_lift, self.n_lift, bias=False)
        with torch.no_grad():
            # K = I: the rollout starts as "nothing moves", a bounded, well-scaled start.
            self.K.weight.copy_(torch.eye(self.n_lift))
        self.n_input = n_input
        if n_input > 0:
            # made after K, so the encoder and K draw the same initial values as without
            # inputs; B = 0 starts from "the inputs do nothing"
            self.B = nn.Linear(n_input, self.n_lift, bias=False)
            with torch.no_grad():
                self.B.weight.zero_()
        self.register_buffer("mean", torch.as_tensor(scaling.mean, dtype=torch.float64))
        self.register_buffer("std", torch.as_tensor(scaling.std, dtype=torch.float64))
        if rbf is not None:
            self.register_buffer(
                "rbf_centers_scaled",
                torch.as_tensor(rbf.scaling.apply(rbf.centers), dtype=torch.float64),
            )
            self.register_buffer("rbf_mean", torch.as_tensor(rbf.scaling.mean, dtype=torch.float64))
            self.register_buffer("rbf_std", torch.as_tensor(rbf.scaling.std, dtype=torch.float64))
            self.rbf_eps = float(rbf.eps)

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """Learned observables of raw states ``x`` (..., n_state)."""
        return self.encoder((x - self.mean) / self.std)

    def rbf_values(self, x: torch.Tensor) -> torch.Tensor:
        """The fixed RBFs of raw states ``x`` (same formula as ``RbfFeatures``)."""
        s = (x - self.rbf_mean) / self.rbf_std
        c = self.rbf_centers_scaled
        d2 = (s * s).sum(-1, keepdim=True) - 2.0 * s @ c.T + (c * c).sum(-1)
        return torch.exp(-torch.clamp(d2, min=0.0) / self.rbf_eps)

    def lift_scaled(self, x: torch.Tensor, rbf: torch.Tensor | None = None) -> torch.Tensor:
        """``z_s = [x/std, 1, g, RBF]``; ``rbf`` given (precomputed) or evaluated here."""
        parts = [x / self.std, torch.ones_like(x[..., :1]), self.encode(x)]
        if self.n_rbf:
            parts.append(self.rbf_values(x) if rbf is None else rbf)
        return torch.cat(parts, dim=-1)

    def lift(self, x: torch.Tensor) -> torch.Tensor:
        """Lift in state units ``[x, 1, g, RBF]``, the twin of the exported numpy lift."""
        parts = [x, torch.ones_like(x[..., :1]), self.encode(x)]
        if self.n_rbf:
            parts.append(self.rbf_values(x))
        return torch.cat(parts, dim=-1)
