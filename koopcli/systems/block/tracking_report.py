"""What the block tracking task's report section draws, from its typed metrics
(:class:`~koopcli.systems.block.tracking_schema.TrackingResults`): the set-up, x(t) of every
controller on a few tasks, the table per target subset, and where each controller fails
(Koopman MPC against the ceiling, NMPC with the same cost on the exact model)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from koopcli.control.section import Figure as FigureItem
from koopcli.control.section import Item, Paragraph, SolveTimes, Table
from koopcli.systems.block.tracking_schema import TrackingResults, TrackingTaskRecord

SUBSETS = ("all", "inside", "outside")


def _mm(value: float | None) -> str:
    return "n/a" if value is None else f"{value * 1e3:.1f}"


def _interval_mm(iv: Any) -> str:
    return f"{_mm(iv.mean)} [{_mm(iv.low)}, {_mm(iv.high)}]"


def _ms(value: float | None) -> str:
    return "n/a" if value is None else f"{value * 1e3:.3g}"


def show_tasks(tasks: list[TrackingTaskRecord], n_each: int = 2) -> list[int]:
    """Up to ``n_each`` tasks inside the band and ``n_each`` outside, in task order."""
    inside = [i for i, t in enumerate(tasks) if t.inside][:n_each]
    outside = [i for i, t in enumerate(tasks) if not t.inside][:n_each]
    return inside + outside


def trajectories_figure(runs: Mapping[str, Mapping[str, np.ndarray]], labels: dict[str, str],
                        colours: dict[str, str], show: list[int], band: float, tol: float
                        ) -> Figure:
    """x(t) of each controller against the target, one panel per task."""
    fig, axes = plt.subplots(1, len(show), figsize=(3.6 * len(show), 3.4), squeeze=False,
                             sharey=True)
    for ax, i in zip(axes[0], show, strict=True):
        target = None
        for name, arr in runs.items():
            ax.plot(arr["t"], arr["states"][i, :, 0], color=colours[name], lw=1.3,
                    label=labels[name])
            target = float(arr["targets"][i])
        assert target is not None
        ax.axhline(target, color="k", ls="--", lw=1, label="target")
        ax.axhspan(target - tol, target + tol, color="k", alpha=0.08, lw=0)
        for s in (-band, band):
            ax.axhline(s, color="tab:red", ls=":", lw=0.8)
        where = "inside" if abs(target) <= band else "outside"
        ax.set_title(f"r = {target:+.2f} m ({where} band)", fontsize=9)
        ax.set_xlabel("t (s)")
        ax.grid(True, alpha=0.3)
    axes[0, 0].set_ylabel("x (m)")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def _against_ceiling(name: str, ceiling: str, m: TrackingResults,
                     describe: Callable[[int], str], failed: Callable[[str], set[int]]
                     ) -> list[str]:
    """Koopman MPC ``name`` against NMPC with the same cost on the exact model."""
    out: list[str] = []
    ctrl = m.controllers
    label = ctrl[name].label
    k, n = failed(name), failed(ceiling)
    if k - n:
        out.append(
            f"{label} fails where NMPC on the true model succeeds on "
            f"{len(k - n)} task(s) ({'; '.join(describe(i) for i in sorted(k - n))}): "
            "there the lifted linear model is the cause.")
    if k & n:
        both = "; ".join(describe(i) for i in sorted(k & n))
        out.append(
            f"{label} and NMPC both fail {len(k & n)} task(s) ({both}): "
            "with the exact model failing too, the input bound and the horizon, not the "
            "Koopman model, limit these; neither MPC detects it.")
    if n - k:
        out.append(f"{label} succeeds where NMPC fails on {len(n - k)} task(s) "
                   "(NMPC's local solver stops early or its R on u leaves an offset).")
    bad_steps = sum(t.steps_not_solved for t in ctrl[name].per_task)
    if bad_steps:
        out.append(f"OSQP did not report 'solved' on {bad_steps} steps of {label}.")
    koop = ctrl[name]
    fin_in = koop.subsets["inside"].final_error.mean
    fin_out = koop.subsets["outside"].final_error.mean
    ref_out = ctrl[ceiling].subsets["outside"].final_error.mean
    if fin_in is not None and fin_out is not None and ref_out is not None:
        worst = max(range(len(m.tasks)), key=lambda i: koop.per_task[i].final_error or 0.0)
        cause = (
            "NMPC on the exact model, with the same cost, ends about as far off, so the "
            "cost sets most of it (holding x = r takes u = k r against the spring, and "
            "the weight on u^2 trades position for force), not the lifted model"
            if fin_out <= 1.5 * ref_out else
            "NMPC on the exact model with the same cost ends closer, so the lifted "
            "model's steady-state gain (a constant B for an input that enters the "
            "observables state-dependently) is the cause"
        )
        out.append(
            f"{label} holds with a steady offset (no integral action or disturbance "
            f"estimate): mean final error {_mm(fin_in)} mm inside the band and "
            f"{_mm(fin_out)} mm outside it (NMPC {_mm(ref_out)} mm outside), worst "
            f"{_mm(koop.per_task[worst].final_error)} mm at {describe(worst)}; "
            f"{cause}.")
    return out


def failure_sentences(m: TrackingResults) -> list[str]:
    """Where each controller fails, from the per-task numbers; Koopman MPC against the
    ceiling (same cost, exact model) separates model errors from task or horizon limits."""
    tasks, ctrl = m.tasks, m.controllers
    tol_mm = m.params["success_tol"] * 1e3

    def describe(i: int) -> str:
        t = tasks[i]
        return (f"r = {t.target:+.2f} m from ({t.start[0]:+.2f} m, "
                f"{t.start[1]:+.2f} m/s), {'inside' if t.inside else 'outside'}")

    def failed(name: str) -> set[int]:
        return {i for i, t in enumerate(ctrl[name].per_task) if not t.success}

    out = []
    for name in m.order:
        block = ctrl[name]
        bad = sorted(failed(name))
        sub = block.subsets
        if not bad:
            out.append(f"{block.label} reaches every target within {tol_mm:g} mm.")
            continue
        cells = "; ".join(
            f"{describe(i)}: ends {_mm(block.per_task[i].final_error)} mm off" for i in bad)
        out.append(
            f"{block.label} fails {len(bad)} of {len(tasks)} tasks "
            f"({sub['inside'].n_tasks - sub['inside'].success.n} inside the band, "
            f"{sub['outside'].n_tasks - sub['outside'].success.n} outside): {cells}.")
    ceiling = m.ceiling()
    if ceiling is not None:
        for name in m.names("model"):
            out += _against_ceiling(name, ceiling, m, describe, failed)
    n = len(tasks)
    s = ctrl[m.order[0]].subsets["all"].success
    out.append(
        f"Only {n} held-out tasks: a success rate of {s.n}/{n} has the Wilson interval "
        f"[{s.low:.0%}, {s.high:.0%}], so success rates that differ by less than that "
        f"are not separated here; the tracking RMS is dominated by the transit at the input "
        f"bound and separates controllers less than the final error does.")
    return out


def section(m: TrackingResults, runs: Mapping[str, Mapping[str, np.ndarray]],
            times: Mapping[str, Mapping[str, Any]]) -> list[Item]:
    """The block's tracking results: text, x(t) traces, the table, solve times, failures."""
    p, labels, entry = m.params, m.labels(), m.entry
    plans = "; ".join(
        f"{model} (lifted size {info.n_lift}): {_mm(info.open_loop.rms_x_to_horizon_m)}"
        f" mm RMS over the horizon, {_mm(info.open_loop.rms_x_at_horizon_m)} mm at it"
        for model, info in m.models.items())
    items: list[Item] = [Paragraph(
        f"Move the block to a target position and hold it, in closed loop on the true "
        f"simulator, from {len(m.tasks)} held-out start states: "
        f"{sum(t.inside for t in m.tasks)} targets inside the sticking band |r| <= "
        f"F_brk/k = {m.band:.3g} m, the rest outside; {p['run_duration']} s runs at dt = "
        f"{m.dt:g} s, |u| <= {m.u_max:.3g} N. One Koopman MPC per model that the train "
        f"stage fitted on this entry's recorded random force (EDMDc, or the deep models' "
        f"learned B), horizon {p['horizon']} ({p['horizon'] * m.dt:g} s), condensed QP "
        f"in OSQP, warm-started; NMPC: the same cost on the true ODE (RK4, L-BFGS-B); PID: "
        f"gains kp {m.pid.kp:g}, ki {m.pid.ki:g}, kd {m.pid.kd:g} from a "
        f"grid tuned on {p['pid_n_tasks']} other tasks. Open-loop position error of each "
        f"model under the recorded inputs of the {m.n_val_runs} validation runs: {plans}.")]
    show = show_tasks(m.tasks)
    items.append(FigureItem(
        trajectories_figure(runs, labels, m.colours(), show, m.band, p["success_tol"]),
        f"{entry}: closed-loop position against the target (dashed, grey: the success "
        f"tolerance) for each controller; red dotted: the sticking band."))
    conf = f"{m.confidence:.0%}"
    rows = []
    for subset in SUBSETS:
        for name in m.order:
            s = m.controllers[name].subsets[subset]
            succ = s.success
            t = times.get(name, {})
            settle = s.settle_time_median
            rows.append([
                labels[name], subset, s.n_tasks, _interval_mm(s.rms_error),
                _interval_mm(s.final_error),
                ("not settled" if settle is None else f"{settle:.2f}")
                + f" ({s.n_settled}/{s.n_tasks})",
                s.violations,
                f"{succ.rate:.0%} [{succ.low:.0%}, {succ.high:.0%}]",
                _ms(t.get("median_s")), _ms(t.get("p95_s")),
            ])
    items.append(Paragraph(
        f"Per controller and task subset: mean RMS position error over the run and mean final "
        f"error with their {conf} t intervals over tasks, median settle time (last entry into "
        f"+-{p['settle_band'] * 1e3:g} mm; in brackets the tasks that settle), input-bound "
        f"violations, success rate (final error <= {p['success_tol'] * 1e3:g} mm) with its "
        f"{conf} Wilson interval, and the wall time per control step."))
    items.append(Table(["controller", "targets", "tasks", "RMS error (mm)", "final error (mm)",
                        "settle (s, median)", "violations", "success", "solve median (ms)",
                        "solve p95 (ms)"], rows))
    items.append(SolveTimes(f"{entry}: distribution of the wall time per control step (lift, "
                            "QP update and solve for Koopman MPC), on the machine that ran "
                            "koop control."))
    items += [Paragraph(s) for s in failure_sentences(m)]
    return items
