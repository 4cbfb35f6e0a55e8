"""Summary statistics of study results: percentiles, paired ratios, binomial intervals (NumPy only).

The study scripts of ``experiments/`` and :mod:`torchplan.studies.montecarlo` report the same few
figures over and over: a percentile of the finite values of a column (``None`` when there is none),
a block of location statistics, the ratio of one mode's value to another's on the problems that
converge in both, and a success rate with its Wilson interval.  They are defined once here.

Conventions: ``x`` is any array-like of shape ``(n,)`` (lists, NumPy arrays); non-finite entries
(``nan``, ``+-inf``) are dropped before a statistic is taken; percentiles ``p`` are in percent (``0 .. 100``) and use NumPy's default ``"linear"`` rule.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["finite", "percentile", "quantiles", "describe", "share_at_most", "paired_ratio", "ratio_summary", "ratio_counts",
           "wilson_interval", "paired_difference_interval"]


def finite(x) -> np.ndarray:
    """The finite entries of ``x`` (shape ``(n,)``) as a float64 array of shape ``(m,)``, ``m <= n``."""
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    return x[np.isfinite(x)]


def percentile(x, p: float) -> float | None:
    """The ``p``-th percentile (``0 <= p <= 100``, linear interpolation) of the finite entries of
    ``x`` (shape ``(n,)``), or ``None`` when ``x`` has no finite entry."""
    x = finite(x)
    return float(np.percentile(x, p)) if x.size else None


def quantiles(x, qs=(0.0, 0.1, 0.5, 0.9, 1.0)) -> dict | None:
    """``{q: quantile}`` for each ``q`` of ``qs`` (fractions in ``[0, 1]``) of the finite entries of
    ``x`` (shape ``(n,)``), or ``None`` when there is none."""
    x = finite(x)
    if not x.size:
        return None
    return {float(q): float(v) for q, v in zip(qs, np.quantile(x, list(qs)))}


def describe(x) -> dict:
    """``count``, ``nonfinite``, ``mean``, ``median``, ``p90``, ``min``, ``max`` of ``x`` (shape ``(n,)``).

    ``nonfinite`` counts the entries dropped; with no finite entry only ``count = 0`` and
    ``nonfinite`` are given.
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    bad = int((~np.isfinite(x)).sum())
    x = x[np.isfinite(x)]
    if x.size == 0:
        return dict(count=0, nonfinite=bad)
    return dict(count=int(x.size), nonfinite=bad, mean=float(x.mean()), median=float(np.median(x)),
                p90=float(np.percentile(x, 90)), min=float(x.min()), max=float(x.max()))


def share_at_most(x, bound: float, *, rtol: float = 0.0) -> float | None:
    """The fraction of the finite entries of ``x`` (shape ``(n,)``) with ``x <= bound * (1 + rtol)``,
    or ``None`` when there is none."""
    x = finite(x)
    return float((x <= bound * (1.0 + rtol)).mean()) if x.size else None


def paired_ratio(problem_id, group, value, ok, *, numerator="priority", denominator="single"):
    """``value[numerator] / value[denominator]`` per problem where both rows are ``ok``.

    ``problem_id``, ``group``, ``value`` and ``ok`` (bool) are columns of one results table, shape
    ``(n,)`` each: one row per (problem, group), e.g. ``group`` the mode.  Returns ``(ids, ratio)``:
    the sorted problem ids of shape ``(m,)`` whose ``numerator`` and ``denominator`` rows are both
    ``ok``, and the ratios of their values, shape ``(m,)``.  A (problem, group) pair that appears
    twice keeps its last row.
    """
    rows = {}
    for p, g, v, good in zip(np.asarray(problem_id).tolist(), np.asarray(group).tolist(),
                             np.asarray(value, dtype=np.float64).tolist(), np.asarray(ok, dtype=bool).tolist()):
        if good:
            rows[(p, g)] = v
    ids = sorted(p for (p, g) in rows if g == denominator and (p, numerator) in rows)
    ratio = np.array([rows[(p, numerator)] / rows[(p, denominator)] for p in ids], dtype=np.float64)
    return np.array(ids), ratio


def ratio_summary(ratio) -> dict:
    """``median``, ``p10``, ``p90`` and ``fraction_le_1`` (share ``<= 1 + 1e-9``) of the ratios
    ``ratio`` (shape ``(m,)``); ``None`` values when ``m = 0``."""
    return dict(median=percentile(ratio, 50), p10=percentile(ratio, 10), p90=percentile(ratio, 90),
                fraction_le_1=share_at_most(ratio, 1.0, rtol=1e-9))


def ratio_counts(ratio, *, tol: float = 0.01) -> dict:
    """How many of the ratios ``ratio (m,)`` are ``within`` ``tol`` of 1 (``|r - 1| <= tol``), ``at_most_above``
    (``r <= 1 + tol``) and ``more_than_below`` (``r < 1 - tol``), and their ``median`` (``None`` when ``m = 0``)."""
    r = np.asarray(ratio, dtype=np.float64)
    return dict(within=int((np.abs(r - 1) <= tol).sum()), at_most_above=int((r <= 1 + tol).sum()),
                more_than_below=int((r < 1 - tol).sum()), median=float(np.median(r)) if r.size else None)


# ----------------------------------------------------------------------------- binomial intervals
def wilson_interval(k: int, n: int, *, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``k / n`` (``(nan, nan)`` if ``n = 0``).

    ``scipy.stats.binomtest(k, n).proportion_ci(method="wilson")`` where scipy is installed, else
    the closed form ``(p + z^2/2n -+ z sqrt(p (1 - p)/n + z^2/4n^2)) / (1 + z^2/n)``.
    """
    if not (0.0 < confidence < 1.0):
        raise ValueError(f"confidence: must be in (0, 1), got {confidence}")
    if n == 0:
        return (float("nan"), float("nan"))
    try:
        from scipy.stats import binomtest
    except ImportError:
        return _wilson_closed_form(k, n, confidence)
    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return (float(ci.low), float(ci.high))


def _wilson_closed_form(k: int, n: int, confidence: float) -> tuple[float, float]:
    from statistics import NormalDist

    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    p = k / n
    den = 1.0 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, mid - half), min(1.0, mid + half))


def paired_difference_interval(both: int, only_first: int, only_second: int, neither: int, *,
                               confidence: float = 0.95) -> tuple[float, float, float]:
    """``(difference, low, high)``: the difference ``p1 - p2`` of two success rates measured on the SAME
    ``n`` samples and Newcombe's hybrid score interval for it (Newcombe 1998, paired data, method 10).

    The paired 2 x 2 table: ``both`` samples succeed under both treatments, ``only_first`` under the
    first only, ``only_second`` under the second only, ``neither`` under none; ``p1 = (both +
    only_first) / n``, ``p2 = (both + only_second) / n``.  With the Wilson intervals ``[l1, u1]``,
    ``[l2, u2]`` of ``p1`` and ``p2`` (:func:`wilson_interval`) and the correlation estimate ``phi``
    of the two outcomes::

        low  = (p1 - p2) - sqrt((p1 - l1)^2 - 2 phi (p1 - l1) (u2 - p2) + (u2 - p2)^2)
        high = (p1 - p2) + sqrt((p2 - l2)^2 - 2 phi (p2 - l2) (u1 - p1) + (u1 - p1)^2)

    ``phi = C / sqrt((a+b)(c+d)(a+c)(b+d))`` with ``A = a d - b c`` (a = both, b = only_first,
    c = only_second, d = neither) and ``C = A - n/2`` if ``A > n/2``, ``0`` if ``0 <= A <= n/2``,
    ``A`` if ``A < 0``; ``phi = 0`` when a margin is empty.  An interval that excludes 0 means the
    two success rates differ at that confidence (``nan`` everywhere when ``n = 0``).
    """
    a, b, c, d = (int(v) for v in (both, only_first, only_second, neither))
    if min(a, b, c, d) < 0:
        raise ValueError(f"both, only_first, only_second, neither: counts must be >= 0, got {(a, b, c, d)}")
    n = a + b + c + d
    if n == 0:
        return (float("nan"), float("nan"), float("nan"))
    p1, p2 = (a + b) / n, (a + c) / n
    l1, u1 = wilson_interval(a + b, n, confidence=confidence)
    l2, u2 = wilson_interval(a + c, n, confidence=confidence)
    margins = (a + b) * (c + d) * (a + c) * (b + d)
    A = a * d - b * c
    C = A - n / 2 if A > n / 2 else (0.0 if A >= 0 else A)
    phi = C / math.sqrt(margins) if margins > 0 else 0.0
    low = (p1 - p2) - math.sqrt(max(0.0, (p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2))
    high = (p1 - p2) + math.sqrt(max(0.0, (p2 - l2) ** 2 - 2 * phi * (p2 - l2) * (u1 - p1) + (u1 - p1) ** 2))
    return (p1 - p2, low, high)
