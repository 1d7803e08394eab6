"""Figures shared by every system: error curves, predictions, spectra, RBF placement.

Each function takes plain arrays and returns a matplotlib ``Figure`` (Agg backend).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402


def colour(model: str) -> str:
    """The model's colour from the registry (``ModelSpec.colour``)."""
    from koopcli.models import MODELS

    spec = MODELS.get(model)
    return spec.colour if spec is not None else "tab:green"


def linestyle(model: str) -> str:
    """Yardsticks dashed, Koopman models solid."""
    from koopcli.models import MODELS

    spec = MODELS.get(model)
    return "--" if spec is not None and spec.role == "yardstick" else "-"


def pose_error_curves(
    curves: Mapping[str, Mapping[str, np.ndarray]],
    panels: Sequence[tuple[str, str]],
    dt_model: float,
    confidence: float,
    title: str,
) -> Figure:
    """Fig. 7: mean error per prediction step with its confidence band, one panel per
    ``(column prefix, y label)`` in ``panels``, one line per model.

    ``curves[model]`` holds the per-step CSV columns (``<prefix>_mean``, ``_low``, ``_high``).
    """
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.8), squeeze=False)
    for ax, (prefix, label) in zip(axes[0], panels, strict=True):
        for model, c in curves.items():
            if f"{prefix}_mean" not in c:
                continue
            t = c["step"] * dt_model * 1e3
            ax.plot(t, c[f"{prefix}_mean"], color=colour(model), ls=linestyle(model), lw=1.3,
                    label=model)
            ax.fill_between(t, c[f"{prefix}_low"], c[f"{prefix}_high"], color=colour(model),
                            alpha=0.18, lw=0)
        ax.set_yscale("log")
        ax.set_xlabel("prediction time (ms)")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{title}: mean over drops, {confidence:.0%} band")
    fig.tight_layout()
    return fig


def error_vs_step(
    curves: Mapping[str, Mapping[str, np.ndarray]],
    dt_model: float,
    confidence: float,
    title: str,
) -> Figure:
    """Mean normalised error vs prediction time with CI bands, one line per model.

    ``curves[model]`` holds ``mean``, ``low``, ``high`` arrays of shape (n_steps + 1,).
    """
    fig, ax = plt.subplots(figsize=(7, 4))
    for model, c in curves.items():
        t = np.arange(c["mean"].size) * dt_model
        ax.plot(t, c["mean"], color=colour(model), label=model)
        ax.fill_between(t, c["low"], c["high"], color=colour(model), alpha=0.25, lw=0)
    ax.set_yscale("log")
    ax.set_xlabel("prediction time (s)")
    ax.set_ylabel("normalised RMS error (-)")
    ax.set_title(f"{title}: mean error, {confidence:.0%} CI band")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return fig


def predictions(
    t: np.ndarray,
    true: np.ndarray,
    predicted: Mapping[str, np.ndarray],
    state_labels: Sequence[str],
    title: str,
) -> Figure:
    """True vs predicted states over time for a few trajectories.

    ``true`` (n_show, n_steps, n_state); ``predicted[model]`` of the same shape.
    """
    n_show, _, n_state = true.shape
    fig, axes = plt.subplots(
        n_state, n_show, figsize=(3.2 * n_show, 2.2 * n_state), squeeze=False, sharex=True
    )
    for j in range(n_state):
        for i in range(n_show):
            ax = axes[j, i]
            ax.plot(t, true[i, :, j], color="k", lw=2, label="true")
            for model, x in predicted.items():
                ax.plot(t, x[i, :, j], color=colour(model), lw=1.2, ls="--", label=model)
            finite = true[i, :, j]
            span = np.ptp(finite) or 1.0
            ax.set_ylim(finite.min() - 0.5 * span, finite.max() + 0.5 * span)
            if i == 0:
                ax.set_ylabel(state_labels[j])
            if j == n_state - 1:
                ax.set_xlabel("time (s)")
            if j == 0:
                ax.set_title(f"validation run {i}")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def eigenvalues(spectra: Mapping[str, np.ndarray], title: str) -> Figure:
    """Eigenvalues of each model's K against the unit circle."""
    n = max(1, len(spectra))
    fig, axes = plt.subplots(1, n, figsize=(3.4 * n, 3.4), squeeze=False)
    theta = np.linspace(0, 2 * np.pi, 400)
    for ax, (model, eig) in zip(axes[0], spectra.items(), strict=False):
        ax.plot(np.cos(theta), np.sin(theta), color="k", lw=0.8)
        ax.scatter(eig.real, eig.imag, s=8, color=colour(model))
        radius = np.abs(eig).max() if eig.size else 0
        ax.set_title(f"{model}: radius {radius:.4f}", fontsize=9)
        ax.set_aspect("equal")
        lim = max(1.1, radius * 1.05)
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_xlabel("Re")
        ax.set_ylabel("Im")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


MAX_SCATTER = 50_000
"""Most training samples one scatter plot draws."""


def samples_and_centres(
    samples: np.ndarray,
    centre_sets: Mapping[str, np.ndarray],
    axes_idx: tuple[int, int],
    axis_labels: tuple[str, str],
    title: str,
) -> Figure:
    """Training samples (2-D projection) with RBF centre sets drawn over them (Fig. 5).

    At most ``MAX_SCATTER`` samples are drawn, evenly strided (the peg has millions; the
    picture is the same and the report renders in seconds)."""
    i, j = axes_idx
    samples = samples[:: max(1, samples.shape[0] // MAX_SCATTER)]
    fig, ax = plt.subplots(figsize=(6, 4.5))
    ax.scatter(samples[:, i], samples[:, j], s=1, color="tab:red", alpha=0.25, label="training")
    markers = ("x", "+", ".", "^", "s")
    for k, (name, c) in enumerate(centre_sets.items()):
        ax.scatter(c[:, i], c[:, j], marker=markers[k % len(markers)], color=colour(name), s=30,
                   label=f"{name} centres")
    ax.set_xlabel(axis_labels[0])
    ax.set_ylabel(axis_labels[1])
    ax.set_title(title)
    ax.legend(fontsize=8, markerscale=1.5, loc="upper right")
    fig.tight_layout()
    return fig


def training_history(histories: Mapping[str, Mapping[str, np.ndarray]], title: str) -> Figure:
    """Per-epoch training and validation loss of the deep models."""
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for model, h in histories.items():
        epoch = h.get("epoch", np.arange(len(next(iter(h.values())))))
        if "train_loss" in h:
            ax.plot(epoch, h["train_loss"], color=colour(model), label=f"{model} train")
        if "val_loss" in h:
            ax.plot(epoch, h["val_loss"], color=colour(model), ls="--", label=f"{model} val")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("multi-step loss, eq. (4)")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def phase_bars(phases: Mapping[str, Mapping[str, float | None]], title: str) -> Figure:
    """Grouped bars: error per phase (x) per model (colour). ``phases[model][phase]``."""
    models = list(phases)
    names = sorted({p for v in phases.values() for p in v})
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    width = 0.8 / max(1, len(models))
    for k, model in enumerate(models):
        values = [phases[model].get(p) for p in names]
        heights = [np.nan if v is None else v for v in values]
        ax.bar(np.arange(len(names)) + k * width, heights, width, color=colour(model), label=model)
    ax.set_xticks(np.arange(len(names)) + 0.4 - width / 2, names)
    ax.set_ylabel("normalised RMS error (-)")
    ax.set_yscale("log")
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
