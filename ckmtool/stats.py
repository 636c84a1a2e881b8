"""Confidence intervals shared by every table of ckmtool (missions, CKM seeds, claims).

Kept free of the environment and the models so that any stage can import it.
"""

from __future__ import annotations

import numpy as np
from scipy import stats


def mean_ci(x, level: float = 0.95, bounds: tuple[float, float] | None = None) -> tuple[float, float, float]:
    """Mean and Student-t confidence interval ``(mean, low, high)``; a single value has a zero-width CI.

    ``bounds`` ``(lo, hi)`` is the physical range of the quantity (e.g. flight time in [0, T_max]):
    the interval is clipped to it. A mean of values in ``[lo, hi]`` lies in ``[lo, hi]``, so clipping
    removes only impossible values and keeps the interval's coverage; the t interval itself is
    symmetric and can cross a bound when the values pile up at it (e.g. most missions at T_max).
    """
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return (np.nan, np.nan, np.nan)
    m = float(np.mean(x))
    if x.size < 2:
        return (m, m, m)
    half = float(stats.t.ppf(0.5 + level / 2, x.size - 1) * np.std(x, ddof=1) / np.sqrt(x.size))
    lo, hi = m - half, m + half
    if bounds is not None:
        lo, hi = float(np.clip(lo, *bounds)), float(np.clip(hi, *bounds))
    return (m, lo, hi)


def wilson_ci(successes: int, n: int, level: float = 0.95) -> tuple[float, float, float]:
    """Success rate with the Wilson score interval ``(p, low, high)`` (Wilson 1927)."""
    if n == 0:
        return (np.nan, np.nan, np.nan)
    z = float(stats.norm.ppf(0.5 + level / 2))
    p = successes / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    return (p, max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half)))
