"""Rates with their counts and Clopper–Pearson intervals (DESIGN.md §2.8)."""

from __future__ import annotations

from typing import Any

from scipy.stats import beta

from o2diag.monitor.config import CONFIDENCE

__all__ = ["clopper_pearson", "rate"]


def clopper_pearson(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Exact (Clopper–Pearson) interval of a binomial proportion.

    Parameters
    ----------
    k : int
        Successes.
    n : int
        Trials (0 gives the whole interval).
    confidence : float
        Two-sided confidence level.

    Examples
    --------
    >>> lo, hi = clopper_pearson(0, 100)
    >>> lo, round(hi, 4)
    (0.0, 0.0362)
    """
    if n <= 0:
        return 0.0, 1.0
    a = 1.0 - confidence
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def rate(k: int, n: int, confidence: float = CONFIDENCE) -> dict[str, Any]:
    """``{"count": k, "n": n, "rate": k/n, "interval": [lo, hi]}`` (rate None when n = 0).

    Parameters
    ----------
    k : int
        Events counted.
    n : int
        Trials.
    confidence : float
        Two-sided confidence level of the interval.
    """
    lo, hi = clopper_pearson(k, n, confidence)
    return {"count": int(k), "n": int(n), "rate": (k / n) if n else None,
            "interval": [lo, hi]}
