"""Positioning (GPS) error models, parameterised by the circular error probable (CEP).

CEP is the radius within which half of the position fixes fall. Three conventions are offered:

``paper``
    Each of x, y, z gets independent N(0, sigma^2) with sigma = CEP / 0.6745, as the paper states
    ("sigma = CEP / 0.6745"). 0.6745 is the median of |N(0, 1)|, so this sigma makes CEP the median
    error *of one axis*; the 3-D error radius then has median 1.5382 sigma = 2.28 CEP, i.e. the
    reported positions are much further off than "CEP" suggests. Default, to reproduce the paper.
``circular``
    Horizontal 2-D error, sigma = CEP / 1.1774 per axis (1.1774 = sqrt(2 ln 2), the median of a
    Rayleigh(1) variable): exactly half of the fixes fall within CEP (the textbook GPS definition).
``spherical``
    3-D error, sigma = CEP / 1.5382 per axis (1.5382 = median of a chi(3) variable): half of the
    fixes fall within a sphere of radius CEP ("SEP").

References: van Diggelen, "GNSS Accuracy: Lies, Damn Lies, and Statistics", GPS World (2007);
the paper, Sec. III-A.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.special import ndtr, ndtri

from ckmtool.errors import UserError
from ckmtool.scene import DEFAULT_SIZE_M

CONVENTIONS = ("paper", "circular", "spherical")

# sigma = CEP / divisor; the third column says which axes are perturbed.
_DIVISOR = {"paper": 0.6745, "circular": 1.1774, "spherical": 1.5382}
_AXES = {"paper": 3, "circular": 2, "spherical": 3}


def error_sigma_m(cep_m: float, convention: str = "paper") -> float:
    """Per-axis standard deviation of the error for a CEP under a convention. [m]"""
    _check(cep_m, convention)
    return float(cep_m) / _DIVISOR[convention]


def gauss_hermite_2d(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes ``[n^2, 2]`` and weights ``[n^2]`` of the ``n x n`` Gauss-Hermite product rule of the
    standard 2-D normal: ``E[f(z)] ~ sum_k w_k f(nodes_k)`` (exact for polynomials of degree up to
    ``2 n - 1`` per axis); scale the nodes by a horizontal error's sigma."""
    t, w = np.polynomial.hermite.hermgauss(int(n))
    tx, ty = np.meshgrid(t * math.sqrt(2.0), t * math.sqrt(2.0), indexing="ij")
    return np.column_stack([tx.ravel(), ty.ravel()]), np.outer(w, w).ravel() / math.pi


def sample_position_error(
    cep_m: float, n: int, convention: str = "paper", rng: np.random.Generator | None = None
) -> np.ndarray:
    """Draw ``n`` position errors ``[n, 3]`` (x, y, z) in metres for a given CEP.

    ``cep_m = 0`` gives zeros; a negative or non-finite CEP raises ``ValueError``. With the
    ``circular`` convention the z error is 0.
    """
    _check(cep_m, convention)
    if n < 0:
        raise UserError(f"n must be >= 0, got {n}")
    out = np.zeros((n, 3))
    if cep_m == 0 or n == 0:
        return out
    if rng is None:
        raise UserError("rng is required when cep_m > 0 (randomness is always passed in)")
    k = _AXES[convention]
    out[:, :k] = rng.normal(0.0, error_sigma_m(cep_m, convention), size=(n, k))
    return out


def report_positions(
    true_m: np.ndarray,
    cep_m: float,
    convention: str,
    rng: np.random.Generator | None,
    size_m=DEFAULT_SIZE_M,
) -> np.ndarray:
    """Reported (erroneous) positions: true positions plus CEP error, clipped to the scene box."""
    true_m = np.asarray(true_m, dtype=float).reshape(-1, 3)
    noisy = true_m + sample_position_error(cep_m, len(true_m), convention, rng)
    return np.clip(noisy, 0.0, np.asarray(size_m, dtype=float))


