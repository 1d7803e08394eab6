"""Paired comparison of prediction models over validation drops and training seeds.

Shapes: the error of a model is ``(n_seeds, n_drops)``, one row per training seed and one
column per validation trajectory ("drop"); a 1-D array is one seed. Every model is evaluated
on the same drops, so drops pair the models; seeds do not (seed ``i`` of one model has nothing
in common with seed ``i`` of another), so the seeds of each model are a separate sample.

Diverged drops. A non-finite per-drop error (a rollout that blew up) is a failure, not a
missing value: :func:`score_diverged` replaces it by the largest finite per-drop error of the
family (all models and seeds), so a diverged drop ranks at least as badly as the worst finite
one and every model is scored on every drop. :func:`compare_all` does this by default.

Intervals of ``mean(d)``, with ``d_k`` = (seed mean of ``err_a[:, k]``) - (seed mean of
``err_b[:, k]``), at level ``confidence``:

* both models with one seed: a paired Student-t interval over drops (``df = n - 1``) and a
  percentile bootstrap over drops;
* at least one model with several seeds (*two-level*): a t interval whose variance adds the
  seed component, ``var_drops(d) / n + s_a^2 / n_a + s_b^2 / n_b`` with ``s_a^2`` the variance
  over seeds of model a's per-seed mean (0 for one seed), with Welch-Satterthwaite degrees of
  freedom ``df = (sum v_i)^2 / sum(v_i^2 / df_i)`` (``df_i``: ``n - 1``, ``n_a - 1``,
  ``n_b - 1``); and a two-level percentile bootstrap that resamples, per replicate, the seeds
  of each model (independently, with replacement) and the drops (with replacement, the same
  drops for both models), the statistic being the mean over the drawn drops of the
  difference of the drawn seeds' means. Both hold the seed spread. The t is conservative
  (``s_a^2`` also carries seed-by-drop noise already in ``var_drops(d)``) and its small df
  makes up for the few seeds, which a percentile bootstrap over 3 seeds understates.

``p_value`` is the two-sided p of the same t statistic, so the t interval excludes 0 exactly
when ``p_value < 1 - confidence`` (outside the numerical tolerance, below).
:func:`compare_all` treats the pairs it is given (one horizon) as one family and adjusts with
Holm's step-down method (``p_holm``; with a declared ``primary`` set, Holm runs within it and
separately over the rest, marked exploratory). A pair is *separated* when it is not ``equal``
(below), ``p_holm < 1 - confidence`` and both unadjusted intervals exclude 0;
``separated_unadjusted`` is the same test with the raw p.

Seeds. ``seeds_sampled`` is True only when both models have at least two seeds: with one seed
a model's seed variance is unknown (not zero), so the interval holds for these trained
networks, not for the training procedure, and the words say "seeds not sampled". The former
rule "every seed pair agrees on the sign" is no longer a criterion: for one seed per model it
cannot fail, and for several seeds the two-level interval already weighs the seed spread (and
has a stated error rate, which the sign rule has not). ``seed_diffs`` is still recorded.

Numerical tolerance. Two models whose errors differ by floating-point noise are *equal*, never
separated: with ``scale = max(|mean err_a|, |mean err_b|)`` (the models' mean errors over the
drops scored) and ``tolerance = rtol * scale`` (``rtol`` = :data:`EQUAL_RTOL` = 1e-9 by
default), a pair is ``equal`` when ``|mean(d)| <= tolerance``; its p is 1 (the t test is not
run on rounding error: a zero variance with a mean of 5e-15 would give p = 0) and its verdict
``"equal"``. ``equal_every_drop`` says that every per-drop difference ``|d_k|`` is within the
tolerance too: the two models made the same predictions to rounding (a refinement that
returned its base). 1e-9 sits far above the rounding of a rollout (float64 eps 2.2e-16 grown
over ~10^3 steps of a ~250-dimensional lift: ~1e-12 relative; the issue's case was 1e-13) and
far below what a change of model or fit moves (percent-level differences).

Drop level. Every pair also carries the paired t over drops of the seed-averaged differences
alone (``drop_*``: variance ``var(d) / n``, ``df = n - 1``), Holm-adjusted in the same family.
With one seed per model it is the t above. With several seeds it leaves out the seed variance:
it holds for these trained models, not for the training procedure. :func:`few_seeds` marks the
two-level pairs whose Welch-Satterthwaite df is below :data:`FEW_SEEDS_DF` (the seed term then
dominates and the interval has little power): the report gives both verdicts there.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, replace
from itertools import combinations

import numpy as np
from scipy import stats as sps

from koopcli.metrics import json_safe, t_interval

# Largest bootstrap index matrix drawn at once (elements); larger requests are chunked.
MAX_BOOT_ELEMENTS = 2**22

DIVERGED = ("cap", "drop")
"""How non-finite per-drop errors are treated: scored by the cap, or the drop left out."""

EQUAL_RTOL = 1e-9
"""Relative numerical tolerance: ``|mean difference| <= EQUAL_RTOL * max(mean errors)`` is
"equal" (see the module docstring)."""

FEW_SEEDS_DF = 10.0
"""A two-level pair with fewer degrees of freedom has few seeds (:func:`few_seeds`): its t
quantile is above 2.23, the seed term dominates the interval."""

VERDICTS = ("a < b", "a > b", "not separated", "equal")
"""The values of :attr:`PairedDifference.verdict`."""


@dataclass(frozen=True)
class PairedDifference:
    """Paired difference ``err_a - err_b`` of two models over the same drops.

    ``mean`` is the mean over drops of the seed-averaged difference, ``[t_low, t_high]`` its
    t interval (paired over drops; with the seed variance added when a model has several
    seeds, ``df`` degrees of freedom) and ``[boot_low, boot_high]`` its percentile bootstrap
    interval (over drops; over seeds and drops when a model has several seeds). ``seed_diffs``
    holds, for every seed pair ``(i, j)`` in row-major order, the mean over drops of
    ``err_a[i] - err_b[j]``. ``n_drops`` is the number of drops scored (all of them once
    diverged drops are capped), ``n_diverged_a``/``n_diverged_b`` the drops on which a seed
    of that model diverged (scored by the cap).

    ``p_value`` is the two-sided p of the t statistic, ``p_holm`` its Holm adjustment over a
    family of ``family_size`` pairs (``exploratory``: the family of pairs outside a declared
    primary set). ``separated``: ``p_holm < 1 - confidence`` and both intervals exclude 0;
    ``separated_unadjusted``: the same with ``p_value``. ``seeds_sampled``: both models have
    at least two seeds (``n_seeds_a``, ``n_seeds_b``; 0 = not recorded). ``primary``: the pair
    belongs to a declared primary family.

    ``tolerance`` is the absolute numerical tolerance ``rtol * max(|mean err_a|, |mean
    err_b|)``; ``equal``: ``|mean| <= tolerance`` (then ``p_value`` is 1, never separated, the
    verdict ``"equal"``); ``equal_every_drop``: every per-drop difference is within it too.
    ``drop_t_low``/``drop_t_high``/``drop_df``/``drop_p_value`` are the paired t over drops of
    the seed-averaged differences alone, ``drop_p_holm`` its Holm adjustment in the same
    family and ``drop_separated`` its verdict (as ``separated``, with the t interval only).

    The fields after ``confidence`` have defaults so records written before they existed
    still load; their defaults mean "not recorded".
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
    p_value: float = float("nan")
    p_holm: float = float("nan")
    family_size: int = 1
    separated_unadjusted: bool = False
    exploratory: bool = False
    df: float = float("nan")
    seeds_sampled: bool = False
    n_seeds_a: int = 0
    n_seeds_b: int = 0
    n_diverged_a: int = 0
    n_diverged_b: int = 0
    primary: bool = False
    tolerance: float = float("nan")
    equal: bool = False
    equal_every_drop: bool = False
    drop_t_low: float = float("nan")
    drop_t_high: float = float("nan")
    drop_df: float = float("nan")
    drop_p_value: float = float("nan")
    drop_p_holm: float = float("nan")
    drop_separated: bool = False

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


