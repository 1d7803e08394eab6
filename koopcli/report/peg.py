"""Report section of the peg on the chamfer: the outline with drops drawn over it,
Fig. 5 (samples and k-means centres), Fig. 6 (an example drop and its predictions),
insertion depths (true distribution, predicted vs true) and the outcome confusion."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from koopcli.metrics_schema import TaskOutcomes
from koopcli.models import MODELS, yardstick
from koopcli.report import figures as figs
from koopcli.report.context import SystemContext
from koopcli.report.document import Document
from koopcli.systems.peg.geometry import PegGeometry, chamfer_outline

MM = 1e3
OUTCOME_REFERENCE = yardstick("lookup_initial")
"""The yardstick whose outcome accuracy is the reference (``knn``): the lookup table of the
nearest training drops, which reads outcomes off real drops."""
MAX_CENTRES_DRAWN = 300
"""RBF sets with more centres than this are left out of the centres figure (they hide the
samples); the caption says which."""


def window_words(cfg: dict) -> str:
    """Where a peg drop's scored window ends, from the entry's params."""
    if cfg.get("settle_after_two_point") is None:
        end = "the drop's end"
    else:
        end = "its first two-point contact"
    if cfg.get("domain_tilt_max_deg") is not None:
        end += " (or where it tilts out of the study's domain)"
    return end


def depth_models(names: list[str]) -> list[str]:
    """Models drawn in the depth scatter: every Koopman model (from the registry's roles)
    and the outcome reference."""
    return [n for n in names if (n in MODELS and MODELS[n].role == "koopman")
            or n == OUTCOME_REFERENCE]


def lower_corners(geometry: PegGeometry, x: np.ndarray) -> np.ndarray:
    """Bottom-left and bottom-right peg corners of states (..., 6): shape (..., 2, 2), m."""
    c, s = np.cos(x[..., 2]), np.sin(x[..., 2])
    out = np.empty((*x.shape[:-1], 2, 2))
    for k, side in enumerate((-0.5, 0.5)):
        bx, by = side * geometry.peg_width, -0.5 * geometry.peg_length
        out[..., k, 0] = x[..., 0] + c * bx - s * by
        out[..., k, 1] = x[..., 1] + s * bx + c * by
    return out


def _draw_outline(ax: plt.Axes, geometry: PegGeometry) -> None:
    for name in ("left", "right", "bottom"):
        line = chamfer_outline(geometry)[name] * MM
        ax.plot(line[:, 0], line[:, 1], color="0.55", lw=2.5, zorder=0)
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")


def _peg_outline(geometry: PegGeometry, state: np.ndarray) -> np.ndarray:
    w, length = 0.5 * geometry.peg_width, 0.5 * geometry.peg_length
    body = np.array([[-w, -length], [w, -length], [w, length], [-w, length], [-w, -length]])
    c, s = np.cos(state[2]), np.sin(state[2])
    rot = np.array([[c, -s], [s, c]])
    return (body @ rot.T + state[:2]) * MM


def drops_over_outline(geometry: PegGeometry, x: np.ndarray, title: str) -> Figure:
    """Lower-corner paths of a few drops (n_show, n_steps, 6) over the chamfer outline."""
    fig, ax = plt.subplots(figsize=(7, 5))
    _draw_outline(ax, geometry)
    colours = plt.cm.viridis(np.linspace(0, 0.9, x.shape[0]))
    for i, col in enumerate(colours):
        corners = lower_corners(geometry, x[i]) * MM
        for k in range(2):
            ax.plot(corners[:, k, 0], corners[:, k, 1], color=col, lw=1)
        for idx in (0, x.shape[1] - 1):
            poly = _peg_outline(geometry, x[i, idx])
            ax.plot(poly[:, 0], poly[:, 1], color=col, lw=0.6, ls="-" if idx else ":")
    ax.set_ylim(-geometry.hole_depth * MM * 0.6, geometry.peg_length * MM * 1.1)
    ax.set_title(title)
    fig.tight_layout()
    return fig


def example_prediction(
    geometry: PegGeometry, t: np.ndarray, true: np.ndarray, predicted: dict[str, np.ndarray]
) -> Figure:
    """Fig. 6: one drop (n_steps, 6) and each model's prediction, in space and in time."""
    fig, (ax, ay) = plt.subplots(1, 2, figsize=(11, 4.5))
    _draw_outline(ax, geometry)
    corner = 0 if true[0, 0] < 0 else 1  # the corner that lands on the chamfer first
    path = lower_corners(geometry, true)[:, corner] * MM
    ax.plot(path[:, 0], path[:, 1], color="k", lw=2, label="true")
    for model, x in predicted.items():
        p = lower_corners(geometry, x)[:, corner] * MM
        ax.plot(p[:, 0], p[:, 1], color=figs.colour(model), ls="--", label=model)
    span = np.ptp(path, axis=0).max() + 4
    centre = path.mean(axis=0)
    ax.set_xlim(centre[0] - span / 2, centre[0] + span / 2)
    ax.set_ylim(centre[1] - span / 2, centre[1] + span / 2)
    ax.set_title("landing corner path")
    ax.legend(fontsize=8)
    ay.plot(t, true[:, 1] * MM, color="k", lw=2, label="true y")
    for model, x in predicted.items():
        ay.plot(t, x[:, 1] * MM, color=figs.colour(model), ls="--", label=model)
    ay.set_xlabel("time (s)")
    ay.set_ylabel("centre-of-mass height y (mm)")
    ay.set_title("height over time")
    ay.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig


def insertion_depths(true_depth: np.ndarray, predicted: dict[str, np.ndarray]) -> Figure:
    """Histogram of the true insertion depth of every drop, and predicted vs true."""
    fig, (ah, asc) = plt.subplots(1, 2, figsize=(10, 4))
    finite = true_depth[np.isfinite(true_depth)] * MM
    if finite.size:
        ah.hist(finite, bins=20, color="tab:gray")
    ah.set_xlabel("insertion depth (mm)")
    ah.set_ylabel("drops")
    ah.set_title(f"true insertion depth of all {true_depth.size} drops (at the band two-point "
                 "contact, else at task end)")
    ah.title.set_fontsize(8)
    lim = [0.0, 1.0]
    for model, depth in predicted.items():
        both = np.isfinite(depth) & np.isfinite(true_depth)
        asc.scatter(true_depth[both] * MM, depth[both] * MM, s=10, color=figs.colour(model),
                    label=f"{model} ({both.sum()})")
        if both.any():
            lim = [
                min(lim[0], (true_depth[both] * MM).min()),
                max(lim[1], (true_depth[both] * MM).max(), (depth[both] * MM).max()),
            ]
    asc.plot(lim, lim, color="k", lw=0.8)
    asc.set_xlabel("true depth (mm)")
    asc.set_ylabel("depth detected in the predicted states (mm)")
    asc.set_title("predicted vs true insertion depth")
    asc.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _depths(values: list[float | None]) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in values], dtype=np.float64)