def sample_true_positions(
    reported_m,
    cep_m: float,
    convention: str,
    k: int,
    rng: np.random.Generator | None,
    *,
    low_m,
    high_m,
    allowed: Callable[[np.ndarray], np.ndarray] | None = None,
    max_rounds: int = 1000,
) -> np.ndarray:
    """``k`` draws ``[n, k, 3]`` of the true position given each reported one (the position posterior).

    The error model is :func:`sample_position_error`'s (``reported = true + e``, independent
    Gaussian axes of sigma :func:`error_sigma_m`); the prior of the true position is uniform on the box
    ``[low_m, high_m]`` where ``allowed(points [m, 3]) -> bool [m]`` (e.g. outside buildings). By
    Bayes, ``p(true | reported)`` is then the Gaussian ``N(reported, sigma^2 I)`` restricted to that
    support: each axis is drawn from the truncated normal on the box (inverse CDF), and draws that
    ``allowed`` refuses are drawn again, up to ``max_rounds`` times; one still refused after that
    (a reported position deep inside a forbidden region) is replaced by an accepted draw of the same
    row when there is one. Axes without error (``circular``: z; CEP 0) keep the reported value,
    clipped to the box. The clipping of the reported position to the scene (:func:`report_positions`)
    is not modelled: a clipped coordinate is taken as observed.

    Parameters
    ----------
    reported_m : array_like [n, 3]
        Reported positions. [m]
    cep_m, convention
        The error model (see the module docstring).
    k : int
        Draws per reported position. [count]
    rng : numpy.random.Generator
        Required when ``cep_m > 0``.
    low_m, high_m : array_like [3]
        Corners of the box the true positions are drawn from (the prior). [m]
    allowed : callable, optional
        Whether each point ``[m, 3]`` can be a true position (default: every point of the box).
    max_rounds : int
        Rejection rounds for ``allowed``. [count]
    """
    _check(cep_m, convention)
    reported = np.asarray(reported_m, dtype=float).reshape(-1, 3)
    low, high = np.asarray(low_m, dtype=float), np.asarray(high_m, dtype=float)
    if k < 1 or not np.all(low <= high):
        raise UserError(f"need k >= 1 and low_m <= high_m, got k={k}, low_m={low}, high_m={high}")
    if cep_m > 0 and rng is None:
        raise UserError("rng is required when cep_m > 0 (randomness is always passed in)")
    mean = np.repeat(np.clip(reported, low, high)[:, None, :], k, axis=1)  # [n, k, 3]
    if cep_m == 0:
        return mean
    sigma = error_sigma_m(cep_m, convention)
    axes = _AXES[convention]
    centre = np.repeat(reported[:, None, :axes], k, axis=1)
    out = mean.copy()
    out[..., :axes] = _truncated_normal(centre, sigma, low[:axes], high[:axes], rng)
    if allowed is None:
        return out
    flat, centre = out.reshape(-1, 3), centre.reshape(-1, axes)
    bad = np.flatnonzero(~_allowed(allowed, flat))
    for _ in range(max_rounds):
        if not len(bad):
            return out
        flat[bad, :axes] = _truncated_normal(centre[bad], sigma, low[:axes], high[:axes], rng)
        bad = bad[~_allowed(allowed, flat[bad])]
    ok = np.ones(len(flat), dtype=bool)
    ok[bad] = False
    ok = ok.reshape(-1, k)
    for i in np.unique(bad // k):  # rare: reuse an accepted draw of the same row
        good = np.flatnonzero(ok[i])
        if len(good):
            out[i, ~ok[i]] = out[i, rng.choice(good, size=int((~ok[i]).sum()))]
    return out


def _allowed(allowed: Callable[[np.ndarray], np.ndarray], points: np.ndarray, chunk: int = 65536):
    """``allowed(points)`` in chunks (a building test makes an [m, buildings] array)."""
    return np.concatenate(
        [np.asarray(allowed(points[s : s + chunk]), bool) for s in range(0, len(points), chunk)]
    )


def _truncated_normal(mean, sigma: float, low, high, rng: np.random.Generator) -> np.ndarray:
    """``N(mean, sigma^2)`` truncated to ``[low, high]``, elementwise, by the inverse CDF.

    Drawn on the side of the mean where the interval's CDF values are small (mirrored), so that a
    mean many sigma outside the interval keeps its precision; an interval beyond double precision
    gives its nearest end.
    """
    a, b = (low - mean) / sigma, (high - mean) / sigma
    flip = a > 0  # the interval lies above the mean: draw -x on [-b, -a] instead
    lo, hi = np.where(flip, -b, a), np.where(flip, -a, b)
    p_lo, p_hi = ndtr(lo), ndtr(hi)
    u = p_lo + rng.uniform(size=np.shape(mean)) * (p_hi - p_lo)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = ndtri(u)
    x = np.where(p_hi > p_lo, np.clip(x, lo, hi), np.where(np.abs(lo) < np.abs(hi), lo, hi))
    return mean + sigma * np.where(flip, -x, x)


def _check(cep_m: float, convention: str) -> None:
    if convention not in _DIVISOR:
        raise UserError(f"unknown CEP convention {convention!r}; choose one of {', '.join(CONVENTIONS)}")
    if not np.isfinite(cep_m) or cep_m < 0:
        raise UserError(f"CEP must be a finite number >= 0 m, got {cep_m}")