def score_diverged(
    errors: dict[str, np.ndarray],
) -> tuple[dict[str, np.ndarray], dict[str, int], float]:
    """Score every non-finite per-drop error as a failure, by the family's worst finite one.

    Parameters
    ----------
    errors
        Model name -> errors ``(n_seeds, n_drops)`` (1-D is one seed), the family compared
        together. Not modified.

    Returns
    -------
    capped
        Model name -> float64 ``(n_seeds, n_drops)`` copy with every NaN/inf (either sign)
        replaced by ``cap``.
    n_diverged
        Model name -> number of drops on which at least one seed is non-finite.
    cap
        The largest finite per-drop error over all models and seeds; NaN when nothing
        diverged (nothing was replaced) and also when no error at all is finite (then nothing
        can be scored and the non-finite values stay: comparisons leave those drops out).
    """
    mats = {name: as_seed_matrix(err).copy() for name, err in errors.items()}
    bad = {name: ~np.isfinite(m) for name, m in mats.items()}
    n_diverged = {name: int(np.any(b, axis=0).sum()) for name, b in bad.items()}
    if not any(n_diverged.values()):
        return mats, n_diverged, float("nan")
    finite_max = [float(m[~bad[name]].max()) for name, m in mats.items() if not bad[name].all()]
    if not finite_max:
        return mats, n_diverged, float("nan")
    cap = max(finite_max)
    for name, m in mats.items():
        m[bad[name]] = cap
    return mats, n_diverged, cap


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
        means[start:stop] = np.take(samples, idx).mean(axis=1)
    return _percentiles(means, confidence)


