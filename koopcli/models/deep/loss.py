"""The multi-step loss of eq. (4), its "nothing moves" scale, and the rollout error."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from koopcli.models.deep.net import DeepKoopmanNet


@dataclass(frozen=True)
class LossWeights:
    """The weights of eq. (4)."""

    gamma_y: float
    gamma_g: float
    gamma_rbf: float
    gamma_d: float


def multistep_loss(
    net: DeepKoopmanNet,
    x: torch.Tensor,
    rbf: torch.Tensor | None,
    k: int,
    w: LossWeights,
    persistence: bool = False,
    u: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Eq. (4) on windows ``x`` (B, k+1, n_state) of raw states (``rbf``: (B, k+1, n_rbf)).

    ``zhat_t = K zhat_{t-1} + B u_{t-1}`` (``u`` (B, k, n_input), the inputs of the window's
    steps, for a net with inputs; else ``zhat_t = K^t z_0``) with
    ``z_0 = [x_0/std, 1, g(x_0), RBF(x_0)]``; the targets at ``t >= 1`` are ``x_t/std``,
    ``1``, ``g(x_t)`` with the current encoder (gradients flow through it) and the fixed
    ``RBF(x_t)``. Returns the total and the unweighted
    decayed sums ``sum_t gamma_d^(t-1) MSE_t`` of each block (``y``; ``g``, which holds
    the constant with the learned observables; ``rbf``).
    ``persistence=True`` scores ``zhat_t = z_0`` instead (the problem's natural scale).
    """
    n, ng = net.n_state, net.n_observables + 1
    s = x / net.std
    g = torch.cat([torch.ones_like(x[..., :1]), net.encode(x)], dim=-1)
    parts = [s, g] if rbf is None else [s, g, rbf]
    target = torch.cat(parts, dim=-1)  # (B, k+1, n_lift)
    z = target[:, 0]
    preds = []
    for t in range(k):
        if not persistence:
            z = net.K(z) if u is None else net.K(z) + net.B(u[:, t])
        preds.append(z)
    err2 = (torch.stack(preds, dim=1) - target[:, 1:]) ** 2  # (B, k, n_lift)
    decay = w.gamma_d ** torch.arange(k, dtype=err2.dtype, device=err2.device)
    terms = {
        "y": (err2[..., :n].mean(dim=(0, 2)) * decay).sum(),
        "g": (err2[..., n : n + ng].mean(dim=(0, 2)) * decay).sum(),
    }
    total = w.gamma_y * terms["y"] + w.gamma_g * terms["g"]
    if net.n_rbf:
        terms["rbf"] = (err2[..., n + ng :].mean(dim=(0, 2)) * decay).sum()
        total = total + w.gamma_rbf * terms["rbf"]
    return total, terms


def persistence_loss(
    net: DeepKoopmanNet, x: torch.Tensor, rbf: torch.Tensor | None, k: int, w: LossWeights
) -> float:
    """Eq. (4) of the "nothing moves" prediction ``zhat_t = z_0``."""
    with torch.no_grad():
        loss, _ = multistep_loss(net, x, rbf, k, w, persistence=True)
    return max(float(loss), 1e-12)


def rollout_sq_error(
    net: DeepKoopmanNet, x: torch.Tensor, lengths: torch.Tensor, u: torch.Tensor | None = None
) -> tuple[torch.Tensor, int]:
    """Sum over the rolled-out samples of the state-mean squared error in units of the
    training std, and the sample count: rollouts of trajectories ``x`` (n, n_steps,
    n_state) from their first states over their task windows (``lengths`` (n,)), under
    their inputs ``u`` (n, n_steps - 1, n_input) for a net with inputs."""
    n = net.n_state
    err = torch.zeros((), dtype=x.dtype, device=x.device)
    if not len(lengths):
        return err, 0
    # longest first, so the trajectories still inside their windows are a prefix of the
    # batch: each step multiplies only those (the task windows end at 35-90% of a drop)
    order = torch.argsort(lengths.cpu(), descending=True, stable=True)
    live = np.asarray(lengths.cpu())[order.numpy()]
    order = order.to(x.device)
    x = x[order]
    u = u[order] if u is not None else None
    z = net.lift_scaled(x[:, 0])
    s = x / net.std
    count = 0
    for t in range(1, int(live[0])):
        m = int(np.count_nonzero(live > t))
        z = net.K(z[:m]) if u is None else net.K(z[:m]) + net.B(u[:m, t - 1])
        err = err + ((z[:, :n] - s[:m, t]) ** 2).mean(dim=-1).sum()
        count += m
    return err, count


def nrmse_value(err: float, count: int) -> float:
    """``sqrt(err / count)``, infinite when not finite (a diverged rollout)."""
    value = math.sqrt(err / max(count, 1)) if math.isfinite(err) else math.inf
    return value if math.isfinite(value) else math.inf


def rollout_nrmse(
    net: DeepKoopmanNet, x: torch.Tensor, lengths: torch.Tensor, u: torch.Tensor | None = None
) -> float:
    """RMSE of the rollouts of :func:`rollout_sq_error`, in units of the training std."""
    err, count = rollout_sq_error(net, x, lengths, u)
    value = float(torch.sqrt(err / max(count, 1)))
    return value if math.isfinite(value) else math.inf
