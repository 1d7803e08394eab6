"""Stage ``report``: one self-contained HTML report and a Markdown summary.

Built from whatever artefacts exist: an entry not evaluated yet is listed as missing, not
a crash. Every figure comes from the pipeline's own artefacts; colours, roles and sections
come from the registries, so no model is named here.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np

from koopcli import __version__
from koopcli.errors import ArtefactError, KoopError
from koopcli.io import artefacts as a
from koopcli.io.store import write_file_atomic
from koopcli.metrics_schema import TO_END, Comparison, Interval, Metrics, load_metrics
from koopcli.models import MODELS
from koopcli.params import Params, dump, fingerprint
from koopcli.report import SYSTEM_SECTIONS, ModelResults, SystemContext
from koopcli.report import figures as figs
from koopcli.report.control import control_section
from koopcli.report.document import Document
from koopcli.report.summary import claim_sentence, pair_sentence
from koopcli.report.sweep import sweep_section


def _code_version() -> str:
    """koopcli's version and the git commit of its source (``-dirty`` if edited)."""
    try:
        commit = subprocess.run(
            ["git", "describe", "--always", "--dirty"],
            capture_output=True, text=True, timeout=5, check=True,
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


def _fmt(value: float | None, digits: int = 3) -> str:
    return "n/a" if value is None else f"{value:.{digits}g}"


def _cell(s: Interval) -> str:
    """``mean [ci]`` plus the seed range when there are several seeds."""
    text = f"{_fmt(s.mean)} [{_fmt(s.ci_low)}, {_fmt(s.ci_high)}]"
    if s.seed_low is not None and s.seed_high is not None and s.seed_high != s.seed_low:
        text += f" seeds {_fmt(s.seed_low)}-{_fmt(s.seed_high)}"
    return text


def _label(key: str) -> str:
    return "up to each drop's end of task (first two-point contact)" if key == TO_END else (
        f"h = {key[1:]} steps"
    )


def _load(params: Params, data_dir: Path, entry: str) -> SystemContext | str:
    try:
        data = a.read_trajectories(a.trajectories_path(data_dir, entry), entry)
    except ArtefactError as exc:
        return f"no trajectories: {exc}"
    rbf = {}
    for model in params.top.rbf_models:
        try:
            rbf[model] = a.read_rbf(a.rbf_path(data_dir, entry, model), entry, model)
        except ArtefactError:
            pass
    metrics_file = a.metrics_path(data_dir, entry)
    results: list[ModelResults] = []
    summary: Metrics | None = None
    t = data.val.t[:: params.stride(entry)]
    if metrics_file.is_file():
        try:
            summary = load_metrics(metrics_file)
            ev = a.read_eval(a.eval_path(data_dir, entry), entry)
        except (OSError, ValueError, ArtefactError) as exc:
            return f"evaluation unreadable ({exc}); rerun koop evaluate --system {entry}"
        if ev.attrs["inputs"].get("trajectories") != data.fingerprint:
            return f"evaluation is stale (other data); rerun koop evaluate --system {entry}"
        stale = _stale_params(params, entry, summary, ev.attrs)
        if stale:
            return f"evaluation is stale ({stale}); rerun koop evaluate --system {entry}"
        t = ev.t
        for model, block in summary.models.items():
            node = ev.models.get(model, {})
            eig = None
            if "eig_real" in node:
                eig = node["eig_real"] + 1j * node["eig_imag"]
            results.append(ModelResults(
                model, block, _read_csv(a.plots_path(data_dir, entry, model)),
                np.asarray(node.get("x_pred"), dtype=np.float64), eig,
                _read_csv(a.history_path(data_dir, entry, model)),
            ))
    return SystemContext(entry, params.module(entry), data, rbf, results, summary, t, params)


def _stale_params(params: Params, entry: str, summary: Metrics, attrs: dict) -> str:
    """Why the evaluation was made with other params than params.yaml holds ("" if not):
    its ``evaluate`` block (eval.zarr's ``params`` attr, else metrics.json's
    ``params_evaluate``), seed (the bootstrap's), stride or model list."""
    current = dump(params.evaluate)
    recorded = attrs.get("params", dump(summary.params_evaluate))
    if recorded != current:
        return f"made with evaluate params {recorded}, params.yaml holds {current}"
    if "seed" in attrs and attrs["seed"] != params.seed:
        return f"made with seed {attrs['seed']}, params.yaml holds seed {params.seed}"
    stride = params.stride(entry)
    if attrs.get("stride") != stride:
        return (f"made at stride {attrs.get('stride')}, params.yaml holds "
                f"train.{entry}.stride={stride}")
    if list(attrs.get("models", [])) != list(params.all_models):
        return (f"made for models {list(attrs.get('models', []))}, params.yaml lists "
                f"{list(params.all_models)}")
    return ""


def _headline(doc: Document, ctx: SystemContext) -> None:
    s = ctx.summary
    assert s is not None
    keys = s.horizons
    pose = s.pose_states
    units = ctx.results[0].metrics.pose_units
    doc.paragraph(
        f"Pose ({', '.join(pose)}) normalised RMS error over prediction steps 1..h, each state "
        f"divided by its training standard deviation, stopping at each drop's end of task "
        f"(steps {s.eval_end_steps.min}-{s.eval_end_steps.max}, median "
        f"{s.eval_end_steps.median:g}, model step {s.dt_model * 1e3:g} ms); mean "
        f"over {s.n_val} validation drops with its {s.confidence:.0%} Student-t interval "
        "over drops and, for models trained with several seeds, the range of the per-seed "
        "means."
    )
    rows = []
    for r in ctx.results:
        m = r.metrics
        rows.append([r.name, m.role, m.n_lift or "-", m.n_members,
                     *(_cell(m.pose_nrmse[k]) for k in keys)])
    doc.table(["model", "role", "lifted dim", "seeds", *(_label(k) for k in keys)], rows)
    doc.paragraph(
        "Pose RMS error in physical units up to each drop's end of task, and the full-state "
        "normalised RMSE (velocities included) as a secondary figure."
    )
    doc.table(
        ["model", *(f"{p} ({units[p]})" for p in pose), f"full state, {_label(TO_END)}"],
        [[r.name, *(_cell(r.metrics.pose_rmse[p]) for p in pose),
          _cell(r.metrics.nrmse[TO_END])] for r in ctx.results],
    )


def _comparisons(doc: Document, ctx: SystemContext) -> None:
    assert ctx.summary is not None
    comps = ctx.summary.comparisons
    horizons = ctx.summary.horizons
    names = [r.name for r in ctx.results]
    koopman = [n for n in names if MODELS[n].role == "koopman"]
    doc.heading("Paired differences (same drops)", 3)
    doc.paragraph(
        "Each row: the mean over drops of (error of a - error of b), per-drop errors averaged "
        "over seeds first, with its paired Student-t and bootstrap intervals. A pair is "
        "separated only if both intervals exclude 0 and every seed pair agrees on the sign."
    )
    rows = []
    for rec in comps[TO_END]:
        rows.append([rec.model_a, rec.model_b, _fmt(rec.mean),
                     f"[{_fmt(rec.t_low)}, {_fmt(rec.t_high)}]",
                     f"[{_fmt(rec.boot_low)}, {_fmt(rec.boot_high)}]",
                     _verdict(rec)])
    doc.table(["a", "b", f"mean a - b, {_label(TO_END)}", "t interval", "bootstrap",
               "verdict"], rows)
    if all(n in names for n in ("combined", "dkn", "rbf")):
        for key in horizons:
            doc.paragraph(claim_sentence(comps[key], _label(key)))
    yard = [n for n in names if MODELS[n].role == "yardstick"]
    doc.paragraph("The Koopman models against the yardsticks, horizon by horizon:")
    for key in horizons:
        text = pair_sentence(comps[key], koopman, yard, _label(key))
        if text:
            doc.paragraph(text)


def _verdict(rec: Comparison) -> str:
    if not rec.separated:
        return "not separated"
    sign = "<" if (rec.mean or 0.0) < 0 else ">"
    return f"{rec.model_a} {sign} {rec.model_b}"


def _phases(doc: Document, ctx: SystemContext) -> None:
    phases = {r.name: {k: v.nrmse for k, v in r.metrics.phases.items()}
              for r in ctx.results}
    names = sorted({p for v in phases.values() for p in v})
    if not names:
        return
    doc.heading("Error by phase (full state, normalised)", 3)
    doc.table(["model", *names], [[m, *(_fmt(v.get(p)) for p in names)]
                                  for m, v in phases.items()])
    if "free_flight" in names and "freeze" in phases:
        ref = phases["freeze"].get("free_flight")
        worse = [m for m, v in phases.items() if MODELS[m].role == "koopman"
                 and ref is not None and (v.get("free_flight") or np.inf) >= ref]
        doc.paragraph(
            "Over free-flight samples every Koopman model is below freeze at x0."
            if not worse else
            f"Over free-flight samples these Koopman models are not below freeze at x0 "
            f"({_fmt(ref)}): {', '.join(worse)}."
        )


def _inputs_paragraph(doc: Document, ctx: SystemContext) -> None:
    """What the inputs were and which models used them (EDMDc / a learned B)."""
    exc = ctx.data.attrs["params"].get("excitation") or {}
    units = ctx.data.attrs.get("input_units", [])
    bounds = ", ".join(
        f"|{n}| <= {b:g} {u}" for n, b, u in
        zip(ctx.summary.inputs, exc.get("u_max", []), units, strict=False)
    )
    with_b = [r.name for r in ctx.results if r.metrics.n_input]
    without = [r.name for r in ctx.results if not r.metrics.n_input]
    hold = exc.get("hold_range", ["?", "?"])
    doc.paragraph(
        f"Every trajectory of this entry is driven by a random piecewise-constant input "
        f"({bounds}; levels held {hold[0]}-{hold[1]} s), recorded as u and replayed in every "
        f"rollout: z_(t+1) = K z_t + B u_t. Models with a B (EDMDc on their dictionary; the "
        f"deep models learn B with their lift in eq. (4), and with refit on, as here by "
        f"default, [K B] is refitted by least squares on the learned lift): "
        f"{', '.join(with_b) or 'none'}. Models that ignore the input (what knowing it is "
        f"worth): {', '.join(without) or 'none'}."
    )


def _entry_section(doc: Document, ctx: SystemContext) -> None:
    section = SYSTEM_SECTIONS.get(ctx.module)
    if section is not None:
        section(doc, ctx)
    if not ctx.results:
        doc.paragraph("No evaluated models for this entry yet.")
        return
    doc.heading("Prediction error (Fig. 7)", 3)
    s = ctx.summary
    assert s is not None
    if s.inputs:
        _inputs_paragraph(doc, ctx)
    units = ctx.results[0].metrics.pose_units
    panels = [(f"err_{p}", f"{p} error ({units[p]})") for p in s.pose_states]
    panels.append(("pose_nrmse", "pose normalised RMS (-)"))
    doc.figure(
        figs.pose_error_curves({r.name: r.curves for r in ctx.results}, panels, s.dt_model,
                               s.confidence, ctx.entry),
        f"{ctx.entry}: pose error per prediction step in physical units and its normalised "
        "RMS, mean over the drops still before their end of task (first two-point contact), "
        "with the confidence band; yardsticks dashed (Fig. 7).",
    )
    _headline(doc, ctx)
    _comparisons(doc, ctx)
    _phases(doc, ctx)
    spectra = {r.name: r.eigenvalues for r in ctx.results
               if r.eigenvalues is not None and MODELS[r.name].role == "koopman"}
    if spectra:
        doc.heading("Spectra", 3)
        doc.figure(figs.eigenvalues(spectra, ctx.entry),
                   f"{ctx.entry}: eigenvalues of each model's K (first seed) and the unit circle.")
    histories = {r.name: r.history for r in ctx.results if r.history.get("epoch") is not None
                 and r.history["epoch"].size}
    if histories:
        doc.figure(figs.training_history(histories, f"{ctx.entry}: training"),
                   f"{ctx.entry}: per-epoch multi-step training and validation loss.")


def _sweeps(doc: Document, data_dir: Path) -> None:
    """The "Sweeps" section, if ``koop sweep-report`` left summaries in data/sweeps/."""
    from koopcli.sweep import SWEEPS_DIR, read_summaries

    try:
        summaries = read_summaries(data_dir / SWEEPS_DIR.relative_to("data"))
    except KoopError as exc:  # the report shows what exists; a bad summary is said, not fatal
        doc.heading("Sweeps")
        doc.paragraph(f"A sweep summary could not be read: {exc}")
        return
    if summaries:
        sweep_section(doc, summaries)


def run(params: Params, data_dir: Path, out_dir: Path) -> list[Path]:
    doc = Document("koop study report: Koopman models of contact-rich dynamics")
    doc.paragraph(
        f"Made by {_code_version()} from params hash {fingerprint(params.dump())}. Entries: "
        f"{', '.join(f'{k} ({v})' for k, v in params.systems.items())}; models: "
        + "; ".join(f"{n} ({MODELS[n].role}: {MODELS[n].description})"
                    for n in params.all_models) + "."
    )
    for entry in params.systems:
        doc.heading(f"Study entry: {entry} (system {params.module(entry)})")
        loaded = _load(params, data_dir, entry)
        if isinstance(loaded, str):
            doc.paragraph(loaded)
        else:
            _entry_section(doc, loaded)
        if entry in params.top.control:
            control_section(doc, params, data_dir, entry)
    _sweeps(doc, data_dir)
    html_path, md_path = out_dir / "report.html", out_dir / "report.md"
    write_file_atomic(html_path, doc.to_html())
    write_file_atomic(md_path, doc.to_markdown())
    return [html_path, md_path]