def peg_section(doc: Document, ctx: SystemContext) -> None:
    geometry = PegGeometry.from_attrs(ctx.data.attrs["system_attrs"])
    cfg = ctx.data.attrs["params"]
    pt = ctx.data.val.per_trajectory
    has_two = np.asarray(pt.get("first_two_point", np.full(ctx.data.val.x.shape[0], -1))) >= 0
    left = int(np.sum(ctx.data.train.per_trajectory.get("left_domain", 0))) + int(
        np.sum(pt.get("left_domain", 0))
    )
    text = (
        f"{ctx.data.train.x.shape[0]} training and {ctx.data.val.x.shape[0]} validation drops "
        f"of at most {cfg['duration']} s sampled at {ctx.data.attrs['dt']} s, initial tilt "
        f"within +-{cfg['tilt_max_deg']} deg. {has_two.mean():.0%} of the validation drops "
        f"reach a two-point contact. "
    )
    if cfg.get("settle_after_two_point") is None:
        text += "Each drop's whole length is its task and is scored (the wide stress case). "
    else:
        text += (
            f"A drop's task window ends {cfg['settle_after_two_point'] * 1e3:g} ms after its "
            "first two-point contact (the outcome is read in that settle) and the error is "
            "scored up to that contact, the paper's regime. "
        )
    if cfg.get("domain_tilt_max_deg") is not None:
        text += (
            f"{left} of all drops tilted past {cfg['domain_tilt_max_deg']} deg, out of the "
            "study's domain: their windows end there (they are counted, not dropped). "
        )
    text += (
        f"A two-point contact needs an insertion depth of at least "
        f"{geometry.min_two_point_depth * MM:.2f} mm."
    )
    doc.paragraph(text)
    show = ctx.example_indices()
    doc.figure(
        drops_over_outline(geometry, ctx.data.val.x[show], "Peg: validation drops"),
        "Peg: lower-corner paths of a few validation drops over the chamfer outline; the peg "
        "is drawn at release (dotted) and at the end (solid).",
    )
    if ctx.rbf:
        samples = ctx.data.train.x[:, ::10].reshape(-1, 6)
        centres = {k: v.members[0].centers for k, v in ctx.rbf.items()
                   if v.members[0].centers.shape[0] <= MAX_CENTRES_DRAWN}
        left_out = sorted(set(ctx.rbf) - set(centres))
        doc.figure(
            figs.samples_and_centres(
                samples, centres, (0, 1), ("x (m)", "y (m)"), "Peg: training samples and centres"
            ),
            "Peg: training states (red, every 10th sample) and each model's RBF centres (first "
            "replicate) in the (x, y) plane; theta is left out of the picture but used in the "
            "clustering (Fig. 5)."
            + (f" Sets of more than {MAX_CENTRES_DRAWN} centres not drawn: "
               f"{', '.join(left_out)}." if left_out else ""),
        )
    if not ctx.results:
        return
    truth = ctx.strided_truth()
    i = int(show[0])
    doc.figure(
        example_prediction(
            geometry,
            ctx.t,
            truth[i],
            {r.name: r.x_pred[i] for r in ctx.results
             if r.name in depth_models([q.name for q in ctx.results])},
        ),
        f"Peg: validation drop {i}, true (black) and each model's linear prediction from the "
        "release state (Fig. 6).",
    )
    outcomes = {r.name: r.metrics.outcomes for r in ctx.results
                if isinstance(r.metrics.outcomes, TaskOutcomes)}
    if not outcomes:
        return
    first = next(iter(outcomes.values()))
    doc.heading("Outcomes and insertion depth", 3)
    doc.figure(
        insertion_depths(
            _depths(first.true_depth),
            {m: _depths(o.predicted_depth) for m, o in outcomes.items()
             if m in depth_models(list(outcomes))},
        ),
        "Peg: insertion depth of every drop (at its band two-point contact in the outcome "
        "window, else at the end of its task), true distribution and as read off each "
        "Koopman model's and the reference's predicted states (first member; same geometry).",
    )
    ref = outcomes.get(OUTCOME_REFERENCE)
    rows = []
    for model, o in outcomes.items():
        c = o.confusion
        members = ("-" if o.accuracy_low is None or o.accuracy_high is None
                   else f"{o.accuracy_low:.2f}-{o.accuracy_high:.2f}")
        rows.append([model, f"{o.accuracy:.2f}", members, f"{o.base_rate:.2f}",
                     "-" if ref is None else f"{o.accuracy - ref.accuracy:+.2f}",
                     *(c[a][b] for a in range(3) for b in range(3)),
                     o.depth_mae_mm, o.n_contact_mismatch, o.n_diverged])
    classes = first.classes
    band = "the classifier's band" if first.band_m is None else f"{first.band_m * MM:.2g} mm"
    n_members = sorted({o.n_members for o in outcomes.values() if o.n_members})
    doc.paragraph(
        f"Outcomes ({', '.join(classes)}) read off every member's predicted states and off "
        f"the true states with the same rule: a band two-point contact is both sides of the "
        f"peg within {band} of the hole boundary. A model's outcome per drop is the majority "
        f"vote over its members ({'/'.join(map(str, n_members)) or '?'} members); accuracy "
        "is the vote's, with the range of the members' own accuracies. The base rate is "
        f"always answering the most common true outcome ({first.majority_class}); "
        + (f"{OUTCOME_REFERENCE}'s accuracy ({ref.accuracy:.2f}) is the reference of a "
           "model that reads outcomes off real training drops, and the column gives each "
           "model's accuracy minus it. " if ref is not None else "")
        + "Depth MAE is the mean over members of the mean over every drop of |predicted - "
        "true depth|, a miss or a diverged prediction counted at the hole depth; contact "
        "mismatches: member-drop pairs where only one of truth and prediction has a band "
        "two-point contact."
    )
    header = ["model", "accuracy (vote)", "members' range", "base rate",
              f"minus {OUTCOME_REFERENCE}"]
    header += [f"true {a[:3]} / pred {b[:3]}" for a in classes for b in classes]
    doc.table([*header, "depth MAE (mm)", "contact mismatches", "diverged"], rows)