def _percentiles(replicates: np.ndarray, confidence: float) -> tuple[float, float]:
    alpha = 1.0 - confidence
    low, high = np.quantile(replicates, [alpha / 2.0, 1.0 - alpha / 2.0])
    return float(low), float(high)


def two_level_replicates(
    mats: Sequence[np.ndarray],
    signs: Sequence[float],
    *,
    n_boot: int,
    rng: np.random.Generator,
    max_elements: int = MAX_BOOT_ELEMENTS,
) -> np.ndarray:
    """Two-level bootstrap replicates of ``sum_m sign_m * mean(mats[m])``, shape (n_boot,).

    Each replicate draws the drops with replacement (the same drops for every matrix: paired)
    and, for every matrix with several seeds, its seeds with replacement (independently per
    matrix); the statistic is the mean over the drawn drops of the mean over the drawn seeds.
    Matrices ``(n_seeds_m, n_drops)``, finite, one shared ``n_drops >= 1``. Replicates are
    drawn in row chunks whose gathered block ``(sum n_seeds_m, rows, n_drops)`` holds at most
    ``max_elements`` elements (one row at least): deterministic for a given generator state
    and ``max_elements``, memory ``O(max_elements)``.
    """
    stacked = np.vstack(mats)
    n = stacked.shape[1]
    rows = max(1, max_elements // (n * stacked.shape[0]))
    out = np.empty(n_boot)
    for start in range(0, n_boot, rows):
        stop = min(start + rows, n_boot)
        drops = rng.integers(0, n, size=(stop - start, n))
        # each seed's mean over the drawn drops: (n_seeds_total, rows)
        per_seed = np.take(stacked, drops, axis=1).sum(axis=2) / n
        stat = np.zeros(stop - start)
        first = 0
        for mat, sign in zip(mats, signs, strict=True):
            k = mat.shape[0]
            block = per_seed[first : first + k]
            first += k
            if k == 1:
                stat += sign * block[0]
            else:
                seeds = rng.integers(0, k, size=(stop - start, k))
                stat += sign * np.take_along_axis(block.T, seeds, axis=1).mean(axis=1)
        out[start:stop] = stat
    return out


def excludes_zero(low: float, high: float) -> bool:
    """True when the interval ``[low, high]`` lies strictly on one side of 0 (False for NaN)."""
    return bool(low > 0.0 or high < 0.0)


def seed_pair_means(err_a: np.ndarray, err_b: np.ndarray) -> np.ndarray:
    """Mean over drops of ``err_a[i] - err_b[j]`` for every seed pair: shape (n_a * n_b,),
    row-major in ``(i, j)``. Inputs ``(n_seeds, n_drops)`` with at least one drop."""
    return (err_a.mean(axis=1)[:, np.newaxis] - err_b.mean(axis=1)[np.newaxis, :]).ravel()


def seeds_agree(mean: float, seed_diffs: np.ndarray) -> bool:
    """True when ``mean`` is non-zero and every seed-pair difference has its sign.

    Descriptive only since issue 21: no longer a separation criterion (void for one seed per
    model, uncalibrated for several).
    """
    if not np.isfinite(mean) or mean == 0.0:
        return False
    return bool(np.all(np.sign(seed_diffs) == np.sign(mean)))


def _seed_variance(err: np.ndarray) -> float:
    """Variance (ddof=1) over seeds of the per-seed mean over drops; 0 for one seed."""
    if err.shape[0] < 2:
        return 0.0
    return float(err.mean(axis=1).var(ddof=1))


def _t_test(
    mean: float, terms: Sequence[tuple[float, int]], confidence: float, tol: float = 0.0
) -> tuple[float, float, float, float]:
    """t interval and two-sided p of ``mean`` with variance ``sum(v)`` over ``(v, df)`` terms.

    Welch-Satterthwaite df over the terms with ``v > 0`` (that term's df when only one is);
    the first term's df when every variance is 0 (then the interval is the point and p is 0,
    or 1 for a zero mean). A mean within the numerical tolerance, ``|mean| <= tol``, is not
    tested: p is 1 (rounding error is no evidence, whatever its variance). Returns ``(low,
    high, p, df)``.
    """
    var = sum(v for v, _ in terms)
    live = [(v, k) for v, k in terms if v > 0.0]
    if len(live) > 1:
        df = var * var / sum(v * v / k for v, k in live)
    else:
        df = float((live or terms)[0][1])
    se = float(np.sqrt(var))
    within = bool(abs(mean) <= tol)
    if se == 0.0:
        return mean, mean, (1.0 if mean == 0.0 or within else 0.0), df
    half = float(sps.t.ppf(0.5 + confidence / 2.0, df)) * se
    p = 1.0 if within else float(2.0 * sps.t.sf(abs(mean) / se, df))
    return mean - half, mean + half, p, df


def numerical_tolerance(a: np.ndarray, b: np.ndarray, rtol: float = EQUAL_RTOL) -> float:
    """``rtol * max(|mean a|, |mean b|)``: the absolute tolerance of a pair's difference.

    ``a``, ``b`` finite ``(n_seeds, n_drops)`` errors on the same drops (at least one)."""
    return float(rtol * max(abs(float(a.mean())), abs(float(b.mean()))))


def few_seeds(diff: PairedDifference) -> bool:
    """A two-level pair (a model with several seeds) whose t has fewer than
    :data:`FEW_SEEDS_DF` degrees of freedom: the seed term dominates its interval."""
    return bool(max(diff.n_seeds_a, diff.n_seeds_b) >= 2 and np.isfinite(diff.df)
                and diff.df < FEW_SEEDS_DF)


def _check_confidence(confidence: float, n_boot: int) -> None:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    if n_boot < 1:
        raise ValueError(f"n_boot must be positive, got {n_boot}")


def _check_diverged(diverged: str) -> None:
    if diverged not in DIVERGED:
        raise ValueError(f"diverged must be one of {list(DIVERGED)}, got {diverged!r}")


def _verdict(separated: bool, mean: float, equal: bool = False) -> str:
    if equal:
        return "equal"
    return ("a < b" if mean < 0 else "a > b") if separated else "not separated"


def _intervals(
    a: np.ndarray, b: np.ndarray, *, confidence: float, n_boot: int, rng: np.random.Generator,
    tol: float = 0.0,
) -> tuple[float, float, float, float, float, float]:
    """``(t_low, t_high, p, df, boot_low, boot_high)`` of ``mean(d)``: one seed each, paired
    over drops; otherwise two-level (see the module docstring). Finite inputs, >= 2 drops;
    ``tol``: the numerical tolerance of the mean (p is 1 within it)."""
    n = a.shape[1]
    d = a.mean(axis=0) - b.mean(axis=0)
    mean = float(d.mean())
    if a.shape[0] == b.shape[0] == 1:
        t_low, t_high, p, df = _drop_t(d, confidence, tol)
        boot = bootstrap_mean_interval(d, confidence=confidence, n_boot=n_boot, rng=rng)
        return t_low, t_high, p, df, *boot
    terms = [(float(d.var(ddof=1)) / n, n - 1)]
    terms += [(_seed_variance(m) / m.shape[0], m.shape[0] - 1) for m in (a, b) if m.shape[0] > 1]
    t_low, t_high, p, df = _t_test(mean, terms, confidence, tol)
    reps = two_level_replicates([a, b], [1.0, -1.0], n_boot=n_boot, rng=rng)
    return t_low, t_high, p, df, *_percentiles(reps, confidence)


def _drop_t(d: np.ndarray, confidence: float, tol: float) -> tuple[float, float, float, float]:
    """The paired t over drops of the seed-averaged differences ``d`` (n >= 2,): ``(low,
    high, p, df)``."""
    n = d.shape[0]
    sem = float(d.std(ddof=1)) / np.sqrt(n)
    return _t_test(float(d.mean()), [(sem * sem, n - 1)], confidence, tol)


def paired_difference(
    err_a: np.ndarray,
    err_b: np.ndarray,
    *,
    model_a: str,
    model_b: str,
    confidence: float = 0.95,
    n_boot: int = 2000,
    rng: np.random.Generator,
    diverged: str = "cap",
    n_diverged: tuple[int, int] | None = None,
    rtol: float = EQUAL_RTOL,
) -> PairedDifference:
    """Compare two models on the same drops (a family of one: ``p_holm = p_value``).

    Parameters
    ----------
    err_a, err_b
        Per-drop errors, ``(n_seeds_a, n_drops)`` and ``(n_seeds_b, n_drops)``; 1-D is one seed.
    model_a, model_b
        Names recorded in the result.
    confidence
        Two-sided level of both intervals; ``1 - confidence`` is the test level.
    n_boot
        Bootstrap resamples.
    rng
        Generator for the bootstrap.
    diverged
        ``"cap"``: non-finite errors are scored by :func:`score_diverged` over these two
        models (use :func:`compare_all` for the family's cap); ``"drop"``: drops non-finite
        for any seed of either model are left out (the behaviour before issue 21).
    n_diverged
        Diverged-drop counts to record for ``(a, b)`` when the errors were capped upstream;
        None: counted from the inputs.
    rtol
        Relative numerical tolerance: ``|mean| <= rtol * max(|mean err_a|, |mean err_b|)``
        is ``equal`` (module docstring).

    Returns
    -------
    PairedDifference
        With NaN intervals and p, and ``separated=False``, when fewer than two drops remain.
    """
    _check_confidence(confidence, n_boot)
    _check_diverged(diverged)
    a = as_seed_matrix(err_a)
    b = as_seed_matrix(err_b)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"models have different drop counts: {a.shape[1]} != {b.shape[1]}")
    counts = n_diverged or (int((~finite_drops(a)).sum()), int((~finite_drops(b)).sum()))
    if diverged == "cap":
        capped, _, _ = score_diverged({"a": a, "b": b})
        a, b = capped["a"], capped["b"]
    keep = finite_drops(a, b)
    if not keep.all():
        a, b = a[:, keep], b[:, keep]
    n = int(keep.sum())
    n_a, n_b = a.shape[0], b.shape[0]
    nan = float("nan")
    mean = t_low = t_high = boot_low = boot_high = p = df = tol = nan
    drop_low = drop_high = drop_p = drop_df = nan
    equal = every_drop = False
    seed_diffs = np.full(n_a * n_b, np.nan)
    if n >= 1:
        seed_diffs = seed_pair_means(a, b)
        d = a.mean(axis=0) - b.mean(axis=0)
        mean = float(d.mean())
        tol = numerical_tolerance(a, b, rtol)
        equal = bool(abs(mean) <= tol)
        every_drop = bool(np.all(np.abs(d) <= tol))
    if n >= 2:
        t_low, t_high, p, df, boot_low, boot_high = _intervals(
            a, b, confidence=confidence, n_boot=n_boot, rng=rng, tol=tol
        )
        drop_low, drop_high, drop_p, drop_df = _drop_t(d, confidence, tol)
    diff = PairedDifference(
        model_a=model_a,
        model_b=model_b,
        mean=mean,
        t_low=t_low,
        t_high=t_high,
        boot_low=boot_low,
        boot_high=boot_high,
        n_drops=n,
        seed_diffs=tuple(float(x) for x in seed_diffs),
        separated=False,
        verdict="not separated",
        confidence=float(confidence),
        p_value=p,
        df=float(df),
        seeds_sampled=bool(n_a >= 2 and n_b >= 2),
        n_seeds_a=n_a,
        n_seeds_b=n_b,
        n_diverged_a=int(counts[0]),
        n_diverged_b=int(counts[1]),
        tolerance=float(tol),
        equal=equal,
        equal_every_drop=every_drop,
        drop_t_low=float(drop_low),
        drop_t_high=float(drop_high),
        drop_df=float(drop_df),
        drop_p_value=float(drop_p),
    )
    return _with_family(diff, p_holm=p, family_size=1, exploratory=False, drop_p_holm=drop_p)


