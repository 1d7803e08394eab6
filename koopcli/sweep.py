"""A DVC experiment sweep as one table and one picture: error vs lifted dimension.

``dvc exp show --json`` lists the baseline commit(s) and their experiments; each carries
its params files and metrics files. :func:`parse_exp_show` keeps the finished ones (a
queued, running or failed experiment is listed in ``skipped`` with the reason, never
silently dropped; a failed one carries its baseline's metrics, which must not be read as
its own), :func:`summarise` turns them into rows (experiment x model: the swept params,
the lifted dimension and the headline error with its interval, read through
:mod:`koopcli.metrics_schema`), and :func:`write` puts ``summary.json``, ``summary.csv``
and ``error_vs_lift.png`` in a git-tracked folder (``data/sweeps/<name>/``) that the report
reads. Pure functions; the only subprocess is :func:`exp_show`.
"""

from __future__ import annotations

import csv
import io
import json
import shutil
import subprocess
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from koopcli.errors import KoopError
from koopcli.metrics_schema import TO_END, parse_headline_view
from koopcli.sweep_model import Experiment, Row, Skipped, Summary, SweepError

SWEEPS_DIR = Path("data") / "sweeps"
"""Git-tracked home of the sweep summaries (not a DVC output; the report reads it)."""

SUMMARY, TABLE, PLOT = "summary.json", "summary.csv", "error_vs_lift.png"
METRICS = ("pose_nrmse", "nrmse")
PARAMS_FILE = "params.yaml"


# --- dvc exp show --json --------------------------------------------------------------


def exp_show(repo: Path) -> Any:
    """Run ``dvc exp show --json`` in ``repo`` and parse its output."""
    dvc = shutil.which("dvc")
    if dvc is None:
        raise SweepError("dvc is not on PATH; install it (pip install dvc) or pass "
                         "--exp-json with the output of `dvc exp show --json`")
    try:
        proc = subprocess.run([dvc, "exp", "show", "--json"], cwd=repo, capture_output=True,
                              text=True, timeout=300, check=False)
    except (OSError, subprocess.SubprocessError) as exc:
        raise SweepError(f"`dvc exp show --json` could not run: {exc}") from None
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise SweepError(f"`dvc exp show --json` failed in {repo}: {last}")
    return loads(proc.stdout, "`dvc exp show --json`")


def loads(text: str, source: str) -> Any:
    try:
        return json.loads(text)
    except ValueError as exc:
        raise SweepError(f"{source}: not valid JSON ({exc})") from None


def _flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in tree.items():
        path = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(_flatten(value, path + "."))
        else:
            out[path] = value
    return out


def _files(block: Mapping[str, Any] | None) -> dict[str, Any]:
    """``{file: {"data": ...}}`` of ``exp show`` to ``{file: data}``, unreadable files left out."""
    return {f: v["data"] for f, v in (block or {}).items()
            if isinstance(v, Mapping) and "data" in v and not v.get("error")}


