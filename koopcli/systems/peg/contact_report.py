"""What the report section of the peg's insertion decided in contact draws
(:class:`~koopcli.systems.peg.contact_task.ContactTask`): the insertion's table, traces and
solve times (:mod:`~koopcli.systems.peg.insertion_report`) under this task's own description
and its goals (issue 31): passive and PD at most 60 %, the ceiling planner at least 90 %, the
best Koopman MPC at least 85 % and within 10 points of the ceiling, MPC on the yardstick
``dmd`` separated below the best lifted model, at least 100 tasks, Koopman MPC at least 100x
cheaper per step than the ceiling with a median step under 1 ms."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from koopcli.control.section import Item
from koopcli.systems.peg.insertion_report import section as insertion_section
from koopcli.systems.peg.insertion_schema import InsertionResults


def intro(m: InsertionResults) -> str:
    """The task, its controllers and each model's open-loop error."""
    p, pd = m.params, m.pd
    plans = "; ".join(
        f"{model} ({info.n_lift}): "
        f"{(info.open_loop.rms_x_to_horizon_m or math.nan) * 1e3:.2f} mm"
        for model, info in m.models.items())
    everywhere = len(m.ref_tasks) == len(m.tasks)
    return (
        f"The insertion decided in contact: the peg starts on the chamfer, not above it, "
        f"{len(m.tasks)} held-out starts with the bottom corner on one side "
        f"{p['start_gap'][0] * 1e3:g}-{p['start_gap'][1] * 1e3:g} mm above that side's "
        f"chamfer at {p['start_fraction'][0]:g}-{p['start_fraction'][1]:g} of its width "
        f"from the hole edge C, tilted {p['tilt_min_deg']:g}-{p['tilt_max_deg']:g} deg "
        f"either way (the training drops' range), from rest. Forces |Fx| <= "
        f"{m.u_max[0]:g} N, |Fy| <= {m.u_max[1]:g} N at the centre of mass (below the "
        f"weight of 0.98 N: the peg cannot be lifted clear and tried again; no torque: the "
        f"tilt turns only through contact), held over dt = {m.dt * 1e3:g} ms. Success: the "
        f"lower bottom corner {p['insert_depth'] * 1e3:g} mm below C with the centre between "
        f"the walls **and the tilt within {p['tilt_tol_deg']:g} deg**, within "
        f"{p['run_duration']} s; wedged: stalled on a two-point contact at the end; late: "
        f"not at the depth upright by then (in the hole, or at the depth still tilted). A "
        f"passive "
        f"drop slides down the chamfer and pivots on its corner at C: the outcome depends on "
        f"what contact does to the tilt. Cost (every planner's): q = {list(p['q'])} on "
        f"(x, y - y_ref, theta, rates), r = {list(p['r_input'])}. Koopman MPC: horizon "
        f"{p['horizon']} ({p['horizon'] * m.dt * 1e3:g} ms), condensed QP in OSQP, one per "
        f"model trained on this entry's recorded forces (linear B, and the bilinear "
        f"<base>_bl by a sequential QP). Compliant PD: Fx = -kp x - kd xdot + k_theta "
        f"theta, constant Fy, kp {pd.kp:g} N/m, kd {pd.kd:g} N s/m, k_theta {pd.k_theta:g} "
        f"N/rad, Fy {pd.fy:g} N, the best of a grid on {p['pd_n_tasks']} training tasks of "
        f"another seed stream ({pd.n_inserted}/{pd.n_tasks}). Ceiling: MPPI on the true "
        f"simulator with the same cost, {p['ref_samples']} rollouts x "
        f"{p['ref_iterations']} update(s) of {p['ref_horizon']} steps every "
        f"{p['ref_replan']} steps, "
        + ("on every task. " if everywhere else
           f"on the first {len(m.ref_tasks)} tasks; every controller is also scored on that "
           "subset. ")
        + f"Open-loop RMS lateral error over the horizon under the recorded forces of the "
        f"{m.n_val_runs} validation drops (model, lifted size): {plans}.")


def _met(ok: bool) -> str:
    return "met" if ok else "not met"


