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


def error_vs_horizon(
    series: Mapping[str, tuple[Sequence[float], Sequence[float | None], Sequence[float | None],
                               Sequence[float | None]]],
    dt_model: float,
    confidence: float,
    title: str,
) -> Figure:
    """Mean error against the prediction horizon with its confidence band, one line per
    model (yardsticks dashed).

    ``series[model]`` is ``(steps, mean, low, high)``, one value per horizon (steps of the
    model); ``None`` (a horizon no drop covers, or every drop diverged) leaves a gap.
    """
    fig, ax = plt.subplots(figsize=(7, 4.2))

    def arr(values: Sequence[float | None]) -> np.ndarray:
        return np.array([np.nan if v is None else v for v in values], dtype=np.float64)

    for model, (steps, mean, low, high) in series.items():
        t = np.asarray(steps, dtype=np.float64) * dt_model * 1e3
        ax.plot(t, arr(mean), color=colour(model), ls=linestyle(model), marker="o", ms=3,
                lw=1.3, label=model)
        ax.fill_between(t, arr(low), arr(high), color=colour(model), alpha=0.15, lw=0)
    ax.set_yscale("log")
    ax.set_xlabel("prediction horizon (ms)")
    ax.set_ylabel("pose normalised RMS error (-)")
    ax.set_title(f"{title}: mean over drops, {confidence:.0%} band")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return fig


PAIR_STATUS = ("separated", "removed_by_holm", "not_separated", "equal")
"""How a pair is drawn in :func:`pairwise_matrix`: separated after Holm's correction,
separated only before it, not separated, or equal within numerical tolerance (``=``)."""

_PAIR_STYLE = {
    # (colour when the row model is better, when it is worse, hatch)
    "separated": ("#2166ac", "#b2182b", ""),
    "removed_by_holm": ("#d1e5f0", "#fddbc7", "///"),
    "not_separated": ("#f2f2f2", "#f2f2f2", ""),
    "equal": ("#ffffff", "#ffffff", ""),
}


def pair_status(separated: bool, separated_unadjusted: bool, equal: bool = False) -> str:
    """One of :data:`PAIR_STATUS`."""
    if equal:
        return "equal"
    if separated:
        return "separated"
    return "removed_by_holm" if separated_unadjusted else "not_separated"


def pair_cell_style(mean: float, status: str) -> tuple[str, str]:
    """Face colour and hatch of a cell: blue where the row model has the lower error, red
    where it has the higher one, strong when separated after Holm, pale and hatched when
    Holm's correction removed the separation, grey when not separated."""
    better, worse, hatch = _PAIR_STYLE[status]
    return (better if mean < 0 else worse), hatch


ANNOTATE_MAX = 14
"""Largest number of models whose pairwise matrix carries the mean in each cell."""


def pairwise_matrix(
    panels: Mapping[str, tuple[Sequence[str], np.ndarray, Sequence[Sequence[str]]]],
    title: str,
) -> Figure:
    """One matrix per panel: cell (i, j) shows the mean of (error of row model i - error of
    column model j) over drops, coloured by its sign and its verdict (:func:`pair_cell_style`).

    ``panels[label] = (models, mean, status)``: ``mean`` (n, n) antisymmetric, NaN where a
    pair is missing, ``status[i][j]`` one of :data:`PAIR_STATUS` (the diagonal is blank).
    """
    from matplotlib.patches import Patch, Rectangle

    n_max = max((len(m) for m, _, _ in panels.values()), default=1)
    # numbers in the cells while they stay legible and cheap to draw; beyond, the folded
    # table under the figure holds them (a 23-model panel has 506 cells)
    annotate = n_max <= ANNOTATE_MAX
    size = 0.42 * n_max + 1.6
    fig, axes = plt.subplots(1, max(1, len(panels)), figsize=(size * len(panels), size + 0.7),
                             squeeze=False)
    for ax, (label, (models, mean, status)) in zip(axes[0], panels.items(), strict=False):
        n = len(models)
        for i in range(n):
            for j in range(n):
                if i == j or not np.isfinite(mean[i, j]):
                    face, hatch = "white", ""
                else:
                    face, hatch = pair_cell_style(float(mean[i, j]), status[i][j])
                ax.add_patch(Rectangle((j, i), 1, 1, facecolor=face, hatch=hatch,
                                       edgecolor="0.75", lw=0.5, gid=f"{models[i]}|{models[j]}"))
                if i != j and status[i][j] == "equal":
                    ax.text(j + 0.5, i + 0.5, "=", ha="center", va="center", fontsize=7)
                elif annotate and i != j and np.isfinite(mean[i, j]):
                    strong = status[i][j] == "separated"
                    ax.text(j + 0.5, i + 0.5, f"{mean[i, j]:.2g}", ha="center", va="center",
                            fontsize=6, color="white" if strong else "black")
        ax.set_xlim(0, n)
        ax.set_ylim(n, 0)
        ax.set_xticks(np.arange(n) + 0.5, models, rotation=90, fontsize=7)
        ax.set_yticks(np.arange(n) + 0.5, models, fontsize=7)
        ax.set_aspect("equal")
        ax.set_title(label, fontsize=9)
    handles = [
        Patch(facecolor=_PAIR_STYLE["separated"][0], label="row lower, separated after Holm"),
        Patch(facecolor=_PAIR_STYLE["separated"][1], label="row higher, separated after Holm"),
        Patch(facecolor=_PAIR_STYLE["removed_by_holm"][0], hatch="///",
              label="separated before Holm only"),
        Patch(facecolor=_PAIR_STYLE["not_separated"][0], label="not separated"),
        Patch(facecolor=_PAIR_STYLE["equal"][0], edgecolor="0.75",
              label="= equal within numerical tolerance"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=7, frameon=False)
    fig.suptitle(f"{title}: mean of (row - column) error over drops", fontsize=10)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    return fig


def learning_curves(
    curves: Mapping[str, Mapping[int, tuple[np.ndarray, np.ndarray]]],
    best: Mapping[str, Mapping[int, int | None]],
    title: str,
    ylabels: Mapping[str, str] | None = None,
) -> Figure:
    """Validation loss per epoch, one panel per model and one line per member, a marker at
    each member's best epoch (the state kept).

    ``curves[model][member] = (epoch, val_loss)``; ``best[model][member]`` the best epoch
    (None: not recorded); ``ylabels[model]`` what the curve is (default "validation loss").
    """
    n = max(1, len(curves))
    cols = min(n, 3)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    for ax, (model, members) in zip(axes.flat, curves.items(), strict=False):
        styles = ("-", "--", ":", "-.")
        for k, (member, (epoch, loss)) in enumerate(sorted(members.items())):
            ax.plot(epoch, loss, color=colour(model), ls=styles[k % len(styles)], lw=1.2,
                    label=f"member {member}")
            at = best.get(model, {}).get(member)
            if at is not None and np.any(epoch == at):
                ax.plot([at], loss[epoch == at][:1], marker="*", ms=10, color="k",
                        ls="none", label="best epoch" if k == 0 else None)
        if np.all(np.concatenate([c[1] for c in members.values()]) > 0):
            ax.set_yscale("log")
        ax.set_xlabel("epoch (iteration for a multi-step refinement)")
        ax.set_ylabel((ylabels or {}).get(model, "validation loss"), fontsize=8)
        ax.set_title(model, fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig
