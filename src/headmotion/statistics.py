"""Small statistics shared by the studies: the Wilson interval of a success rate."""

from __future__ import annotations

import math

from scipy.stats import binomtest


def wilson(successes: int, runs: int) -> tuple[float, float]:
    """The 95% Wilson score interval of a success rate.

    Parameters
    ----------
    successes
        Runs that succeeded.
    runs
        Runs in all.

    Returns
    -------
    low, high
        The interval's ends (NaN without runs).
    """
    if runs == 0:
        return math.nan, math.nan
    interval = binomtest(successes, runs).proportion_ci(confidence_level=0.95, method="wilson")
    return float(interval.low), float(interval.high)