def _with_family(
    diff: PairedDifference, *, p_holm: float, family_size: int, exploratory: bool,
    drop_p_holm: float = float("nan"), primary: bool | None = None,
) -> PairedDifference:
    """``diff`` with its family's adjusted p (and drop-level p) and the verdicts that follow
    from them; an ``equal`` pair is never separated."""
    alpha = 1.0 - diff.confidence
    intervals = (
        diff.n_drops >= 2
        and not diff.equal
        and excludes_zero(diff.t_low, diff.t_high)
        and excludes_zero(diff.boot_low, diff.boot_high)
    )
    unadjusted = bool(intervals and diff.p_value < alpha)
    separated = bool(intervals and p_holm < alpha)
    drop_separated = bool(diff.n_drops >= 2 and not diff.equal
                          and excludes_zero(diff.drop_t_low, diff.drop_t_high)
                          and drop_p_holm < alpha)
    return replace(
        diff,
        p_holm=float(p_holm),
        family_size=int(family_size),
        exploratory=bool(exploratory),
        separated_unadjusted=unadjusted,
        separated=separated,
        verdict=_verdict(separated, diff.mean, diff.equal),
        drop_p_holm=float(drop_p_holm),
        drop_separated=drop_separated,
        primary=diff.primary if primary is None else bool(primary),
    )


def holm_adjust(p_values: Iterable[float]) -> np.ndarray:
    """Holm step-down adjusted p-values, in the input order.

    With ``p_(1) <= ... <= p_(m)`` sorted, ``adj_(i) = max_{j <= i} min(1, (m - j + 1) p_(j))``.
    A NaN p (a pair that could not be tested) counts in ``m`` as a p of 1 and stays NaN.
    """
    p = np.asarray(list(p_values), dtype=np.float64)
    m = p.size
    if m == 0:
        return p
    filled = np.where(np.isnan(p), 1.0, p)
    order = np.argsort(filled, kind="stable")
    scaled = np.minimum(1.0, (m - np.arange(m)) * filled[order])
    adjusted = np.empty(m)
    adjusted[order] = np.maximum.accumulate(scaled)
    adjusted[np.isnan(p)] = np.nan
    return adjusted


def adjust_family(
    diffs: Sequence[PairedDifference], *, exploratory: bool = False, primary: bool = False
) -> list[PairedDifference]:
    """The pairs ``diffs`` as one family: Holm-adjusted p (and drop-level p), ``family_size``
    and the verdicts; ``primary`` marks a declared primary family."""
    adjusted = holm_adjust(d.p_value for d in diffs)
    drop_adjusted = holm_adjust(d.drop_p_value for d in diffs)
    return [
        _with_family(d, p_holm=float(q), family_size=len(diffs), exploratory=exploratory,
                     drop_p_holm=float(r), primary=primary)
        for d, q, r in zip(diffs, adjusted, drop_adjusted, strict=True)
    ]


def model_interval(
    err: np.ndarray, confidence: float, n_boot: int, rng: np.random.Generator
) -> dict[str, float | int | bool]:
    """A model's mean error over drops (seed-averaged) with an interval that holds the seeds.

    Parameters
    ----------
    err
        ``(n_seeds, n_drops)`` (1-D is one seed), diverged drops already capped by
        :func:`score_diverged`; a drop still non-finite for any seed is left out.
    confidence, n_boot, rng
        Level, resamples and generator of the interval (e.g. ``pair_rng(seed, name, "")``,
        so the interval of a model does not depend on the others).

    Returns
    -------
    dict
        ``mean, ci_low, ci_high, n_drops, n_seeds, seeds_sampled``. Several seeds: the
        two-level percentile bootstrap (seeds and drops resampled); one seed: the Student-t
        interval over drops (``seeds_sampled`` False). NaN interval below two drops.
    """
    _check_confidence(confidence, n_boot)
    arr = as_seed_matrix(err)
    arr = arr[:, finite_drops(arr)]
    n_seeds, n = arr.shape
    nan = float("nan")
    mean = float(arr.mean(axis=0).mean()) if n else nan
    low = high = nan
    if n >= 2 and n_seeds == 1:
        ci = t_interval(arr[0], confidence)
        low, high = float(ci.low), float(ci.high)
    elif n >= 2:
        reps = two_level_replicates([arr], [1.0], n_boot=n_boot, rng=rng)
        low, high = _percentiles(reps, confidence)
    return {
        "mean": mean,
        "ci_low": low,
        "ci_high": high,
        "n_drops": int(n),
        "n_seeds": int(n_seeds),
        "seeds_sampled": bool(n_seeds >= 2),
    }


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


