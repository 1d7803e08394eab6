"""The study's headline tables as Markdown, from the metrics a ``dvc repro`` wrote.

Plain script: ``python benchmarks/study_tables.py [--data-dir data]`` prints, per evaluated
entry, every model's pose nRMSE from rest (to the end of the task) and from measured states
(each horizon) with its interval, the one-step against multi-step pairs with their paired
difference and verdict, the peg's outcome accuracies, and each control block's success
rates; ``docs/results.md`` quotes it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from koopcli.metrics_schema import TO_END, load_metrics


def cell(iv: object) -> str:
    mean, low, high = (getattr(iv, k, None) for k in ("mean", "ci_low", "ci_high"))
    if mean is None:
        return "n/a"
    if low is None or high is None:
        return f"{mean:.3g}"
    return f"{mean:.3g} [{low:.3g}, {high:.3g}]"


def find(records: list, a: str, b: str) -> tuple[object, int] | None:
    for r in records:
        if (r.model_a, r.model_b) == (a, b):
            return r, 1
        if (r.model_a, r.model_b) == (b, a):
            return r, -1
    return None


def diff_cell(records: list, a: str, b: str) -> str:
    """``a - b`` with its t interval and verdict."""
    found = find(records, a, b)
    if found is None:
        return "n/a"
    r, sign = found
    if r.mean is None:
        return "n/a"
    low, high = (r.t_low, r.t_high) if sign > 0 else (
        None if r.t_high is None else -r.t_high, None if r.t_low is None else -r.t_low)
    words = {"a < b": f"{a} < {b}", "a > b": f"{a} > {b}"}
    verdict = r.verdict
    if sign < 0 and verdict in words:
        verdict = "a > b" if verdict == "a < b" else "a < b"
    span = "" if low is None else f" [{low + 0.0:.3g}, {high + 0.0:.3g}]"
    return f"{sign * r.mean + 0.0:+.3g}{span} ({words.get(verdict, verdict)})"


def entry_tables(data_dir: Path, entry: str) -> list[str]:
    m = load_metrics(data_dir / entry / "metrics.json")
    keys = list(m.measured.horizons)
    out = [f"### {entry}", "",
           "| model | role | seeds | from rest, to end | "
           + " | ".join(f"measured {k}" for k in keys) + " |",
           "|---|---|---|---|" + "---|" * len(keys)]
    order = sorted(m.models, key=lambda n: m.models[n].pose_nrmse[TO_END].mean or 9e9)
    for name in order:
        mod = m.models[name]
        meas = [cell(m.measured.models[name].pose_nrmse.get(k)) if name in m.measured.models
                else "n/a" for k in keys]
        out.append(f"| {name} | {mod.role} | {mod.n_members} | "
                   f"{cell(mod.pose_nrmse[TO_END])} | " + " | ".join(meas) + " |")
    pairs = [(n[:-3], n) for n in m.models if n.endswith("_ms") and n[:-3] in m.models]
    if pairs:
        out += ["", "| multi-step - one-step | from rest, to end | "
                + " | ".join(f"measured {k}" for k in keys) + " |",
                "|---|---|" + "---|" * len(keys)]
        for base, ms in pairs:
            row = [diff_cell(m.comparisons.get(TO_END, []), ms, base)]
            row += [diff_cell(m.measured.comparisons.get(k, []), ms, base) for k in keys]
            out.append(f"| {ms} - {base} | " + " | ".join(row) + " |")
    outcomes = {n: mod.outcomes for n, mod in m.models.items()
                if getattr(mod.outcomes, "accuracy", None) is not None}
    if outcomes:
        base_rate = next(iter(outcomes.values())).base_rate
        out += ["", f"Outcome accuracy (majority vote over members; base rate {base_rate:.3f}):",
                "", "| model | accuracy | members | depth MAE (mm) |", "|---|---|---|---|"]
        for name in sorted(outcomes, key=lambda n: -outcomes[n].accuracy):
            o = outcomes[name]
            out.append(f"| {name} | {o.accuracy:.3f} | {o.accuracy_low:.3f}-"
                       f"{o.accuracy_high:.3f} | {o.depth_mae_mm:.2f} |")
    return out + [""]


def control_tables(data_dir: Path) -> list[str]:
    out = []
    for path in sorted(data_dir.glob("*/control_metrics.json")):
        metrics = json.loads(path.read_text())
        out += [f"### control: {path.parent.name} (task {metrics.get('task')})", "",
                "| controller | success | 95% Wilson |", "|---|---|---|"]
        for name in metrics.get("order", metrics["controllers"]):
            s = metrics["controllers"][name]["subsets"]["all"]["success"]
            n = metrics["controllers"][name]["subsets"]["all"]["n_tasks"]
            out.append(f"| {name} | {s['n']}/{n} | [{s['low']:.2f}, {s['high']:.2f}] |")
        out.append("")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--data-dir", type=Path, default=Path("data"))
    args = ap.parse_args()
    lines: list[str] = []
    for path in sorted(args.data_dir.glob("*/metrics.json")):
        lines += entry_tables(args.data_dir, path.parent.name)
    lines += control_tables(args.data_dir)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
