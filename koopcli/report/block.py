"""Report section of the sliding block: Fig. 9 (friction law), Fig. 5-style centres,
Fig. 10-style predictions and the k-means vs uniform centre comparison."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from koopcli.io.artefacts import build_system
from koopcli.report import figures as figs
from koopcli.report.context import SystemContext
from koopcli.report.document import Document
from koopcli.systems.block import SlidingBlock


def friction_law(block: SlidingBlock) -> Figure:
    """Eq. (6) over velocity, with F_brk, F_c and the thresholds marked (Fig. 9)."""
    cfg = block.config
    v_max = max(abs(cfg.velocity_range[0]), abs(cfg.velocity_range[1]), 0.5)
    v = np.linspace(-v_max, v_max, 2001)
    fig, (ax, zoom) = plt.subplots(1, 2, figsize=(9, 3.6))
    for a in (ax, zoom):
        a.plot(v, block.friction.force(v), color="k")
        a.axhline(cfg.breakaway_force, color="tab:red", ls=":", label="F_brk")
        a.axhline(cfg.coulomb_force, color="tab:blue", ls=":", label="F_c")
        a.set_xlabel("sliding velocity xdot (m/s)")
        a.set_ylabel("friction force f (N)")
        a.grid(True, alpha=0.3)
    v_st = block.friction.stribeck_velocity
    zoom.set_xlim(-6 * v_st, 6 * v_st)
    zoom.set_ylim(-1.3 * cfg.breakaway_force, 1.3 * cfg.breakaway_force)
    zoom.axvline(v_st, color="tab:green", ls="--", label="v_st")
    zoom.axvline(block.friction.coulomb_velocity, color="tab:purple", ls="--", label="v_c")
    zoom.legend(fontsize=8)
    ax.set_title("Stribeck friction, eq. (6)")
    zoom.set_title("near zero velocity")
    fig.tight_layout()
    return fig


def window_words(cfg: dict) -> str:
    """Where a block run's scored window ends: the whole run is the task."""
    return f"the end of the run ({cfg.get('duration', '?')} s)"


def block_section(doc: Document, ctx: SystemContext) -> None:
    block = build_system(ctx.data)
    assert isinstance(block, SlidingBlock)
    doc.figure(friction_law(block), "Block: the friction law of eq. (6) (Fig. 9).")
    stuck = np.abs(ctx.data.train.x[:, -1, 1]) < block.friction.coulomb_velocity
    doc.paragraph(
        f"{ctx.data.train.x.shape[0]} training and {ctx.data.val.x.shape[0]} validation "
        f"trajectories of {ctx.data.attrs['params']['duration']} s at dt = "
        f"{ctx.data.attrs['dt']} s; {stuck.mean():.0%} of the training runs end stuck "
        f"(|xdot| < v_c = {block.friction.coulomb_velocity:.3g} m/s)."
    )
    if ctx.rbf:
        samples = ctx.data.train.x.reshape(-1, 2)
        centres = {k: v.members[0].centers for k, v in ctx.rbf.items()}
        doc.figure(
            figs.samples_and_centres(
                samples,
                centres,
                (0, 1),
                ("x (m)", "xdot (m/s)"),
                "Block: training samples and RBF centres",
            ),
            "Block: training states (red) with each model's RBF centres (first replicate; "
            "Fig. 5 style).",
        )
    if not ctx.results:
        return
    show = ctx.example_indices()
    koopman = [r for r in ctx.results if r.metrics.role == "koopman"]
    doc.figure(
        figs.predictions(
            ctx.t,
            ctx.strided_truth()[show],
            {r.name: r.x_pred[show] for r in koopman},
            ("x (m)", "xdot (m/s)"),
            "Block: linear Koopman predictions from the first state",
        ),
        "Block: true (black) vs predicted (dashed) validation trajectories (Fig. 10).",
    )