def _params(block: Mapping[str, Any] | None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for file, data in sorted(_files(block).items()):
        prefix = "" if file == PARAMS_FILE else f"{file}:"
        out.update(_flatten(data, prefix))
    return out


def _record(rev: Mapping[str, Any], name: str, baseline: str) -> Experiment:
    data = rev.get("data") or {}
    return Experiment(name, str(rev.get("rev", "")), baseline, _params(data.get("params")),
                      _files(data.get("metrics")))


def parse_exp_show(doc: Any) -> tuple[list[Experiment], list[Skipped]]:
    """The finished baselines and experiments of ``dvc exp show --json``, and the rest.

    The ``workspace`` row is skipped (it is the baseline or uncommitted scratch).
    """
    if not isinstance(doc, list) or not all(isinstance(b, Mapping) for b in doc):
        raise SweepError("`dvc exp show --json`: expected a list of baseline records "
                         "(is this the output of DVC 3?)")
    done: list[Experiment] = []
    skipped: list[Skipped] = []
    for base in doc:
        if base.get("rev") == "workspace":
            continue
        base_name = str(base.get("name") or str(base.get("rev", "?"))[:7])
        if base.get("error"):
            skipped.append(Skipped(base_name, f"baseline: {base['error'].get('msg', 'error')}"))
        else:
            done.append(_record(base, base_name, base_name))
        for exp in base.get("experiments") or []:
            revs = exp.get("revs") or []
            name = str(exp.get("name") or (revs[0].get("name") if revs else None) or "?")
            state = (exp.get("executor") or {}).get("state")
            if state in ("queued", "running", "failed"):
                skipped.append(Skipped(name, state))
                continue
            if not revs:
                skipped.append(Skipped(name, "no revision recorded"))
                continue
            # a checkpointed experiment lists its newest revision first
            rev = revs[0]
            if rev.get("error"):
                skipped.append(Skipped(name, f"failed: {rev['error'].get('msg', 'error')}"))
                continue
            done.append(_record(rev, str(rev.get("name") or name), base_name))
    return done, skipped


# --- rows ------------------------------------------------------------------------------


def swept_params(experiments: Sequence[Experiment]) -> list[str]:
    """The param keys whose value is not the same in every experiment (sorted)."""
    keys = sorted({k for e in experiments for k in e.params})
    missing = object()
    return [k for k in keys
            if len({json.dumps(e.params.get(k, missing), sort_keys=True, default=repr)
                    for e in experiments}) > 1]


def summarise(
    experiments: Sequence[Experiment],
    skipped: Sequence[Skipped],
    entry: str,
    name: str,
    metric: str = "pose_nrmse",
    horizon: str = TO_END,
    models: Iterable[str] | None = None,
) -> Summary:
    """Rows of every experiment that evaluated ``entry``; experiments without (valid)
    ``data/<entry>/metrics.json`` join ``skipped``."""
    if metric not in METRICS:
        raise SweepError(f"--metric: {metric!r} is not one of {list(METRICS)}")
    file = f"data/{entry}/metrics.json"
    keep = set(models) if models is not None else None
    usable: list[tuple[Experiment, Any]] = []
    skipped = list(skipped)
    for exp in experiments:
        if file not in exp.metrics:
            skipped.append(Skipped(exp.name, f"no {file}"))
            continue
        try:
            usable.append((exp, parse_headline_view(exp.metrics[file], file)))
        except KoopError as exc:
            skipped.append(Skipped(exp.name, str(exc)))
    if not usable:
        reasons = "; ".join(f"{s.name}: {s.reason}" for s in skipped) or "none listed"
        raise SweepError(f"no finished experiment has {file} (skipped: {reasons}); run the "
                         "sweep first (`dvc queue start`, `dvc queue status`)")
    swept = swept_params([e for e, _ in usable])
    rows: list[Row] = []
    confidence = None
    for exp, met in usable:
        if horizon not in met.horizons:
            skipped.append(Skipped(exp.name, f"{file} has no horizon {horizon!r} "
                                             f"(it has {met.horizons})"))
            continue
        confidence = met.confidence
        for model, block in met.models.items():
            if keep is not None and model not in keep:
                continue
            iv = block.headline(metric, horizon)
            rows.append(Row(
                experiment=exp.name, baseline=exp.baseline, rev=exp.rev,
                params={k: exp.params.get(k) for k in swept}, model=model,
                n_lift=block.n_lift, mean=iv.mean, ci_low=iv.ci_low, ci_high=iv.ci_high,
                seed_low=iv.seed_low, seed_high=iv.seed_high, n_members=block.n_members,
                n_drops=iv.n_drops,
            ))
    if not rows:
        raise SweepError(f"no rows: no experiment has horizon {horizon!r} for the models "
                         f"asked for in {file}")
    rows.sort(key=lambda r: (r.model, -1 if r.n_lift is None else r.n_lift,
                             json.dumps(r.params, sort_keys=True), r.experiment))
    return Summary(
        name=name, entry=entry, metric=metric, horizon=horizon, confidence=confidence,
        swept=swept, experiments=sorted({r.experiment for r in rows}),
        skipped=[{"name": s.name, "reason": s.reason}
                 for s in sorted(skipped, key=lambda s: (s.name, s.reason))],
        rows=rows,
    )


# --- output ----------------------------------------------------------------------------


def summary_json(summary: Summary) -> str:
    return json.dumps(summary.model_dump(mode="json"), indent=2, sort_keys=True,
                      allow_nan=False) + "\n"


def summary_csv(summary: Summary) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["experiment", "baseline", *summary.swept, "model", "n_lift", "mean",
                     "ci_low", "ci_high", "seed_low", "seed_high", "n_members", "n_drops"])

    def cell(v: Any) -> str:
        return "" if v is None else (f"{v:.6g}" if isinstance(v, float) else str(v))

    for r in summary.rows:
        writer.writerow([r.experiment, r.baseline, *(cell(r.params.get(k)) for k in summary.swept),
                         r.model, cell(r.n_lift), cell(r.mean), cell(r.ci_low),
                         cell(r.ci_high), cell(r.seed_low), cell(r.seed_high),
                         r.n_members, r.n_drops])
    return buf.getvalue()


def plot_png(summary: Summary) -> bytes:
    """``error_vs_lift.png``: byte-stable (no timestamp or version in the PNG)."""
    from koopcli.report.sweep import error_vs_lift

    fig = error_vs_lift(summary)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, metadata={"Software": None})
    import matplotlib.pyplot as plt

    plt.close(fig)
    return buf.getvalue()


def write(summary: Summary, out: Path) -> list[Path]:
    """Write summary.json, summary.csv and error_vs_lift.png into ``out`` (atomically)."""
    from koopcli.io.store import write_file_atomic

    out.mkdir(parents=True, exist_ok=True)
    paths = [out / SUMMARY, out / TABLE, out / PLOT]
    write_file_atomic(paths[0], summary_json(summary))
    write_file_atomic(paths[1], summary_csv(summary))
    write_file_atomic(paths[2], plot_png(summary))
    return paths


def read_summaries(root: Path) -> list[Summary]:
    """Every ``<root>/<name>/summary.json``, sorted by name; a bad one is a KoopError."""
    out = []
    for path in sorted(root.glob(f"*/{SUMMARY}")):
        try:
            out.append(Summary.model_validate_json(path.read_text()))
        except (OSError, ValidationError) as exc:
            raise SweepError(f"{path}: not a sweep summary ({str(exc).splitlines()[0]}); "
                             "rerun `koop sweep-report`") from None
    return out


def run(
    repo: Path,
    entry: str,
    name: str,
    out: Path,
    exp_json: Path | None = None,
    metric: str = "pose_nrmse",
    horizon: str = TO_END,
    models: Iterable[str] | None = None,
) -> tuple[Summary, list[Path]]:
    """``koop sweep-report``: read the experiments, summarise, write."""
    if exp_json is not None:
        try:
            text = exp_json.read_text()
        except OSError as exc:
            raise SweepError(f"{exp_json}: cannot read ({exc.strerror or exc})") from None
        doc = loads(text, str(exp_json))
    else:
        doc = exp_show(repo)
    experiments, skipped = parse_exp_show(doc)
    summary = summarise(experiments, skipped, entry, name, metric, horizon, models)
    return summary, write(summary, out)
