"""Paired comparison of prediction models over validation drops and training seeds.

Shapes: the error of a model is ``(n_seeds, n_drops)``, one row per training seed and one
column per validation trajectory ("drop"); a 1-D array is one seed. Every model is evaluated
on the same drops, so drops pair the models: the per-drop errors are averaged over seeds
first, then the differences ``d_k = err_a[k] - err_b[k]`` are treated as independent samples
over drops. Two intervals of ``mean(d)`` are reported, a Student-t interval and a percentile
bootstrap over drops, and a pair counts as *separated* only if both exclude 0 and every
seed pair agrees on the sign, so a single lucky training seed cannot decide the ranking.
"""

from __future__ import annotations

import zlib
from dataclasses import asdict, dataclass
from itertools import combinations

import numpy as np

from koopcli.metrics import json_safe, t_interval

# Largest bootstrap index matrix drawn at once (elements); larger requests are chunked.
MAX_BOOT_ELEMENTS = 2**22


@dataclass(frozen=True)
class PairedDifference:
    """Paired difference ``err_a - err_b`` of two models over the same drops.

    ``mean`` is the mean over drops of the seed-averaged difference, ``[t_low, t_high]`` its
    paired Student-t interval and ``[boot_low, boot_high]`` its percentile bootstrap interval
    (drops resampled with replacement). ``seed_diffs`` holds, for every seed pair ``(i, j)``
    in row-major order, the mean over drops of ``err_a[i] - err_b[j]``. ``n_drops`` is the
    number of drops actually used (those finite for every seed of both models).
    """

    model_a: str
    model_b: str
    mean: float
    t_low: float
    t_high: float
    boot_low: float
    boot_high: float
    n_drops: int
    seed_diffs: tuple[float, ...]
    separated: bool
    verdict: str
    confidence: float = 0.95

    def to_dict(self) -> dict:
        """Plain JSON types; NaN and inf become None (JSON has neither)."""
        return json_safe(asdict(self))  # type: ignore[return-value]


@dataclass(frozen=True)
class SeedSpread:
    """Spread over seeds of the per-seed mean error over drops.

    ``mean`` and ``std`` (ddof=1, 0 for one seed) of the per-seed means, ``low``/``high``
    their minimum and maximum.
    """

    mean: float
    std: float
    low: float
    high: float
    n_seeds: int


def as_seed_matrix(err: np.ndarray) -> np.ndarray:
    """Errors as a float64 ``(n_seeds, n_drops)`` array; a 1-D input is one seed."""
    arr = np.asarray(err, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[np.newaxis, :]
    if arr.ndim != 2 or arr.shape[0] < 1:
        raise ValueError(f"errors must be (n_seeds, n_drops) or (n_drops,), got {arr.shape}")
    return arr


def finite_drops(*errs: np.ndarray) -> np.ndarray:
    """Boolean ``(n_drops,)`` mask of drops finite for every seed of every ``(n_seeds, n_drops)``
    input."""
    mask = np.ones(errs[0].shape[1], dtype=bool)
    for err in errs:
        mask &= np.all(np.isfinite(err), axis=0)
    return mask


def bootstrap_mean_interval(
    samples: np.ndarray,
    *,
    confidence: float,
    n_boot: int,
    rng: np.random.Generator,
    max_elements: int = MAX_BOOT_ELEMENTS,
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of ``samples`` (n,), resampling with replacement.

    Draws an ``(n_boot, n)`` index matrix in row chunks of at most ``max_elements`` elements;
    the result is deterministic for a given generator state (and ``max_elements``). Returns
    ``(nan, nan)`` for fewer than two samples.
    """
    samples = np.asarray(samples, dtype=np.float64)
    n = samples.shape[0]
    if n < 2:
        return float("nan"), float("nan")
    rows = max(1, max_elements // n)
    means = np.empty(n_boot)
    for start in range(0, n_boot, rows):
        stop = min(start + rows, n_boot)
        idx = rng.integers(0, n, size=(stop - start, n))
        means[start:stop] = samples[idx].mean(axis=1)
    alpha = 1.0 - confidence
    low, high = np.quantile(means, [alpha / 2.0, 1.0 - alpha / 2.0])
    return float(low), float(high)


def excludes_zero(low: float, high: float) -> bool:
    """True when the interval ``[low, high]`` lies strictly on one side of 0 (False for NaN)."""
    return bool(low > 0.0 or high < 0.0)


def seed_pair_means(err_a: np.ndarray, err_b: np.ndarray) -> np.ndarray:
    """Mean over drops of ``err_a[i] - err_b[j]`` for every seed pair: shape (n_a * n_b,),
    row-major in ``(i, j)``. Inputs ``(n_seeds, n_drops)`` with at least one drop."""
    return (err_a.mean(axis=1)[:, np.newaxis] - err_b.mean(axis=1)[np.newaxis, :]).ravel()


def seeds_agree(mean: float, seed_diffs: np.ndarray) -> bool:
    """True when ``mean`` is non-zero and every seed-pair difference has its sign."""
    if not np.isfinite(mean) or mean == 0.0:
        return False
    return bool(np.all(np.sign(seed_diffs) == np.sign(mean)))


def _check_confidence(confidence: float, n_boot: int) -> None:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    if n_boot < 1:
        raise ValueError(f"n_boot must be positive, got {n_boot}")


def paired_difference(
    err_a: np.ndarray,
    err_b: np.ndarray,
    *,
    model_a: str,
    model_b: str,
    confidence: float = 0.95,
    n_boot: int = 2000,
    rng: np.random.Generator,
) -> PairedDifference:
    """Compare two models on the same drops.

    Parameters
    ----------
    err_a, err_b
        Per-drop errors, ``(n_seeds_a, n_drops)`` and ``(n_seeds_b, n_drops)``; 1-D is one seed.
        Drops non-finite for any seed of either model are excluded before everything.
    model_a, model_b
        Names recorded in the result.
    confidence
        Two-sided level of both intervals.
    n_boot
        Bootstrap resamples.
    rng
        Generator for the bootstrap.

    Returns
    -------
    PairedDifference
        With NaN intervals and ``separated=False`` when fewer than two drops remain.
    """
    _check_confidence(confidence, n_boot)
    a = as_seed_matrix(err_a)
    b = as_seed_matrix(err_b)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"models have different drop counts: {a.shape[1]} != {b.shape[1]}")
    keep = finite_drops(a, b)
    a, b = a[:, keep], b[:, keep]
    n = int(keep.sum())
    nan = float("nan")
    if n == 0:
        seed_diffs = np.full(a.shape[0] * b.shape[0], np.nan)
        mean = t_low = t_high = boot_low = boot_high = nan
    else:
        d = a.mean(axis=0) - b.mean(axis=0)
        seed_diffs = seed_pair_means(a, b)
        mean = float(d.mean())
        if n < 2:
            t_low = t_high = boot_low = boot_high = nan
        else:
            ci = t_interval(d, confidence)
            t_low, t_high = float(ci.low), float(ci.high)
            boot_low, boot_high = bootstrap_mean_interval(
                d, confidence=confidence, n_boot=n_boot, rng=rng
            )
    separated = (
        n >= 2
        and excludes_zero(t_low, t_high)
        and excludes_zero(boot_low, boot_high)
        and seeds_agree(mean, seed_diffs)
    )
    verdict = ("a < b" if mean < 0 else "a > b") if separated else "not separated"
    return PairedDifference(
        model_a=model_a,
        model_b=model_b,
        mean=mean,
        t_low=t_low,
        t_high=t_high,
        boot_low=boot_low,
        boot_high=boot_high,
        n_drops=n,
        seed_diffs=tuple(float(x) for x in seed_diffs),
        separated=bool(separated),
        verdict=verdict,
        confidence=float(confidence),
    )


def seed_spread(err: np.ndarray) -> SeedSpread:
    """Spread over seeds of the mean error over drops.

    Parameters
    ----------
    err
        ``(n_seeds, n_drops)`` (1-D is one seed). Drops non-finite for any seed are excluded so
        every seed is averaged over the same drops; with none left all values are NaN.
    """
    arr = as_seed_matrix(err)
    arr = arr[:, finite_drops(arr)]
    n_seeds = arr.shape[0]
    if arr.shape[1] == 0:
        nan = float("nan")
        return SeedSpread(mean=nan, std=nan, low=nan, high=nan, n_seeds=n_seeds)
    per_seed = arr.mean(axis=1)
    std = float(per_seed.std(ddof=1)) if n_seeds > 1 else 0.0
    return SeedSpread(
        mean=float(per_seed.mean()),
        std=std,
        low=float(per_seed.min()),
        high=float(per_seed.max()),
        n_seeds=n_seeds,
    )


def pair_rng(seed: int, model_a: str, model_b: str) -> np.random.Generator:
    """Generator for the pair ``(model_a, model_b)``, independent of the other models."""
    keys = [zlib.crc32(model_a.encode()), zlib.crc32(model_b.encode())]
    return np.random.default_rng([seed, *keys])


def compare_all(
    errors: dict[str, np.ndarray],
    *,
    confidence: float = 0.95,
    n_boot: int = 2000,
    seed: int = 0,
) -> list[PairedDifference]:
    """Paired differences for every unordered pair of models.

    Parameters
    ----------
    errors
        Model name -> errors ``(n_seeds, n_drops)``, same drops for every model.
    confidence, n_boot
        As in :func:`paired_difference`.
    seed
        Root seed; each pair's bootstrap generator comes from it and the two names only, so
        adding or removing a model leaves the other pairs unchanged.

    Returns
    -------
    list of PairedDifference
        In dict order, ``model_a`` before ``model_b``.
    """
    return [
        paired_difference(
            errors[a],
            errors[b],
            model_a=a,
            model_b=b,
            confidence=confidence,
            n_boot=n_boot,
            rng=pair_rng(seed, a, b),
        )
        for a, b in combinations(errors, 2)
    ]


def _num(value: float) -> str:
    return f"{value:.3g}" if np.isfinite(value) else "n/a"


def _interval_text(diff: PairedDifference) -> str:
    level = f"{100 * diff.confidence:.3g}%"
    return (
        f"mean difference {_num(diff.mean)}, {level} paired t "
        f"[{_num(diff.t_low)}, {_num(diff.t_high)}], "
        f"bootstrap [{_num(diff.boot_low)}, {_num(diff.boot_high)}]"
    )


def not_separated_reason(diff: PairedDifference) -> str:
    """Why a pair is not separated, in words."""
    if diff.n_drops < 2:
        return f"only {diff.n_drops} finite drop{'s' if diff.n_drops != 1 else ''}"
    contains = [
        name
        for name, low, high in (
            ("t", diff.t_low, diff.t_high),
            ("bootstrap", diff.boot_low, diff.boot_high),
        )
        if not excludes_zero(low, high)
    ]
    if contains:
        if len(contains) == 2:
            return "t and bootstrap intervals contain 0"
        return f"{contains[0]} interval contains 0"
    seeds = np.asarray(diff.seed_diffs)
    opposite = int(np.sum(np.sign(seeds) != np.sign(diff.mean)))
    return f"seeds disagree: {opposite} of {seeds.size} seed pairs have the opposite sign or none"


def _separated_clause(diff: PairedDifference) -> str:
    sign = "<" if diff.mean < 0 else ">"
    n_pairs = len(diff.seed_diffs)
    return (
        f"{diff.model_a} {sign} {diff.model_b} ({_interval_text(diff)}, "
        f"same sign for all {n_pairs} seed pair{'s' if n_pairs != 1 else ''})"
    )


def _not_separated_clause(diff: PairedDifference) -> str:
    return (
        f"{diff.model_a} and {diff.model_b} are not separated "
        f"({not_separated_reason(diff)}; {_interval_text(diff)})"
    )


def separation_sentence(diffs: list[PairedDifference], label: str) -> str:
    """One plain-English paragraph on which model pairs are separated at horizon ``label``.

    Separated pairs come first (``a < b`` or ``a > b`` with both intervals and the seed-pair
    count), then the pairs that are not separated with the reason.
    """
    if not diffs:
        return f"At {label}: no model pairs to compare."
    clauses = [_separated_clause(d) for d in diffs if d.separated]
    clauses += [_not_separated_clause(d) for d in diffs if not d.separated]
    return f"At {label}: " + "; ".join(clauses) + "."
