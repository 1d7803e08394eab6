"""Stage ``report``: one self-contained HTML report and a Markdown summary.

Built from whatever artefacts exist: a model not trained or evaluated yet is listed as
missing, not a crash. Every figure comes from the pipeline's own artefacts.
"""

from __future__ import annotations

import json
import subprocess
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from koopcli import __version__
from koopcli.errors import ArtefactError
from koopcli.io import artefacts as a
from koopcli.io.store import write_file_atomic
from koopcli.params import Params, dump, fingerprint
from koopcli.report import SYSTEM_SECTIONS, ModelResults, SystemContext
from koopcli.report import figures as figs
from koopcli.report.document import Document
from koopcli.report.summary import best_model_paragraph

REQUIRED_METRICS = (
    "horizons",
    "confidence",
    "interval",
    "n_trajectories",
    "n_lift",
    "parameter_count",
    "spectral_radius",
    "n_eig_outside_unit_circle",
    "fit_seconds",
    "rollout_seconds_per_step",
    "dt_model",
    "phases",
    "model_fingerprint",
)


def _code_version() -> str:
    """koopcli's version and the git commit of its source (``-dirty`` if edited)."""
    try:
        commit = subprocess.run(
            ["git", "describe", "--always", "--dirty"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
            cwd=Path(__file__).resolve().parent,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = "unknown"
    return f"koopcli {__version__} (git {commit})"


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file() or path.stat().st_size == 0:
        return {}
    table = np.genfromtxt(path, delimiter=",", names=True, dtype=np.float64)
    if table.dtype.names is None or table.size < 1:
        return {}
    table = np.atleast_1d(table)
    return {name: np.asarray(table[name]) for name in table.dtype.names}


def _load_model_results(data_dir: Path, data: a.TrajectorySet, model: str) -> ModelResults | str:
    """The model's evaluation, or why it cannot be shown (missing, unreadable, stale)."""
    system = str(data.attrs["system"])
    metrics_file = a.metrics_path(data_dir, system, model)
    if not metrics_file.is_file():
        return f"not evaluated yet ({metrics_file} missing)"
    try:
        metrics = json.loads(metrics_file.read_text())
        rollouts = a.read_eval(a.eval_path(data_dir, system, model), system, model)
        per_step = _read_csv(a.plots_path(data_dir, system, model))
        history = _read_csv(a.history_path(data_dir, system, model))
    except (OSError, ValueError, ArtefactError) as exc:
        return f"unreadable ({exc})"
    missing = [key for key in REQUIRED_METRICS if key not in metrics]
    if missing:
        return f"unreadable ({metrics_file} lacks {', '.join(missing)}); rerun koop evaluate"
    stale = (
        rollouts.attrs["inputs"].get("trajectories") != data.fingerprint
        or rollouts.attrs["inputs"].get("model") != metrics["model_fingerprint"]
        or rollouts.x_pred.shape[0] != data.val.x.shape[0]
    )
    if stale:
        return "stale (made from other data or another model); rerun koop evaluate"
    return ModelResults(model, metrics, per_step, rollouts, history)


def _model_tables(doc: Document, results: list[ModelResults]) -> None:
    horizons = sorted({int(h) for r in results for h in r.metrics["horizons"]})
    conf = results[0].metrics["confidence"]
    rows = []
    for r in results:
        row: list[object] = [r.name]
        for h in horizons:
            v = r.metrics["horizons"].get(str(h))
            row.append(
                "n/a"
                if v is None or v["nrmse"] is None
                else f"{v['nrmse']:.4g} [{_fmt(v['ci_low'])}, {_fmt(v['ci_high'])}]"
            )
        rows.append(row)
    doc.paragraph(
        f"Normalised RMSE over prediction steps 1..h (each state divided by its training "
        f"standard deviation, RMS over states and steps, then the mean over "
        f"{results[0].metrics['n_trajectories']} validation trajectories), with the "
        f"{conf:.0%} {results[0].metrics['interval']}."
    )
    doc.table(["model", *(f"h = {h}" for h in horizons)], rows)
    doc.table(
        [
            "model",
            "lifted dim",
            "parameters",
            "spectral radius",
            "eigenvalues outside unit circle",
            "fit time (s)",
            "rollout (us/step)",
            "model dt (s)",
            "model fingerprint",
        ],
        [
            [
                r.name,
                r.metrics["n_lift"],
                r.metrics["parameter_count"],
                f"{r.metrics['spectral_radius']:.6f}",
                r.metrics["n_eig_outside_unit_circle"],
                r.metrics["fit_seconds"],
                1e6 * r.metrics["rollout_seconds_per_step"],
                r.metrics["dt_model"],
                r.metrics["model_fingerprint"],
            ]
            for r in results
        ],
    )


def _fmt(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.4g}"


def _system_section(doc: Document, params: Params, data_dir: Path, system: str) -> None:
    doc.heading(f"System: {system}")
    try:
        data = a.read_trajectories(a.trajectories_path(data_dir, system), system)
    except ArtefactError as exc:
        doc.paragraph(f"No trajectories: {exc}")
        return
    try:
        rbf: a.RbfSets | None = a.read_rbf(a.rbf_path(data_dir, system), system)
    except ArtefactError:
        rbf = None
    results: list[ModelResults] = []
    missing: list[tuple[str, str]] = []
    for model in params.models:
        loaded = _load_model_results(data_dir, data, model)
        if isinstance(loaded, str):
            missing.append((model, loaded))
        else:
            results.append(loaded)
    ctx = SystemContext(system=system, data=data, rbf=rbf, results=results, params=params)
    SYSTEM_SECTIONS[system](doc, ctx)
    if missing:
        doc.table(["missing model", "why"], missing)
    if not results:
        doc.paragraph("No evaluated models for this system yet.")
        return
    doc.heading("Prediction error", 3)
    dt_model = results[0].metrics["dt_model"]
    curves = {
        r.name: {
            "mean": r.per_step["nrmse_mean"],
            "low": r.per_step["nrmse_ci_low"],
            "high": r.per_step["nrmse_ci_high"],
        }
        for r in results
        if "nrmse_mean" in r.per_step
    }
    if curves:
        doc.figure(
            figs.error_vs_step(curves, dt_model, results[0].metrics["confidence"], system),
            f"{system}: normalised error vs prediction time for every model, mean over "
            "validation trajectories with the confidence band (Fig. 7 style).",
        )
    _model_tables(doc, results)
    doc.paragraph(best_model_paragraph(results_as_dicts(results)))
    phases = {r.name: {k: v["nrmse"] for k, v in r.metrics["phases"].items()} for r in results}
    if any(phases.values()):
        doc.heading("Error by phase", 3)
        names = sorted({p for v in phases.values() for p in v})
        doc.table(["model", *names], [[m, *(v.get(p) for p in names)] for m, v in phases.items()])
        doc.figure(
            figs.phase_bars(phases, f"{system}: error by phase"),
            f"{system}: normalised RMS error over the samples of each phase.",
        )
    doc.heading("Spectra", 3)
    doc.figure(
        figs.eigenvalues({r.name: r.rollouts.eigenvalues for r in results}, system),
        f"{system}: eigenvalues of each model's K against the unit circle.",
    )
    histories = {r.name: r.history for r in results if r.history}
    if histories:
        doc.figure(
            figs.training_history(histories, f"{system}: training"),
            f"{system}: per-epoch multi-step training and validation loss.",
        )


def results_as_dicts(results: list[ModelResults]) -> dict[str, dict[str, Any]]:
    return {r.name: r.metrics for r in results}


def run(params: Params, data_dir: Path, out_dir: Path) -> list[Path]:
    doc = Document("koop study report: Koopman models of contact-rich dynamics")
    params_hash = fingerprint(dump(params))
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    doc.paragraph(
        f"Made by {_code_version()} from params hash {params_hash} on {stamp}. "
        f"Systems: {', '.join(params.systems)}; models: {', '.join(params.models)}."
    )
    for system in params.systems:
        _system_section(doc, params, data_dir, system)
    html_path, md_path = out_dir / "report.html", out_dir / "report.md"
    write_file_atomic(html_path, doc.to_html())
    write_file_atomic(md_path, doc.to_markdown())
    return [html_path, md_path]
