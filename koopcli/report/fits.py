"""How the fits went: one-step vs multi-step fits per dictionary (``ModelSpec.refines``),
and the learning curves with the epoch each fit stopped at and why.

``fit_info`` (stop reason, stopped and best epoch per member) is read from the model
artefact's attributes (``data/<entry>/models/<model>.zarr``, through ``koopcli.io``) when its
fingerprint is the one the evaluation used; otherwise from the history CSV, where the
stopped epoch is the last row and the best epoch the row of least validation loss.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from koopcli.errors import KoopError
from koopcli.io.artefacts import model_path
from koopcli.io.store import open_group
from koopcli.metrics_schema import TO_END, Metrics
from koopcli.models import MODELS, multistep_name
from koopcli.report import figures as figs
from koopcli.report.context import SystemContext
from koopcli.report.document import Document
from koopcli.report.measured import interval_cell, steps
from koopcli.report.summary import difference_cells


def refinements(names: list[str]) -> list[tuple[str, str]]:
    """``(base, refined)`` for every multi-step model in ``names`` whose registry entry
    refines a base also in ``names`` (from ``ModelSpec.refines``; the bilinear forms, which
    also start from a base, have their own section)."""
    return [(MODELS[m].refines, m) for m in names  # type: ignore[misc]
            if m in MODELS and MODELS[m].refines is not None and MODELS[m].refines in names
            and m == multistep_name(MODELS[m].refines)]


def multistep_rows(summary: Metrics) -> tuple[list[str], list[list[object]]]:
    """Header and one row per (base, refined) pair and use: from rest (to the end of the
    task) and from measured states at every horizon, each model's interval and the paired
    ``refined - base`` with its verdict."""
    names = list(summary.models)
    ms = summary.measured
    uses: list[tuple[str, Any, Any]] = [
        ("from rest, to end", lambda m: summary.models[m].pose_nrmse[TO_END],
         summary.comparisons.get(TO_END, []))]
    for h in sorted(ms.horizons, key=steps) if ms.horizons else []:
        uses.append((f"measured, h = {steps(h)}", lambda m, h=h: ms.models[m].pose_nrmse[h],
                     ms.comparisons.get(h, [])))
    rows: list[list[object]] = []
    for base, refined in refinements(names):
        for label, interval, comparisons in uses:
            try:
                one, multi = interval(base), interval(refined)
            except KeyError:
                continue
            rows.append([base, refined, label, interval_cell(one), interval_cell(multi),
                         *difference_cells(comparisons, refined, base)])
    header = ["one-step", "multi-step", "use", "one-step fit", "multi-step fit",
              "multi-step - one-step", "verdict"]
    return header, rows


def multistep_section(doc: Document, summary: Metrics) -> str | None:
    header, rows = multistep_rows(summary)
    if not rows:
        return None
    anchor = doc.heading("One-step vs multi-step fits, per dictionary", 3)
    doc.paragraph(
        "Each multi-step model (<model>_ms) keeps its one-step fit's lift and C and refits K "
        "(and B) in modal form, K = P D P^-1 with every eigenvalue inside the unit circle by "
        "construction, on rollouts of the training windows: from each window's first state "
        "to its end and from states drawn along it at the measured-state horizons, each term "
        "relative to the one-step fit's. "
        "Early stopping on held-out training drops keeps the best iterate that is worse than "
        "the one-step fit on none of those terms, so a refinement that found nothing better "
        "returns its base unchanged. Per dictionary and use: each model's pose nRMSE, mean "
        f"[{summary.confidence:.0%} interval], and the paired difference multi-step minus "
        "one-step on the same drops with its verdict (negative: the refinement helps)."
    )
    doc.table(header, rows)
    return anchor


@dataclass(frozen=True)
class MemberFit:
    member: int
    stop_reason: str
    stopped_epoch: int | None
    best_epoch: int | None
    last_epoch: int | None
    best_val_loss: float | None
    source: str


def split_members(history: dict[str, np.ndarray]) -> dict[int, dict[str, np.ndarray]]:
    """A history CSV's columns split by its ``member`` column (no column: member 0)."""
    if "epoch" not in history or not history["epoch"].size:
        return {}
    member = history.get("member", np.zeros(history["epoch"].size))
    return {int(k): {c: v[member == k] for c, v in history.items() if c != "member"}
            for k in np.unique(member)}


WATCHED = "val_refit_nrmse"
"""The history column of a deep fit's early-stopping monitor (the refitted model's
validation rollout NRMSE); NaN throughout when the fit watched its eq. (4) loss."""


def watched_column(h: dict[str, np.ndarray]) -> str:
    """The column early stopping watched: ``WATCHED`` where recorded, else ``val_loss``."""
    col = h.get(WATCHED)
    return WATCHED if col is not None and np.isfinite(col).any() else "val_loss"