def wilson_interval(k: int, n: int, confidence: float) -> tuple[float, float]:
    """Wilson score interval of a proportion ``k / n`` at two-sided level ``confidence``;
    ``(nan, nan)`` for ``n == 0``."""
    if n == 0:
        return float("nan"), float("nan")
    z = float(sps.norm.ppf(0.5 + confidence / 2.0))
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def mean_interval(values: np.ndarray, confidence: float) -> dict[str, float]:
    """``{mean, low, high}``: the mean of ``values`` (n,) with its Student-t interval."""
    iv = t_interval(np.asarray(values, float), confidence)
    return {"mean": float(iv.mean), "low": float(iv.low), "high": float(iv.high)}


def exact_mcnemar(success_a: Sequence[bool], success_b: Sequence[bool]) -> dict[str, float | int]:
    """Exact (binomial) McNemar test of two controllers on the same tasks.

    ``success_a``/``success_b`` (n,) bool, task ``i`` of both on the same start. Only the
    discordant tasks carry information: ``b01`` (a failed, b succeeded) and ``b10`` (a
    succeeded, b failed); under the null each discordant task goes either way with
    probability 1/2, so the two-sided p is ``min(1, 2 P(Binom(b01 + b10, 1/2) <= min))``
    (1 when there is no discordant task). Returns ``n``, ``b01``, ``b10``, the difference
    of success rates ``a - b`` and ``p_value``.
    """
    a = np.asarray(success_a, dtype=bool)
    b = np.asarray(success_b, dtype=bool)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"need two (n,) success vectors on the same tasks, got {a.shape} "
                         f"and {b.shape}")
    b01 = int(np.sum(~a & b))
    b10 = int(np.sum(a & ~b))
    m = b01 + b10
    p = 1.0 if m == 0 else float(min(1.0, 2.0 * sps.binom.cdf(min(b01, b10), m, 0.5)))
    n = int(a.size)
    return {"n": n, "b01": b01, "b10": b10,
            "rate_diff": float((a.sum() - b.sum()) / n) if n else float("nan"),
            "p_value": p}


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
    primary: Sequence[tuple[str, str]] | None = None,
    diverged: str = "cap",
    rtol: float = EQUAL_RTOL,
) -> list[PairedDifference]:
    """Paired differences for every unordered pair of models, Holm-adjusted as one family.

    Parameters
    ----------
    errors
        Model name -> errors ``(n_seeds, n_drops)``, same drops for every model: one family
        (one horizon).
    confidence, n_boot
        As in :func:`paired_difference`.
    seed
        Root seed; each pair's bootstrap generator comes from it and the two names only, so
        adding or removing a model leaves the other pairs' intervals and p unchanged (their
        Holm adjustment and, when something diverged, the cap depend on the family).
    primary
        Pre-declared pairs (either order): Holm runs within them, and separately over the
        other pairs, which are marked ``exploratory``. None: one family of all pairs.
    diverged
        ``"cap"``: :func:`score_diverged` over the whole family first, so every pair is
        compared on all drops; ``"drop"``: each pair leaves out its non-finite drops.
    rtol
        Relative numerical tolerance of every pair (:func:`paired_difference`).

    Returns
    -------
    list of PairedDifference
        In dict order, ``model_a`` before ``model_b``; with ``primary``, its pairs have
        ``primary`` True.
    """
    _check_diverged(diverged)
    pairs = list(combinations(errors, 2))
    wanted: set[frozenset[str]] = set()
    for pair in primary or ():
        unknown = [name for name in pair if name not in errors]
        if unknown or len(set(pair)) != 2:
            raise ValueError(f"primary pair {tuple(pair)} must name two of {list(errors)}")
        wanted.add(frozenset(pair))
    if diverged == "cap":
        mats, counts, _ = score_diverged(errors)
    else:
        mats = {name: as_seed_matrix(err) for name, err in errors.items()}
        counts = {name: int((~finite_drops(m)).sum()) for name, m in mats.items()}
    raw = [
        paired_difference(
            mats[a],
            mats[b],
            model_a=a,
            model_b=b,
            confidence=confidence,
            n_boot=n_boot,
            rng=pair_rng(seed, a, b),
            diverged=diverged,
            n_diverged=(counts[a], counts[b]),
            rtol=rtol,
        )
        for a, b in pairs
    ]
    if primary is None:
        return adjust_family(raw)
    is_primary = [frozenset(pair) in wanted for pair in pairs]
    first = iter(adjust_family([d for d, k in zip(raw, is_primary, strict=True) if k],
                               primary=True))
    rest = iter(adjust_family([d for d, k in zip(raw, is_primary, strict=True) if not k],
                              exploratory=True))
    return [next(first) if k else next(rest) for k in is_primary]
