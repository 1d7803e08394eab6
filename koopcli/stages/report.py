"""Stage ``report``: one self-contained HTML report and a Markdown summary.

Built from whatever artefacts exist: an entry not evaluated yet is listed as missing, not
a crash; with no entry evaluated at all there is nothing to report, and the stage says what
to run. Every figure comes from the pipeline's own artefacts; colours, roles and sections
come from the registries, so no model is named here.

Provenance: the report names the digests of the code and params it was built from, the
sha256 of the report family's ``data/code/report.json`` and of the report slice
``data/params/report.json`` (the files DVC reruns this stage on), not a git commit, which a
cached stage would leave stale. It shows only the sweeps of the study's entries.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from koopcli import __version__
from koopcli.errors import ArtefactError, KoopError
from koopcli.io import artefacts as a
from koopcli.io.store import write_file_atomic
from koopcli.metrics_schema import TO_END, Interval, Metrics, load_metrics
from koopcli.models import MODELS, yardstick
from koopcli.params import Params, dump
from koopcli.report import (
    DEFAULT_WINDOW,
    SYSTEM_SECTIONS,
    SYSTEM_WINDOWS,
    ModelResults,
    SystemContext,
)
from koopcli.report import figures as figs
from koopcli.report.bilinear import bilinear_section
from koopcli.report.control import control_section
from koopcli.report.document import Document
from koopcli.report.fits import learning_section, multistep_section
from koopcli.report.measured import interval_cell, measured_section
from koopcli.report.overview import Evidence, overview
from koopcli.report.pairwise import pairwise_section, rule_paragraph
from koopcli.report.sweep import sweep_section
from koopcli.stages.contract import takes_params

PARAMS_KEYS = ("seed", "report", "systems", "models", "rbf_models", "multistep", "bilinear",
               "evaluate", "train", "control")
"""The params keys ``run`` reads (``koopcli.stages.contract``): the report settings, the
study's lists, and the evaluation, training and control blocks (staleness, labels)."""

DIGEST_CHARS = 12
"""Hex characters of a shortened sha256 digest in the report."""


def digest_line(data_dir: Path) -> str:
    """The code and params digests the report is built from: sha256 of the report family's
    code file and of the report's params slice, shortened, or what to run when missing."""
    parts = []
    for what, path, command in (
        ("code", a.code_dir(data_dir) / "report.json", "koop digest-code"),
        ("params", a.params_dir(data_dir) / "report.json", "koop digest-params"),
    ):
        try:
            digest = hashlib.sha256(path.read_bytes()).hexdigest()[:DIGEST_CHARS]
        except OSError:
            parts.append(f"{what} digest unknown ({path.parent.name}/{path.name} missing; "
                         f"run `{command}`)")
            continue
        parts.append(f"{what} {digest} ({path.parent.name}/{path.name})")
    return f"koopcli {__version__}, " + ", ".join(parts)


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
    """``mean [ci]``, the seed range when there are several seeds, and the drops on which
    the model diverged (scored as failures) when there are any."""
    return interval_cell(s)


def window(ctx: SystemContext) -> str:
    """Where this entry's scored window ends, in words (from its system's report module and
    the entry's params)."""
    words = SYSTEM_WINDOWS.get(ctx.module)
    return DEFAULT_WINDOW if words is None else words(ctx.data.attrs["params"])


def _label(key: str, end: str = DEFAULT_WINDOW) -> str:
    return f"up to each drop's end of task ({end})" if key == TO_END else (
        f"h = {key[1:]} steps"
    )


def short_label(key: str) -> str:
    """A from-rest horizon in a few words (the window is said once, in the headline)."""
    return "to the end of the task" if key == TO_END else f"h = {key[1:]} steps"


def _covered(s: Metrics, key: str, end: str) -> str:
    """A from-rest horizon's column label with the drops it covers in full."""
    short = "to end" if key == TO_END else key
    return f"{short} ({s.horizon_coverage[key]} of {s.n_val} drops)" + (
        f", up to {end}" if key == TO_END else "")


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
    if list(attrs.get("models", [])) != list(params.models_of(entry)):
        return (f"made for models {list(attrs.get('models', []))}, params.yaml lists "
                f"{list(params.models_of(entry))}")
    return ""


