"""Report section "Control through contact": Koopman MPC against PID and NMPC in closed loop
on the true simulator (the block; the peg's insertion task is :mod:`.control_peg`), from
``koop control``'s artefacts (``data/<entry>/control/``, ``control_metrics.json``) and,
when this machine recorded them, its solve times."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from koopcli.errors import KoopError
from koopcli.io.artefacts import (
    control_dir,
    control_metrics_path,
    model_path,
    read_trajectory_fingerprint,
    timing_path,
    trajectories_path,
)
from koopcli.io.store import open_group
from koopcli.models import MODELS
from koopcli.params import Params, dump
from koopcli.report.document import Document

COLOURS = {"pid": "black", "nmpc": "tab:green"}
KOOPMAN = "koopman_mpc_"
"""Prefix of the Koopman MPC controllers: ``koopman_mpc_<model>``."""


def colour(name: str) -> str:
    """A controller's colour: its model's for a Koopman MPC."""
    if name.startswith(KOOPMAN) and name[len(KOOPMAN):] in MODELS:
        return MODELS[name[len(KOOPMAN):]].colour
    return COLOURS.get(name, "k")


def _mm(value: float | None) -> str:
    return "n/a" if value is None else f"{value * 1e3:.1f}"


def _interval_mm(iv: dict[str, Any]) -> str:
    return f"{_mm(iv['mean'])} [{_mm(iv['low'])}, {_mm(iv['high'])}]"


def _ms(value: float | None) -> str:
    return "n/a" if value is None else f"{value * 1e3:.3g}"


def show_tasks(tasks: list[dict[str, Any]], n_each: int = 2) -> list[int]:
    """Up to ``n_each`` tasks inside the band and ``n_each`` outside, in task order."""
    inside = [i for i, t in enumerate(tasks) if t["inside"]][:n_each]
    outside = [i for i, t in enumerate(tasks) if not t["inside"]][:n_each]
    return inside + outside


def trajectories_figure(runs: dict[str, dict[str, np.ndarray]], labels: dict[str, str],
                        show: list[int], band: float, tol: float) -> Figure:
    """x(t) of each controller against the target, one panel per task."""
    fig, axes = plt.subplots(1, len(show), figsize=(3.6 * len(show), 3.4), squeeze=False,
                             sharey=True)
    for ax, i in zip(axes[0], show, strict=True):
        target = None
        for name, arr in runs.items():
            ax.plot(arr["t"], arr["states"][i, :, 0], color=colour(name), lw=1.3,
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


def solve_time_figure(times: dict[str, dict[str, Any]], labels: dict[str, str]) -> Figure:
    """Per-step solve-time histograms (log time axis) of each controller."""
    fig, ax = plt.subplots(figsize=(6.5, 3.4))
    for name, t in times.items():
        edges = np.asarray(t["hist_edges_s"]) * 1e3
        counts = np.asarray(t["hist_counts"], float)
        ax.stairs(counts / max(counts.sum(), 1.0), edges, color=colour(name),
                  label=f"{labels.get(name, name)} (median {_ms(t['median_s'])} ms)")
    ax.set_xscale("log")
    ax.set_xlabel("wall time per control step (ms)")
    ax.set_ylabel("fraction of steps")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _against_nmpc(name: str, ctrl: dict[str, Any], tasks: list[dict[str, Any]],
                  describe: Any, failed: Any) -> list[str]:
    """Koopman MPC ``name`` against NMPC with the same cost on the exact model."""
    out: list[str] = []
    label = ctrl[name]["label"]
    k, n = failed(name), failed("nmpc")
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
    bad_steps = sum(t.get("steps_not_solved", 0) for t in ctrl[name]["per_task"])
    if bad_steps:
        out.append(f"OSQP did not report 'solved' on {bad_steps} steps of {label}.")
    koop = ctrl[name]
    fin_in = koop["subsets"]["inside"]["final_error"]["mean"]
    fin_out = koop["subsets"]["outside"]["final_error"]["mean"]
    ref_out = ctrl["nmpc"]["subsets"]["outside"]["final_error"]["mean"]
    if fin_in is not None and fin_out is not None and ref_out is not None:
        worst = max(range(len(tasks)), key=lambda i: koop["per_task"][i]["final_error"]
                    or 0.0)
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
            f"{_mm(koop['per_task'][worst]['final_error'])} mm at {describe(worst)}; "
            f"{cause}.")
    return out


def failure_sentences(m: dict[str, Any]) -> list[str]:
    """Where each controller fails, from the per-task numbers; Koopman MPC against NMPC
    (same cost, exact model) separates model errors from task or horizon limits."""
    tasks, ctrl = m["tasks"], m["controllers"]
    tol_mm = m["params"]["success_tol"] * 1e3

    def describe(i: int) -> str:
        t = tasks[i]
        return (f"r = {t['target']:+.2f} m from ({t['start'][0]:+.2f} m, "
                f"{t['start'][1]:+.2f} m/s), {'inside' if t['inside'] else 'outside'}")

    def failed(name: str) -> set[int]:
        return {i for i, t in enumerate(ctrl[name]["per_task"]) if not t["success"]}

    out = []
    for name, block in ctrl.items():
        bad = sorted(failed(name))
        sub = block["subsets"]
        if not bad:
            out.append(f"{block['label']} reaches every target within {tol_mm:g} mm.")
            continue
        cells = "; ".join(
            f"{describe(i)}: ends {_mm(block['per_task'][i]['final_error'])} mm off"
            for i in bad)
        out.append(
            f"{block['label']} fails {len(bad)} of {len(tasks)} tasks "
            f"({sub['inside']['n_tasks'] - sub['inside']['success']['n']} inside the band, "
            f"{sub['outside']['n_tasks'] - sub['outside']['success']['n']} outside): {cells}.")
    for name in (n for n in ctrl if n.startswith(KOOPMAN) and "nmpc" in ctrl):
        out += _against_nmpc(name, ctrl, tasks, describe, failed)
    n = len(tasks)
    s = next(iter(ctrl.values()))["subsets"]["all"]["success"]
    out.append(
        f"Only {n} held-out tasks: a success rate of {s['n']}/{n} has the Wilson interval "
        f"[{s['low']:.0%}, {s['high']:.0%}], so success rates that differ by less than that "
        f"are not separated here; the tracking RMS is dominated by the transit at the input "
        f"bound and separates controllers less than the final error does.")
    return out


_RUN_KEYS = {"block": ("t", "states", "targets"),
             "peg": ("states", "task", "steps", "outcome")}


def _read_runs(out_dir: Path, names: list[str], entry: str, task: str = "block"
               ) -> dict[str, dict[str, np.ndarray]]:
    runs = {}
    for name in names:
        art = open_group(out_dir / f"{name}.zarr", "control", f"`koop control --system {entry}`")
        runs[name] = {k: art.array(k) for k in _RUN_KEYS[task]}
    return runs


def _solve_times(data_dir: Path, entry: str, m: dict[str, Any]) -> dict[str, Any]:
    """The recorded solve times of the run that made ``m``, or {} (another run, or none)."""
    timing_file = timing_path(data_dir, entry, "control")
    if not timing_file.is_file():
        return {}
    try:
        recorded = json.loads(timing_file.read_text())
        if recorded.get("fingerprint") == m["fingerprint"]:
            return dict(recorded["solve_times"])
    except (OSError, ValueError, KeyError):
        pass
    return {}


def control_section(doc: Document, params: Params, data_dir: Path, entry: str) -> None:
    """The section, if ``koop control`` has run for ``entry``; nothing otherwise."""
    path = control_metrics_path(data_dir, entry)
    if not path.is_file():
        return
    doc.heading("Control through contact", 3)
    try:
        m = json.loads(path.read_text())
        names = list(m["controllers"])
        runs = _read_runs(control_dir(data_dir, entry), names, entry, m.get("task", "block"))
    except (OSError, ValueError, KeyError, KoopError) as exc:
        doc.paragraph(f"Control results unreadable ({exc}); rerun koop control --system {entry}.")
        return
    current = dump(params.top.control[entry]) if entry in params.top.control else None
    if m.get("params") != current or m.get("seed") != params.seed:
        doc.paragraph(f"Control results are stale (made with other control.{entry} params or "
                      f"seed than params.yaml holds); rerun koop control --system {entry}.")
        return
    trajectories = trajectories_path(data_dir, entry)
    try:
        data_now = read_trajectory_fingerprint(trajectories, entry)
    except KoopError:
        data_now = None
    if m.get("inputs", {}).get("trajectories") != data_now:
        doc.paragraph(f"Control results are stale (made on other trajectories than "
                      f"{trajectories}); rerun koop control --system {entry}.")
        return
    for model in m["params"]["models"]:
        try:
            now = open_group(model_path(data_dir, entry, model), "model", "koop train").attrs
        except KoopError:
            now = {}
        if m.get("inputs", {}).get(f"model:{model}") != now.get("fingerprint"):
            doc.paragraph(f"Control results are stale (made with another {model} model than "
                          f"data/{entry}/models/{model}.zarr); rerun koop control --system "
                          f"{entry}.")
            return
    if m.get("task") == "peg":
        from koopcli.report.control_peg import peg_section

        peg_section(doc, m, runs, _solve_times(data_dir, entry, m))
        return
    p, labels = m["params"], {n: m["controllers"][n]["label"] for n in names}
    plans = "; ".join(
        f"{model} (lifted size {info['n_lift']}): {_mm(info['open_loop']['rms_x_to_horizon_m'])}"
        f" mm RMS over the horizon, {_mm(info['open_loop']['rms_x_at_horizon_m'])} mm at it"
        for model, info in m["models"].items())
    doc.paragraph(
        f"Move the block to a target position and hold it, in closed loop on the true "
        f"simulator, from {len(m['tasks'])} held-out start states: "
        f"{sum(t['inside'] for t in m['tasks'])} targets inside the sticking band |r| <= "
        f"F_brk/k = {m['band']:.3g} m, the rest outside; {p['run_duration']} s runs at dt = "
        f"{m['dt']:g} s, |u| <= {m['u_max']:.3g} N. One Koopman MPC per model that the train "
        f"stage fitted on this entry's recorded random force (EDMDc, or the deep models' "
        f"learned B), horizon {p['horizon']} ({p['horizon'] * m['dt']:g} s), condensed QP "
        f"in OSQP, warm-started; NMPC: the same cost on the true ODE (RK4, L-BFGS-B); PID: "
        f"gains kp {m['pid']['kp']:g}, ki {m['pid']['ki']:g}, kd {m['pid']['kd']:g} from a "
        f"grid tuned on {p['pid_n_tasks']} other tasks. Open-loop position error of each "
        f"model under the recorded inputs of the {m['n_val_runs']} validation runs: {plans}.")
    show = show_tasks(m["tasks"])
    doc.figure(trajectories_figure(runs, labels, show, m["band"], p["success_tol"]),
               f"{entry}: closed-loop position against the target (dashed, grey: the success "
               f"tolerance) for each controller; red dotted: the sticking band.")
    times = _solve_times(data_dir, entry, m)
    conf = f"{m['confidence']:.0%}"
    rows = []
    for subset in ("all", "inside", "outside"):
        for name in names:
            s = m["controllers"][name]["subsets"][subset]
            succ = s["success"]
            t = times.get(name, {})
            settle = s["settle_time_median"]
            rows.append([
                labels[name], subset, s["n_tasks"], _interval_mm(s["rms_error"]),
                _interval_mm(s["final_error"]),
                ("not settled" if settle is None else f"{settle:.2f}")
                + f" ({s['n_settled']}/{s['n_tasks']})",
                s["violations"],
                f"{succ['rate']:.0%} [{succ['low']:.0%}, {succ['high']:.0%}]",
                _ms(t.get("median_s")), _ms(t.get("p95_s")),
            ])
    doc.paragraph(
        f"Per controller and task subset: mean RMS position error over the run and mean final "
        f"error with their {conf} t intervals over tasks, median settle time (last entry into "
        f"+-{p['settle_band'] * 1e3:g} mm; in brackets the tasks that settle), input-bound "
        f"violations, success rate (final error <= {p['success_tol'] * 1e3:g} mm) with its "
        f"{conf} Wilson interval, and the wall time per control step.")
    doc.table(["controller", "targets", "tasks", "RMS error (mm)", "final error (mm)",
               "settle (s, median)", "violations", "success", "solve median (ms)",
               "solve p95 (ms)"], rows)
    if times:
        doc.figure(solve_time_figure(times, labels),
                   f"{entry}: distribution of the wall time per control step (lift, QP update "
                   "and solve for Koopman MPC), on the machine that ran koop control.")
    else:
        doc.paragraph("Solve times not recorded on this machine.")
    for sentence in failure_sentences(m):
        doc.paragraph(sentence)
