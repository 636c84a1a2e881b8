"""Simple kriging with an exponential covariance, and the fit of its semivariogram.

The one home of the kriging that the reference floors (:mod:`ckmtool.ckm.references`), the ``gp``
baseline (:class:`ckmtool.baselines.GpGainModel`) and the field map's kriged position field
(:mod:`ckmtool.ckm.field`) use. Simple kriging as in Cressie, *Statistics for Spatial Data* (1993),
Sec. 3.4.5: weights ``w = C^-1 c`` with ``C`` the correlation among the neighbours and ``c`` their
correlation with the query point; the semivariogram ``gamma(h) = tau^2 + s^2 (1 - exp(-h / l))``
fitted by least squares weighted by pair counts (Sec. 2.6).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ckmtool.errors import UserError

__all__ = ["ExponentialKriging", "fit_exponential_variogram", "mean_per_position", "simple_kriging_weights"]

VARIOGRAM_MAX_LAG_M = 200.0
"""Largest distance between two samples of the empirical semivariogram that
:func:`fit_exponential_variogram` fits. [m]"""
VARIOGRAM_BIN_M = 5.0
"""Width of its distance bins. [m]"""
VARIOGRAM_SAMPLES = 4000
"""Samples (at most, a seeded subset) whose pairs make that semivariogram."""

_CHUNK = 4096  # kriging queries per batched solve: [4096, 32, 32] float64 is 34 MB


def simple_kriging_weights(neighbours_m, query_m, corr_m: float, *, nugget: float = 0.0) -> np.ndarray:
    """Simple-kriging weights ``[n, k]`` of ``k`` neighbours for each query point, exponential covariance.

    Solves ``C w = c`` per query, ``C_ij = exp(-|p_i - p_j| / corr_m) + nugget delta_ij``, ``c_i =
    exp(-|q - p_i| / corr_m)`` (covariances over the sill; ``nugget``: the noise variance over the
    sill, 0 for exact samples).

    Parameters
    ----------
    neighbours_m : array_like [n, k, 2]
        Neighbour positions of each query. [m]
    query_m : array_like [n, 2]
        Query positions. [m]
    corr_m : float
        Correlation distance. [m]
    nugget : float
        Noise variance of the samples over the sill (0: exact samples).
    """
    p = np.asarray(neighbours_m, dtype=float) - np.asarray(query_m, dtype=float)[:, None, :]
    x, y = p[..., 0], p[..., 1]
    dx, dy = x[:, :, None] - x[:, None, :], y[:, :, None] - y[:, None, :]
    d = np.sqrt(dx * dx + dy * dy)
    d *= -1.0 / corr_m
    cov = np.exp(d, out=d)  # [n, k, k], in place: the largest array of the solve
    if nugget:
        cov += nugget * np.eye(cov.shape[-1])
    rhs = np.exp(np.hypot(x, y) * (-1.0 / corr_m))
    return np.linalg.solve(cov, rhs[..., None])[..., 0]


def mean_per_position(xy_m, values) -> tuple[np.ndarray, np.ndarray]:
    """``(positions [m, 2], mean value at each)``: the samples at the same position averaged (several
    links of one user)."""
    xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    values = np.asarray(values, dtype=float).reshape(-1)
    unique, inverse = np.unique(xy, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    return unique, np.bincount(inverse, values) / np.bincount(inverse)


class ExponentialKriging:
    """Simple kriging (known mean 0) of a field sampled at positions, exponential covariance.

    Values at the same position are averaged first (several links of one user), so the covariance of
    the neighbours is never singular by repetition.

    Parameters
    ----------
    xy_m : array_like [m, 2]
        Sample positions. [m]
    values : array_like [m]
        Field values there (zero-mean field).
    corr_m : float
        Correlation distance of ``exp(-r / corr_m)``. [m]
    neighbors : int
        Nearest samples used per query (all when there are fewer). [count]
    nugget : float
        Noise variance of the (averaged) samples over the sill (0: exact samples).
    """

    def __init__(self, xy_m, values, *, corr_m: float, neighbors: int = 32, nugget: float = 0.0):
        xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
        values = np.asarray(values, dtype=float).reshape(-1)
        if len(xy) != len(values) or len(xy) == 0:
            raise UserError(f"kriging needs samples: {len(xy)} positions and {len(values)} values")
        if not (corr_m > 0 and neighbors >= 1):
            raise UserError(f"kriging needs corr_m > 0 and neighbors >= 1, got {corr_m}, {neighbors}")
        self.xy_m, self.values = mean_per_position(xy, values)
        self.corr_m, self.nugget = float(corr_m), float(nugget)
        self.neighbors = int(min(neighbors, len(self.xy_m)))
        self._tree = cKDTree(self.xy_m)

    def predict(self, xy_m) -> np.ndarray:
        """Kriged field ``[n]`` at the positions ``xy_m [n, 2]``."""
        q = np.asarray(xy_m, dtype=float).reshape(-1, 2)
        out = np.empty(len(q))
        for s in range(0, len(q), _CHUNK):
            part = q[s : s + _CHUNK]
            _, idx = self._tree.query(part, k=self.neighbors)
            idx = idx.reshape(len(part), self.neighbors)
            w = simple_kriging_weights(self.xy_m[idx], part, self.corr_m, nugget=self.nugget)
            out[s : s + _CHUNK] = np.einsum("nk,nk->n", w, self.values[idx])
        return out


def fit_exponential_variogram(xy_m, values, *, seed: int = 0) -> tuple[float, float, float]:
    """``(nugget tau^2, sill s^2, range l [m])`` of ``gamma(h) = tau^2 + s^2 (1 - exp(-h / l))``.

    The empirical semivariogram of ``values`` at the positions ``xy_m`` (one value per position; at
    most :data:`VARIOGRAM_SAMPLES` of them, a subset drawn with ``seed``): half the squared
    difference of every pair closer than :data:`VARIOGRAM_MAX_LAG_M`, in bins of
    :data:`VARIOGRAM_BIN_M`; the three parameters by least squares on the bins' means, weighted by
    the square root of their pair counts, from ``(0.1 var, 0.9 var, 50 m)``. Samples too sparse for
    that (fewer than 3 bins with pairs) give no nugget, the values' variance as the sill and the
    largest lag as the range.
    """
    from scipy.optimize import least_squares

    xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    values = np.asarray(values, dtype=float).reshape(-1)
    if len(xy) != len(values) or len(xy) < 3:
        raise UserError(
            f"a semivariogram needs at least 3 samples, got {len(xy)} positions, {len(values)} values"
        )
    rng = np.random.default_rng(seed)
    sub = rng.choice(len(xy), size=min(len(xy), VARIOGRAM_SAMPLES), replace=False)
    pairs = cKDTree(xy[sub]).query_pairs(VARIOGRAM_MAX_LAG_M, output_type="ndarray")
    v = values[sub]
    lag = np.linalg.norm(xy[sub][pairs[:, 0]] - xy[sub][pairs[:, 1]], axis=1)
    half_sq = 0.5 * (v[pairs[:, 0]] - v[pairs[:, 1]]) ** 2
    n_bins = int(VARIOGRAM_MAX_LAG_M // VARIOGRAM_BIN_M)
    bins = np.minimum((lag // VARIOGRAM_BIN_M).astype(int), n_bins - 1)
    count = np.bincount(bins, minlength=n_bins)
    ok = count > 0
    h = (np.arange(len(count)) * VARIOGRAM_BIN_M + 0.5 * VARIOGRAM_BIN_M)[ok]
    gamma = (np.bincount(bins, half_sq, minlength=len(count))[ok]) / count[ok]
    var = float(np.var(values)) or 1.0
    if ok.sum() < 3:  # too few samples within the largest lag to fit three parameters
        return 0.0, var, VARIOGRAM_MAX_LAG_M

    def misfit(p):
        tau2, s2, ell = np.exp(p)
        return np.sqrt(count[ok]) * (tau2 + s2 * (1.0 - np.exp(-h / ell)) - gamma)

    fit = least_squares(misfit, np.log([0.1 * var, 0.9 * var, 50.0]))
    nugget, sill, range_m = (float(x) for x in np.exp(fit.x))
    return nugget, sill, range_m