def _headline(doc: Document, ctx: SystemContext) -> str:
    s = ctx.summary
    assert s is not None
    keys = s.horizons
    pose = s.pose_states
    units = ctx.results[0].metrics.pose_units
    end = window(ctx)
    doc.paragraph(
        f"Pose ({', '.join(pose)}) normalised RMS error over prediction steps 1..h from each "
        f"drop's first state, each state divided by its training standard deviation, stopping "
        f"at each drop's end of task, {end} (steps {s.eval_end_steps.min}-"
        f"{s.eval_end_steps.max}, median {s.eval_end_steps.median:g}, model step "
        f"{s.dt_model * 1e3:g} ms); mean over {s.n_val} validation drops with its "
        f"{s.confidence:.0%} Student-t interval over drops and, for models trained with "
        "several seeds, the range of the per-seed means. Beside each horizon: the drops it "
        "covers in full (a drop whose window is shorter is scored up to its end). A model "
        "that diverged on some drops says so beside its mean (those drops are scored in the "
        "comparisons as failures)."
    )
    rows = []
    for r in ctx.results:
        m = r.metrics
        rows.append([r.name, m.role, m.n_lift or "-", m.n_members,
                     *(_cell(m.pose_nrmse[k]) for k in keys)])
    anchor = doc.heading("From rest: error by horizon", 4)
    doc.table(["model", "role", "lifted dim", "seeds", *(_covered(s, k, end) for k in keys)],
              rows)
    doc.paragraph(
        "Pose RMS error in physical units up to each drop's end of task (intervals as the "
        "normalised headline's: diverged drops scored as failures, over seeds and drops with "
        "several seeds), and the full-state normalised RMSE (velocities included) as a "
        "secondary figure."
    )
    doc.table(
        ["model", *(f"{p} ({units[p]})" for p in pose), "full state, to the end of the task"],
        [[r.name, *(_cell((r.metrics.pose_error or r.metrics.pose_rmse)[p]) for p in pose),
          _cell(r.metrics.nrmse[TO_END])] for r in ctx.results],
    )
    return anchor


def _comparisons(doc: Document, ctx: SystemContext) -> str:
    """The from-rest paired differences: the rule, the matrix, the primary prose."""
    s = ctx.summary
    assert s is not None
    doc.heading("Paired differences (same drops)", 3)
    doc.paragraph(rule_paragraph(s.confidence))
    return pairwise_section(
        doc, "Paired differences from rest", s.comparisons,
        {r.name: r.metrics.pose_nrmse for r in ctx.results}, short_label,
        f"{ctx.entry}: from rest", TO_END,
    )


def _phases(doc: Document, ctx: SystemContext) -> None:
    phases = {r.name: {k: v.nrmse for k, v in r.metrics.phases.items()}
              for r in ctx.results}
    names = sorted({p for v in phases.values() for p in v})
    if not names:
        return
    doc.heading("Error by phase (full state, normalised)", 3)
    doc.table(["model", *names], [[m, *(_fmt(v.get(p)) for p in names)]
                                  for m, v in phases.items()])
    hold = yardstick("hold")  # the state held (x_t = x_0)
    if "free_flight" in names and hold in phases:
        ref = phases[hold].get("free_flight")
        worse = [m for m, v in phases.items() if MODELS[m].role == "koopman"
                 and ref is not None and (v.get("free_flight") or np.inf) >= ref]
        doc.paragraph(
            f"Over free-flight samples every Koopman model is below {hold} at x0."
            if not worse else
            f"Over free-flight samples these Koopman models are not below {hold} at x0 "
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


def _entry_section(doc: Document, ctx: SystemContext, data_dir: Path) -> Evidence:
    evidence = Evidence(ctx)
    section = SYSTEM_SECTIONS.get(ctx.module)
    if section is not None:
        index = len(doc.blocks)
        section(doc, ctx)
        for anchor in doc.anchors_since(index):
            if anchor.startswith("outcomes"):
                evidence.anchors["outcomes"] = anchor
    if not ctx.results:
        doc.paragraph("No evaluated models for this entry yet.")
        return evidence
    evidence.anchors["rest"] = doc.heading("Prediction error from rest (Fig. 7)", 3)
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
        f"RMS, mean over the drops still before their end of task ({window(ctx)}), "
        "with the confidence band; yardsticks dashed (Fig. 7).",
    )
    evidence.anchors["rest_table"] = _headline(doc, ctx)
    evidence.anchors["rest_pairs"] = _comparisons(doc, ctx)
    evidence.anchors.update(
        {f"measured_{k}": v for k, v in measured_section(doc, s, ctx.entry, window(ctx)).items()})
    ms_anchor = multistep_section(doc, s)
    if ms_anchor:
        evidence.anchors["multistep"] = ms_anchor
    bl_anchor = bilinear_section(doc, s)
    if bl_anchor:
        evidence.anchors["bilinear"] = bl_anchor
    learning = learning_section(doc, ctx, data_dir)
    if learning:
        evidence.anchors["learning"] = learning
    _phases(doc, ctx)
    spectra = {r.name: r.eigenvalues for r in ctx.results
               if r.eigenvalues is not None and MODELS[r.name].role == "koopman"}
    if spectra:
        doc.heading("Spectra", 3)
        doc.figure(figs.eigenvalues(spectra, ctx.entry),
                   f"{ctx.entry}: eigenvalues of each model's K (first seed) and the unit circle.")
    return evidence


