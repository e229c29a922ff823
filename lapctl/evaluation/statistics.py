"""Honest statistics for benchmark cells: the Wilson score interval of a success rate."""

from __future__ import annotations

from lapctl.errors import ConfigurationError

__all__ = ["wilson_interval"]


def wilson_interval(successes: int, n: int, confidence_level: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default).

    Computed by SciPy (:meth:`scipy.stats.binomtest(...).proportion_ci
    <scipy.stats._result_classes.BinomTestResult.proportion_ci>`, method
    ``"wilson"``). Unlike the normal approximation it stays inside [0, 1] and
    is informative at 0 % and 100 %; the bounds hold the point estimate
    exactly, ``lo <= successes / n <= hi`` (at 0 % the lower bound is 0.0, at
    100 % the upper bound is 1.0):

    >>> lo, hi = wilson_interval(500, 500)
    >>> round(lo, 4), hi
    (0.9924, 1.0)
    >>> [round(v, 4) for v in wilson_interval(0, 10)]
    [0.0, 0.2775]

    Raises:
        ConfigurationError: Unless ``0 <= successes <= n``, ``n >= 1`` and
            ``0 < confidence_level < 1``.
    """
    if n < 1 or not 0 <= successes <= n:
        raise ConfigurationError(f"need 0 <= successes <= n and n >= 1, got {successes}/{n}")
    if not 0.0 < confidence_level < 1.0:
        raise ConfigurationError(f"confidence_level must lie in (0, 1), got {confidence_level}")
    from scipy.stats import binomtest

    ci = binomtest(int(successes), int(n)).proportion_ci(
        confidence_level=confidence_level, method="wilson"
    )
    p = successes / n
    # SciPy returns 0 and 1 exactly at the ends; the clamps make lo <= p <= hi a guarantee
    return min(max(0.0, float(ci.low)), p), max(min(1.0, float(ci.high)), p)
