"""The report's generated sentences: which model is best at which horizon."""

from __future__ import annotations

from typing import Any


def _overlaps(a: dict[str, Any], b: dict[str, Any]) -> bool:
    if None in (a["ci_low"], a["ci_high"], b["ci_low"], b["ci_high"]):
        return True
    return a["ci_low"] <= b["ci_high"] and b["ci_low"] <= a["ci_high"]


def best_model_paragraph(metrics: dict[str, dict[str, Any]]) -> str:
    """One sentence per horizon naming the best model and whether its CI overlaps the next."""
    horizons = sorted({int(h) for m in metrics.values() for h in m["horizons"]})
    sentences = []
    for h in horizons:
        scored = [
            (m["horizons"][str(h)]["nrmse"], name, m["horizons"][str(h)])
            for name, m in metrics.items()
            if str(h) in m["horizons"] and m["horizons"][str(h)]["nrmse"] is not None
        ]
        if not scored:
            continue
        scored.sort(key=lambda item: item[0])
        best_value, best, best_ci = scored[0]
        text = f"Over steps 1..{h}, {best} is best (normalised RMSE {best_value:.3g})"
        if len(scored) > 1:
            second_value, second, second_ci = scored[1]
            verdict = (
                "its confidence interval overlaps that of"
                if _overlaps(best_ci, second_ci)
                else "clearly ahead of, with no CI overlap,"
            )
            text += f"; {verdict} {second} ({second_value:.3g})"
        sentences.append(text + ".")
    return " ".join(sentences) if sentences else "No finite errors to compare."