def _from_csv(member: int, h: dict[str, np.ndarray]) -> MemberFit:
    loss = h.get(watched_column(h))
    epoch = h["epoch"]
    best = None
    if loss is not None and np.isfinite(loss).any():
        best = int(epoch[int(np.nanargmin(np.where(np.isfinite(loss), loss, np.nan)))])
    return MemberFit(member, "not recorded (history CSV)", int(epoch[-1]), best, int(epoch[-1]),
                     None if loss is None or not np.isfinite(loss).any()
                     else float(np.nanmin(loss)), "history CSV")


def read_fit_info(data_dir: Path, entry: str, model: str, fingerprint: str
                  ) -> list[dict[str, Any]] | str:
    """The model artefact's ``fit_info`` (one dict per member), or why it is not used."""
    try:
        attrs = open_group(model_path(data_dir, entry, model), "model",
                           f"`koop train --system {entry} --model {model}`").attrs
    except KoopError as exc:
        return f"model artefact unreadable ({exc})"
    if attrs.get("fingerprint") != fingerprint:
        return "model artefact differs from the evaluated one"
    info = attrs.get("fit_info")
    if not isinstance(info, list) or not all(isinstance(i, dict) for i in info):
        return "model artefact records no fit_info"
    return info


def member_fits(history: dict[str, np.ndarray], info: list[dict[str, Any]] | str
                ) -> list[MemberFit]:
    """Per member: how its fit stopped, from ``fit_info`` if given, else from the CSV."""
    members = split_members(history)
    fits = []
    for k in sorted(set(members) | (set(range(len(info))) if isinstance(info, list) else set())):
        h = members.get(k)
        last = int(h["epoch"][-1]) if h is not None else None
        if isinstance(info, list) and k < len(info) and "stop_reason" in info[k]:
            i = info[k]
            fits.append(MemberFit(k, str(i["stop_reason"]), i.get("stopped_epoch"),
                                  i.get("best_epoch"), last, i.get("best_val_loss"),
                                  "model artefact"))
        elif h is not None:
            fits.append(_from_csv(k, h))
    return fits


def learning_section(doc: Document, ctx: SystemContext, data_dir: Path) -> str | None:
    """Learning curves (validation loss per epoch per member, a star at the best epoch) and
    the table of where and why each fit stopped, for every model with a validation history
    (the deep models and the multi-step refinements)."""
    assert ctx.summary is not None
    curves, best, rows, notes, ylabels = {}, {}, [], [], {}
    for r in ctx.results:
        members = split_members(r.history)
        if not members or not all("val_loss" in h for h in members.values()):
            continue
        info = read_fit_info(data_dir, ctx.entry, r.name, r.metrics.model_fingerprint)
        if isinstance(info, str):
            notes.append(f"{r.name}: {info}, so read from the history CSV")
        fits = member_fits(r.history, info)
        curves[r.name] = {k: (h["epoch"], h[watched_column(h)]) for k, h in members.items()}
        if all(watched_column(h) == WATCHED for h in members.values()):
            ylabels[r.name] = "refitted model: validation rollout NRMSE"
        best[r.name] = {f.member: f.best_epoch for f in fits}
        rows += [[r.name, f.member, f.stop_reason, f.stopped_epoch, f.best_epoch,
                  f.last_epoch, f.best_val_loss, f.source] for f in fits]
    if not curves:
        return None
    anchor = doc.heading("Learning curves and where each fit stopped", 3)
    doc.figure(
        figs.learning_curves(curves, best, f"{ctx.entry}: what early stopping watched",
                             ylabels),
        f"{ctx.entry}: per epoch of each member of a deep model, what its early stopping "
        "watched: the validation rollout NRMSE (from each held-out training drop's first "
        "state over its task window) of the model that would be exported at that epoch, K "
        "(and B) refitted by least squares on the epoch's lift (or the eq. (4) validation "
        "loss, where the panel says so); per iteration of a multi-step refinement, its "
        "multi-step rollout loss. The star marks the best epoch, whose state is the fitted "
        "model.",
    )
    doc.paragraph(
        "Why each fit stopped: patience (the watched validation score stopped improving), "
        "max_epochs "
        "or max_iters (the budget ran out: the loss may still have been falling), diverged "
        "(the best state before it is kept). Stop reason and epochs come from the model "
        "artefact's fit_info; the last epoch is the history CSV's last row."
        + (" " + "; ".join(notes) + "." if notes else "")
    )
    doc.table(["model", "member", "stop reason", "stopped epoch", "best epoch",
               "last epoch in history", "best watched score", "source"], rows)
    return anchor