def _sweeps(doc: Document, data_dir: Path, entries: list[str]) -> None:
    """The "Sweeps" section, if ``koop sweep-report`` left summaries of the study's
    ``entries`` in data/sweeps/ (a sweep of an entry this study has not is left out)."""
    from koopcli.sweep import SWEEPS_DIR, read_summaries

    try:
        summaries = read_summaries(data_dir / SWEEPS_DIR.relative_to("data"))
    except KoopError as exc:  # the report shows what exists; a bad summary is said, not fatal
        doc.heading("Sweeps")
        doc.paragraph(f"A sweep summary could not be read: {exc}")
        return
    ours = [s for s in summaries if s.entry in entries]
    if ours:
        sweep_section(doc, ours)


def nothing_evaluated(params: Params, data_dir: Path,
                      loaded: dict[str, SystemContext | str]) -> KoopError:
    """The error of a report with no evaluated entry: why each entry has nothing, and what
    to run."""
    first = next(iter(params.systems))
    where = "" if data_dir == Path("data") else f" --data-dir {data_dir}"
    why = "; ".join(f"{entry}: {v.split(':')[0] if isinstance(v, str) else 'not evaluated'}"
                    for entry, v in loaded.items())
    return KoopError(
        f"nothing to report in {data_dir}: no entry of the study is evaluated ({why}); run "
        f"`koop evaluate --system {first}{where}` (after simulate and train) for each entry, "
        "or `dvc repro` for the whole study"
    )


@takes_params(PARAMS_KEYS)
def run(params: Params, data_dir: Path, out_dir: Path) -> list[Path]:
    loaded_entries = {entry: _load(params, data_dir, entry) for entry in params.systems}
    if not any(isinstance(v, SystemContext) and v.summary is not None
               for v in loaded_entries.values()):
        raise nothing_evaluated(params, data_dir, loaded_entries)
    doc = Document("koop study report: Koopman models of contact-rich dynamics")
    models = list(dict.fromkeys(m for e in params.systems for m in params.models_of(e)))
    doc.paragraph(f"Built by {digest_line(data_dir)}.")
    top = len(doc.blocks)
    evidence: list[Evidence] = []
    controls: dict[str, str] = {}
    for entry, loaded in loaded_entries.items():
        doc.heading(f"Study entry: {entry} (system {params.module(entry)})")
        if isinstance(loaded, str):
            doc.paragraph(loaded)
        else:
            evidence.append(_entry_section(doc, loaded, data_dir))
        for name in params.top.control:  # each control block on this entry, in order
            if params.control_entry(name) != entry:
                continue
            index = len(doc.blocks)
            control_section(doc, params, data_dir, name)
            for anchor in doc.anchors_since(index)[:1]:
                controls[name] = anchor
    _sweeps(doc, data_dir, list(params.systems))
    doc.heading("Models of the study", anchor="models")
    doc.paragraph(f"Entries: {', '.join(f'{k} (system {v})' for k, v in params.systems.items())}"
                  f"; {len(models)} models.")
    doc.table(["model", "role", "what it is"],
              [[n, MODELS[n].role, MODELS[n].description] for n in models])
    doc.insert(top, overview(evidence, controls, data_dir, doc.anchors))
    html_path, md_path = out_dir / "report.html", out_dir / "report.md"
    write_file_atomic(html_path, doc.to_html())
    write_file_atomic(md_path, doc.to_markdown())
    return [html_path, md_path]
