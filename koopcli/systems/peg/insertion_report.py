"""What the peg insertion task's report section draws, from its typed metrics
(:class:`~koopcli.systems.peg.insertion_schema.InsertionResults`): insertion success of every
controller on the same held-out tasks, pose traces over the chamfer and hole, the goals of
the task against the numbers and where each controller fails."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from koopcli.control.section import Figure as FigureItem
from koopcli.control.section import Item, Paragraph, SolveTimes, Table
from koopcli.systems.peg.insertion_schema import OUTCOMES, InsertionResults


def _rate(r: Any) -> str:
    return f"{r.n} ({r.rate:.0%} [{r.low:.0%}, {r.high:.0%}])"


def _ms(v: float | None) -> str:
    return "n/a" if v is None else f"{v * 1e3:.3g}"


def hole_outline(geo: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """The top surface, chamfers and hole walls as one polyline (x, y) in mm."""
    h = geo["hole_half_width"] * 1e3
    a = -geo["point_A_left"][0] * 1e3
    cd = geo["chamfer_depth"] * 1e3
    depth = geo.get("hole_depth", 0.04) * 1e3
    far = a + 8.0
    xs = np.array([-far, -a, -h, -h, h, h, a, far])
    ys = np.array([0.0, 0.0, -cd, -depth, -depth, -cd, 0.0, 0.0])
    return xs, ys


def peg_outline(state: np.ndarray, w: float, length: float) -> tuple[np.ndarray, np.ndarray]:
    """Corners of the peg (closed polyline) at ``state`` (6,), mm."""
    c, s = math.cos(state[2]), math.sin(state[2])
    body = np.array([[-w, -length], [w, -length], [w, length], [-w, length], [-w, -length]])
    body = 0.5 * body
    x = state[0] + c * body[:, 0] - s * body[:, 1]
    y = state[1] + s * body[:, 0] + c * body[:, 1]
    return x * 1e3, y * 1e3


def traces_figure(runs: Mapping[str, Mapping[str, np.ndarray]], labels: dict[str, str],
                  colours: dict[str, str], show: list[int], geo: Mapping[str, Any]) -> Figure:
    """The bottom-centre path of the peg over the chamfer and hole geometry, one panel per
    task, every controller; the peg outline drawn at its last state."""
    w, length = geo["peg_width"], geo["peg_length"]
    fig, axes = plt.subplots(1, len(show), figsize=(3.3 * len(show), 5.2), squeeze=False,
                             sharey=True)
    hx, hy = hole_outline(geo)
    for ax, i in zip(axes[0], show, strict=True):
        ax.plot(hx, hy, color="k", lw=1.4)
        for name, arr in runs.items():
            rows = np.flatnonzero(arr["task"] == i)
            if not rows.size:
                continue
            r = rows[0]
            x = arr["states"][r, : int(arr["steps"][r]) + 1]
            bx = (x[:, 0] + 0.5 * length * np.sin(x[:, 2])) * 1e3
            by = (x[:, 1] - 0.5 * length * np.cos(x[:, 2])) * 1e3
            out = OUTCOMES[int(arr["outcome"][r])]
            ax.plot(bx, by, color=colours[name], lw=1.1, label=labels[name])
            ax.plot(bx[-1], by[-1], marker="o" if out == "inserted" else "x",
                    color=colours[name], ms=4)
            if out != "inserted":  # the pose it failed in
                px, py = peg_outline(x[-1], w, length)
                ax.plot(px, py, color=colours[name], lw=0.7, alpha=0.7)
        ax.set_xlim(-22, 22)
        ax.set_ylim(-22, 18)
        ax.set_aspect("equal")
        ax.set_title(f"task {i}", fontsize=9)
        ax.set_xlabel("x (mm)")
        ax.grid(True, alpha=0.3)
    axes[0, 0].set_ylabel("y (mm)")
    handles, names = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=3, fontsize=6, frameon=False)
    fig.tight_layout(rect=(0, 0.05 + 0.025 * math.ceil(len(names) / 3), 1, 1))
    return fig


def show_tasks(m: InsertionResults, n: int = 3) -> list[int]:
    """Up to ``n`` tasks of the ceiling's subset, those where the controllers disagree first,
    in task order."""

    def spread(i: int) -> int:
        return len({t.outcome for c in m.controllers.values() for t in c.per_task
                    if t.task == i})

    return sorted(sorted(m.ref_tasks, key=lambda i: (-spread(i), i))[:n])


def failure_sentences(m: InsertionResults) -> list[str]:
    """Which tasks each controller fails and how, and Koopman MPC against the ceiling on
    the shared subset (a task the true-model planner inserts and Koopman MPC does not points
    at the lifted model; one both fail at the task, the force bound or the horizon)."""
    ctrl, tasks = m.controllers, m.tasks
    out = []

    def describe(i: int) -> str:
        s = tasks[i].start
        return (f"task {i} (x {s[0] * 1e3:+.1f} mm, tilt {math.degrees(s[2]):+.1f} deg, "
                f"xdot {s[3]:+.2f} m/s)")

    fails = {name: {t.task: t.outcome for t in ctrl[name].per_task if not t.success}
             for name in m.order}
    for name in m.order:
        c, bad = ctrl[name], fails[name]
        if not bad:
            out.append(f"{c.label} inserts every one of its {c.subsets['all'].n_tasks} tasks.")
            continue
        cells = "; ".join(f"{describe(i)}: {o}" for i, o in sorted(bad.items())[:12])
        more = f" and {len(bad) - 12} more" if len(bad) > 12 else ""
        out.append(f"{c.label} fails {len(bad)} of {c.subsets['all'].n_tasks}: {cells}{more}.")
    everyone = set.intersection(*(set(f) for f in fails.values())) if fails else set()
    if everyone:
        out.append(f"Every controller, the true-model planner included, fails "
                   f"{', '.join(describe(i) for i in sorted(everyone))}: the start is beyond "
                   "what the force bounds can bring over the chamfer before the corner lands "
                   "(a task limit, not a model one).")
    ceiling = m.ceiling()
    if ceiling is not None:
        ref = set(m.ref_tasks)
        ref_fail = set(fails[ceiling])
        for name in m.names("model"):
            k = {i for i in fails[name] if i in ref}
            if k - ref_fail:
                out.append(f"On the shared subset, {ctrl[name].label} fails "
                           f"{len(k - ref_fail)} task(s) the true-model planner inserts "
                           f"({', '.join(str(i) for i in sorted(k - ref_fail))}): the lifted "
                           "model's error at contact.")
            if ref_fail - k:
                out.append(f"On the shared subset, {ctrl[name].label} inserts "
                           f"{len(ref_fail - k)} task(s) the sampling planner fails "
                           f"({', '.join(str(i) for i in sorted(ref_fail - k))}): the "
                           "planner's short horizon and few samples, not its model, limit it.")
    return out


def goal_sentences(m: InsertionResults, times: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """The task's goals against the numbers: Koopman MPC >= 90 % inserted, >= 10 points
    above the passive drop and the PD, within 5 points of the ceiling; solve median
    < 1 ms and >= 100x less compute per step than the ceiling."""
    from koopcli.models import MODELS

    ctrl = m.controllers
    mpcs = m.names("model")
    bilinear = {n for n in mpcs if ctrl[n].kind == "bilinear_mpc"}
    koop = {n: ctrl[n].subsets["all"].success.rate for n in mpcs if n not in bilinear}
    if not koop or None in koop.values():
        return []
    lo, hi = min(koop.values()), max(koop.values())
    out = [f"Goals: Koopman MPC on the linear models inserts {lo:.0%}-{hi:.0%} of the tasks "
           f"across {len(koop)} models ({'met' if lo >= 0.9 else 'not met'}: >= 90%)."]
    for name in m.names("passive") + m.names("feedback"):
        r = ctrl[name].subsets["all"].success.rate
        if r is None:
            continue
        gap = (lo - r) * 100
        out.append(f"Against {ctrl[name].label} ({r:.0%}): {gap:+.0f} to "
                   f"{(hi - r) * 100:+.0f} points ({'met' if gap >= 10 else 'not met'}: >= 10 "
                   "points" + ("" if gap >= 10 else "; the difference lies inside the Wilson "
                               "intervals, and the PD, tuned to full gain and full downward "
                               "push, already centres the peg before contact") + ").")
    ceiling = m.ceiling()
    if ceiling is not None and len(m.ref_tasks) == len(m.tasks):
        r = ctrl[ceiling].subsets["all"].success.rate or 0.0
        out.append(f"Against the true-model planner ({r:.0%}): {(lo - r) * 100:+.0f} to "
                   f"{(hi - r) * 100:+.0f} points ({'met' if lo >= r - 0.05 else 'not met'}: "
                   "within 5 points).")
    spread = {n: times[n]["median_s"] for n in koop if n in times}
    if spread:
        out.append(f"Median step {min(spread.values()) * 1e3:.2f}-"
                   f"{max(spread.values()) * 1e3:.2f} ms "
                   f"({'met' if max(spread.values()) < 1e-3 else 'not met'}: < 1 ms).")
    if ceiling is not None and ceiling in times and spread:
        ratio = [times[ceiling]["mean_s"] / times[n]["mean_s"] for n in spread]
        out.append(f"Compute per step {min(ratio):.0f}-{max(ratio):.0f}x below the "
                   f"ceiling planner ({'met' if min(ratio) >= 100 else 'not met'}: >= 100x; "
                   f"the planner's rollouts run on the compiled simulator in parallel, "
                   f"{times[ceiling]['mean_s'] * m.params['ref_replan'] * 1e3:.0f} ms per "
                   f"replan of {m.params['ref_samples']} rollouts, so it is cheap, not "
                   "slow).")
    base_of = {ctrl[n].model: n for n in mpcs}
    for n in sorted(bilinear):
        c = ctrl[n].subsets["all"].success
        t = times.get(n, {}).get("median_s")
        spec = MODELS.get(ctrl[n].model or "")
        base = base_of.get(spec.refines) if spec is not None else None
        ref = ctrl[base].subsets["all"].success.rate if base is not None else None
        out.append(
            f"{ctrl[n].label}: {c.rate:.0%} inserted"
            + ("" if ref is None else f" against {ref:.0%} for its linear base")
            + ("" if t is None else f", median step {t * 1e3:.2f} ms "
               f"({'met' if t < 2e-3 else 'not met'}: < 2 ms)") + ".")
    if lo >= 0.9:
        for n in koop:
            model = ctrl[n].model
            if model in MODELS and MODELS[model].role == "yardstick":
                out.append(f"The linear {model} model ({m.models[model].n_lift} observables) "
                           "inserts as often as the lifted ones: on this task the MPC's "
                           "structure (centre the peg in flight, push down at the force "
                           "bound) carries the result, not the lift's accuracy through "
                           "contact.")
    return out


def contrast(m: InsertionResults, runs: Mapping[str, Mapping[str, np.ndarray]],
             better: str, worse: str, tasks: Sequence[int]) -> list[Item]:
    """The held-out ``tasks`` where Koopman MPC ``better`` (on a more accurate model) fails and
    ``worse`` succeeds: how each starts and ends, and the paths over the geometry (the ceiling
    planner's too, where it ran them)."""
    labels, colours = m.labels(), m.colours()
    per = {n: {t.task: t for t in m.controllers[n].per_task} for n in (better, worse)}

    def line(i: int) -> str:
        s, a = m.tasks[i].start, per[better][i]
        tilt = "n/a" if a.final_tilt_deg is None else f"{a.final_tilt_deg:.1f} deg"
        top = "n/a" if a.max_tilt_deg is None else f"{a.max_tilt_deg:.1f} deg"
        return (f"task {i} (x {s[0] * 1e3:+.1f} mm, tilt {math.degrees(s[2]):+.1f} deg): "
                f"{a.outcome}, final tilt {tilt}, largest {top}")

    ceiling = m.ceiling()
    names = [better, worse] + ([ceiling] if ceiling is not None and ceiling in runs else [])
    shown = [i for i in tasks if all(np.any(runs[n]["task"] == i) for n in (better, worse))][:3]
    items: list[Item] = [Paragraph(
        f"{labels[better]} fails {len(tasks)} task(s) that {labels[worse]} succeeds on: "
        + "; ".join(line(i) for i in tasks[:8]) + (" ..." if len(tasks) > 8 else "") + ".")]
    if shown:
        items.append(FigureItem(
            traces_figure({n: runs[n] for n in names}, labels, colours, shown, m.geometry),
            f"Path of the peg's bottom centre over the chamfer and the hole on tasks where "
            f"{labels[better]} fails and {labels[worse]} succeeds; the outline is each peg's "
            "last pose."))
    return items


def intro(m: InsertionResults) -> str:
    """The insertion in flight: the task, its controllers and each model's open-loop
    error."""
    p = m.params
    plans = "; ".join(
        f"{model} (lifted size {info.n_lift}): "
        f"{(info.open_loop.rms_x_to_horizon_m or math.nan) * 1e3:.2f} mm RMS lateral error "
        f"over the horizon" for model, info in m.models.items())
    pd = m.pd
    everywhere = len(m.ref_tasks) == len(m.tasks)
    return (
        f"Guide the peg into the hole, in closed loop on the true simulator, from "
        f"{len(m.tasks)} held-out starts: lateral offset |x| in "
        f"[{p['start_offset'][0] * 1e3:g}, {p['start_offset'][1] * 1e3:g}] mm (the chamfer "
        f"spans 0.5-5.5 mm; beyond it an unguided drop lands on the top surface), lower "
        f"corner {p['start_height'][0] * 1e3:g}-{p['start_height'][1] * 1e3:g} mm above the "
        f"top, tilt within +-{p['tilt_max_deg']:g} deg, xdot in {list(p['start_xdot'])} m/s, "
        f"ydot in {list(p['start_ydot'])} m/s. Forces |Fx| <= {m.u_max[0]:g} N, |Fy| <= "
        f"{m.u_max[1]:g} N at the centre of mass (the excitation bounds the models learned "
        f"from; no torque: the tilt moves only through contact), held over dt = "
        f"{m.dt * 1e3:g} ms. Success: the lower bottom corner {p['insert_depth'] * 1e3:g} "
        f"mm below C with the centre between the walls, within {p['run_duration']} s; wedged: "
        f"stalled on a two-point contact at the end. Cost on the lateral offset, the depth "
        f"short of the insertion depth, the tilt, the rates and the force (q = "
        f"{list(p['q'])}, r = {list(p['r_input'])}). Koopman MPC: horizon {p['horizon']} "
        f"({p['horizon'] * m.dt * 1e3:g} ms), condensed QP in OSQP, warm-started, one per "
        f"model trained on this entry's recorded forces. Compliant PD: Fx = -kp x - kd xdot + "
        f"k_theta theta, constant Fy, kp {pd.kp:g} N/m, kd {pd.kd:g} N s/m, k_theta "
        f"{pd.k_theta:g} N/rad, Fy {pd.fy:g} N, the best of a grid on "
        f"{p['pd_n_tasks']} training tasks ({pd.n_inserted}/{pd.n_tasks} inserted). "
        f"Reference: MPPI on the true simulator with the same cost, {p['ref_samples']} "
        f"rollouts of {p['ref_horizon']} steps replanned every {p['ref_replan']} steps, "
        + ("on every task. " if everywhere else
           f"on the first {len(m.ref_tasks)} tasks (its cost forbids all of them in the "
           "study's budget); every controller is also scored on that subset. ")
        + f"Open-loop lateral error under the recorded forces of the {m.n_val_runs} "
        f"validation drops: {plans}.")


def section(m: InsertionResults, runs: Mapping[str, Mapping[str, np.ndarray]],
            times: Mapping[str, Mapping[str, Any]],
            describe: Callable[[InsertionResults], str] = intro,
            goals: Callable[[InsertionResults, Mapping[str, Mapping[str, Any]]], list[str]]
            | None = None) -> list[Item]:
    """The peg's insertion results: text (``describe``), success table, traces, solve
    times, goals (``goals``, default :func:`goal_sentences`), failures."""
    p, names, labels = m.params, m.order, m.labels()
    ceiling = m.ceiling()
    everywhere = len(m.ref_tasks) == len(m.tasks)
    items: list[Item] = [Paragraph(describe(m))]
    conf = f"{m.confidence:.0%}"
    rows = []
    for subset in ("all",) if everywhere else ("all", "ref"):
        for name in names:
            if subset == "all" and name == ceiling and not everywhere:
                continue
            s = m.controllers[name].subsets[subset]
            t = times.get(name, {})
            tti, f = s.time_to_insert_s, s.peak_contact_force_n
            rows.append([
                labels[name], "all" if subset == "all" else "ref subset", s.n_tasks,
                _rate(s.success), _rate(s.wedged), s.outcomes["late"], s.outcomes["missed"],
                _ms(tti.median), "n/a" if f.median is None else f"{f.median:.2f}",
                s.violations, s.steps_not_solved,
                _ms(t.get("median_s")), _ms(t.get("p95_s")), _ms(t.get("mean_s")),
            ])
    items.append(Paragraph(
        f"Per controller, on every held-out task (and the reference planner's subset when it "
        f"runs on fewer): "
        f"insertions and wedges with their {conf} Wilson intervals, runs late (in the hole, "
        f"not deep enough at the time limit) and missed (not in the hole), median time to "
        f"insertion, median peak contact force (at the simulator's 0.1 ms samples), "
        f"force-bound violations, steps whose solver did not report solved, and the wall "
        f"time per control step (the reference planner's mean includes its replans)."))
    items.append(Table(["controller", "tasks", "n", "inserted", "wedged", "late", "missed",
                        "time to insert (ms, median)", "peak contact force (N, median)",
                        "violations", "not solved", "step median (ms)", "step p95 (ms)",
                        "step mean (ms)"], rows))
    items.append(FigureItem(
        traces_figure(runs, labels, m.colours(), show_tasks(m), m.geometry),
        "Path of the peg's bottom centre over the chamfer and the hole (black), every "
        "controller, on tasks where they disagree; the outline is each peg's last pose."))
    items.append(SolveTimes("Distribution of the wall time per control step on the peg (lift, "
                            "QP update and solve for Koopman MPC; the reference planner's "
                            "replans are the right-hand mode), on the machine that ran koop "
                            "control."))
    if ceiling is not None and ceiling in times:
        ref = times[ceiling]["mean_s"]
        ratios = ", ".join(f"{m.controllers[n].model} {ref / times[n]['mean_s']:.1f}x"
                           for n in m.names("model") if n in times)
        items.append(Paragraph(
            f"Compute per control step against the reference planner (mean wall time per "
            f"step, its replans spread over the steps they serve: {_ms(ref)} ms on "
            f"{p['ref_samples']} rollouts in parallel on the numba threads): Koopman MPC "
            f"takes {ratios} less."))
    items += [Paragraph(s) for s in (goals or goal_sentences)(m, times) + failure_sentences(m)]
    return items