def goal_sentences(m: InsertionResults, times: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """The issue's goals against the numbers, on the ceiling's subset where it ran fewer."""
    from koopcli.models import MODELS

    ctrl = m.controllers
    subset = "all" if len(m.ref_tasks) == len(m.tasks) else "ref"
    rate = {n: ctrl[n].subsets[subset].success.rate for n in m.order}
    if None in rate.values():
        return []
    out = []
    for name in m.names("passive") + m.names("feedback"):
        out.append(f"Goal: {ctrl[name].label} at most 60 %: {rate[name]:.0%} "
                   f"({_met(rate[name] <= 0.6)}).")
    ceiling = m.ceiling()
    mpcs = m.names("model")
    if ceiling is not None:
        out.append(f"Goal: the ceiling planner at least 90 %: {rate[ceiling]:.0%} "
                   f"({_met(rate[ceiling] >= 0.9)}).")
    if mpcs:
        best = max(mpcs, key=lambda n: (rate[n], -mpcs.index(n)))
        gap = None if ceiling is None else (rate[ceiling] - rate[best]) * 100
        out.append(f"Goal: the best Koopman MPC at least 85 % and within 10 points of the "
                   f"ceiling: {ctrl[best].label} {rate[best]:.0%}"
                   + ("" if gap is None else f", {gap:+.0f} points below the ceiling")
                   + f" ({_met(rate[best] >= 0.85 and (gap is None or gap <= 10))}).")
    for c in m.comparisons.family:
        if c.contrast != "yardstick vs best lifted":
            continue
        out.append(f"Goal: the yardstick {ctrl[c.a].model} separated below the best lifted "
                   f"model {ctrl[c.b].model}: {c.b01} tasks only the lifted one inserts, "
                   f"{c.b10} only the yardstick, p = {c.p_value:.2g}, Holm {c.p_holm:.2g}: "
                   f"{c.verdict} ({_met(c.verdict == 'b succeeds more')}).")
    n = len(m.tasks)
    half = [(s.success.high - s.success.low) / 2 for s in
            (ctrl[x].subsets["all"] for x in m.order) if s.success.high is not None
            and s.success.low is not None and s.n_tasks == n]
    if half:
        out.append(f"Goal: at least 100 held-out tasks, Wilson half-widths under 10 points: "
                   f"{n} tasks, widest half-width {max(half) * 100:.1f} points "
                   f"({_met(n >= 100 and max(half) < 0.1)}).")
    linear = [x for x in mpcs if x in times and ctrl[x].kind == "koopman_mpc"]
    if linear:
        med = max(times[x]["median_s"] for x in linear)
        out.append(f"Goal: median Koopman MPC step under 1 ms: at most {med * 1e3:.2f} ms "
                   f"over the linear-B models ({_met(med < 1e-3)}).")
        if ceiling is not None and ceiling in times:
            ratio = min(times[ceiling]["mean_s"] / times[x]["mean_s"] for x in linear)
            out.append(f"Goal: Koopman MPC at least 100x cheaper per step than the ceiling "
                       f"(mean wall time per step, its replans spread over the steps they "
                       f"serve): at least {ratio:.0f}x ({_met(ratio >= 100)}).")
    bilinear = [x for x in mpcs if ctrl[x].kind == "bilinear_mpc" and x in times]
    for x in bilinear:
        base = MODELS[ctrl[x].model].refines if ctrl[x].model in MODELS else None
        out.append(f"{ctrl[x].label}: {rate[x]:.0%}"
                   + (f" against {rate['koopman_mpc_' + base]:.0%} for its linear base"
                      if base and f"koopman_mpc_{base}" in rate else "")
                   + f", median step {times[x]['median_s'] * 1e3:.2f} ms.")
    return out


def section(m: InsertionResults, runs: Mapping[str, Mapping[str, np.ndarray]],
            times: Mapping[str, Mapping[str, Any]]) -> list[Item]:
    """The insertion's section with this task's description and goals."""
    return insertion_section(m, runs, times, describe=intro, goals=goal_sentences)
