"""Paired comparisons of controllers' successes on the same held-out tasks.

Two controllers run on the same starts, so each task pairs them: the exact McNemar test
(:func:`koopcli.stats.exact_mcnemar`) reads only the tasks where exactly one of them
succeeds. The headline is a small family declared before looking at the numbers, Holm-
corrected (:func:`koopcli.stats.holm_adjust`):

* every Koopman MPC against the task's planner on the true model (the ceiling);
* every Koopman MPC against the best baseline (the passive or feedback controller with the
  most successes on every held-out task);
* every Koopman MPC on a yardstick model (``dmd``: no lift) against the Koopman MPC on a
  lifted model with the most successes: does the lift matter.

Every pair of controllers is also tested, Holm-corrected as its own family and marked
exploratory: secondary evidence, not verdicts.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

VERDICTS = ("a succeeds more", "b succeeds more", "not separated", "same outcomes")
"""``same outcomes``: no discordant task; the others at ``p_holm < 1 - confidence``."""

CONTRASTS = ("vs ceiling", "vs best baseline", "yardstick vs best lifted", "pair")


@dataclass(frozen=True)
class Entrant:
    """A controller as the comparisons see it: its role, the model it plans with (``None``:
    none) and that model's study role (``"koopman"`` lifted, ``"yardstick"``), and its
    success on each held-out task it ran (task index -> bool)."""

    role: str
    model: str | None
    model_role: str | None
    success: Mapping[int, bool]


def _pair(a: str, b: str, contrast: str, entrants: Mapping[str, Entrant]) -> dict[str, Any]:
    from koopcli.stats import exact_mcnemar

    sa, sb = entrants[a].success, entrants[b].success
    shared = sorted(set(sa) & set(sb))
    test = exact_mcnemar([sa[i] for i in shared], [sb[i] for i in shared])
    return {"a": a, "b": b, "contrast": contrast, **test}


def _best(names: Sequence[str], entrants: Mapping[str, Entrant]) -> str | None:
    """The name with the most successes (the first of a tie), or ``None``."""
    if not names:
        return None
    return max(names, key=lambda n: (sum(entrants[n].success.values()), -names.index(n)))


def declared_pairs(order: Sequence[str], entrants: Mapping[str, Entrant]
                   ) -> list[tuple[str, str, str]]:
    """The headline family ``(a, b, contrast)`` (module docstring), in ``order``."""
    mpcs = [n for n in order if entrants[n].role == "model"]
    ceiling = [n for n in order if entrants[n].role == "ceiling"]
    baseline = _best([n for n in order if entrants[n].role in ("passive", "feedback")],
                     entrants)
    lifted = _best([n for n in mpcs if entrants[n].model_role == "koopman"], entrants)
    pairs: list[tuple[str, str, str]] = []
    for name in mpcs:
        pairs += [(name, c, "vs ceiling") for c in ceiling]
        if baseline is not None:
            pairs.append((name, baseline, "vs best baseline"))
    if lifted is not None:
        pairs += [(n, lifted, "yardstick vs best lifted") for n in mpcs
                  if entrants[n].model_role == "yardstick"]
    return pairs


def _verdict(test: dict[str, Any], alpha: float) -> str:
    if test["b01"] + test["b10"] == 0:
        return "same outcomes"
    if not test["p_holm"] < alpha:
        return "not separated"
    return "a succeeds more" if test["b10"] > test["b01"] else "b succeeds more"


def _family(tests: list[dict[str, Any]], alpha: float, exploratory: bool) -> list[dict[str, Any]]:
    from koopcli.stats import holm_adjust

    adjusted = holm_adjust([t["p_value"] for t in tests])
    out = []
    for t, q in zip(tests, adjusted, strict=True):
        t = {**t, "p_holm": float(q), "family_size": len(tests), "exploratory": exploratory}
        out.append({**t, "verdict": _verdict(t, alpha)})
    return out


def compare(order: Sequence[str], entrants: Mapping[str, Entrant], confidence: float
            ) -> dict[str, Any]:
    """The declared family and every pair, each Holm-corrected, at level ``confidence``
    (a pair is separated at ``p_holm < 1 - confidence``). JSON-plain."""
    alpha = 1.0 - confidence
    family = [_pair(a, b, c, entrants) for a, b, c in declared_pairs(order, entrants)]
    every = [_pair(a, b, "pair", entrants) for i, a in enumerate(order) for b in order[i + 1:]]
    return {
        "test": "exact McNemar, two-sided, on the tasks both ran; Holm within each family",
        "confidence": confidence,
        "family": _family(family, alpha, exploratory=False),
        "all_pairs": _family(every, alpha, exploratory=True),
    }


def entrant(role: str, model: str | None, model_role: str | None, tasks: np.ndarray,
            success: Sequence[bool]) -> Entrant:
    """An :class:`Entrant` from the task indices a controller ran and its successes."""
    return Entrant(role, model, model_role,
                   {int(i): bool(s) for i, s in zip(tasks, success, strict=True)})
