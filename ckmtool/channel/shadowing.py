"""Spatially consistent log-normal shadowing: a Gaussian random field of the user's position.

Random Fourier features of the exponential correlation ``exp(-r / d_corr)`` (Gudmundson 1991),
tabulated once per scene on a lattice and bilinearly interpolated (``docs/channel.md``, section 4).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numba import njit

from ckmtool.channel.params import ChannelParams
from ckmtool.errors import UserError
from ckmtool.scene import Scene

__all__ = ["shadowing_field"]

_SHADOW_STREAM = 0x5AD0  # mixed into scene.seed so the shadowing stream is not reused elsewhere


@lru_cache(maxsize=16)
def _shadow_table(seed: int, lx: float, ly: float, corr_m: float, n_features: int, step_m: float):
    """Unit-variance field tabulated on a lattice over the scene: ``(table [ny, nx], step)``.

    Random Fourier features (Rahimi & Recht 2007) of the 2-D exponential kernel
    ``rho(r) = exp(-r / d_corr)``: its spectral density is the bivariate Cauchy law, sampled as
    ``k = g / (d_corr |w|)`` with ``g ~ N(0, I_2)``, ``w ~ N(0, 1)``; phases ``phi ~ U[0, 2 pi)``;
    ``F(x) = sqrt(2 / M) sum_m cos(k_m . x + phi_m)``. On the lattice the sum separates into two
    matrix products, ``cos(kx x + ky y + phi) = cos(kx x) cos(ky y + phi) - sin(kx x) sin(ky y + phi)``.
    The table is then standardised to zero mean and unit variance over the scene.
    """
    rng = np.random.default_rng([seed, _SHADOW_STREAM])
    g = rng.standard_normal((n_features, 2))
    w = np.abs(rng.standard_normal(n_features))
    k = g / (corr_m * np.maximum(w, 1e-12))[:, None]
    phi = rng.uniform(0.0, 2.0 * np.pi, n_features)
    step = max(step_m, np.sqrt(lx * ly / 4e6))
    xs = np.arange(int(np.ceil(lx / step)) + 2) * step
    ys = np.arange(int(np.ceil(ly / step)) + 2) * step
    ax = np.outer(xs, k[:, 0])
    ay = np.outer(ys, k[:, 1]) + phi
    f32 = np.float32
    table = np.cos(ay).astype(f32) @ np.cos(ax).astype(f32).T  # [ny, nx]
    table -= np.sin(ay).astype(f32) @ np.sin(ax).astype(f32).T
    table = table.astype(float)
    table -= table.mean()
    table /= table.std()
    table = table.astype(f32)
    table.setflags(write=False)
    return table, step


def shadowing_field(scene: Scene, xy_m, params: ChannelParams | None = None) -> np.ndarray:
    """Unit-variance shadowing field of ``scene`` at horizontal positions ``xy_m``. [-]

    A deterministic function of position and ``scene.seed`` (same seed, same field); multiply by
    sigma to get dB.

    Parameters
    ----------
    scene : Scene
        Supplies the seed and the extent of the tabulated field.
    xy_m : array_like [n, 2] or [2]
        Horizontal positions (x, y); outside the scene the value at the nearest edge is taken. [m]
    params : ChannelParams, optional
        ``shadow_corr_m``, ``shadow_features`` and ``shadow_grid_m`` are used.

    Returns
    -------
    numpy.ndarray [n]
        Field values, zero mean and unit variance over the scene. [-]

    Raises
    ------
    ValueError
        On NaN or infinite positions.

    Notes
    -----
    Random Fourier features (Rahimi & Recht 2007) of the exponential correlation of Gudmundson (1991)

    .. math::

        \\mathrm{E}[F(\\mathbf r) F(\\mathbf r + \\Delta)] = e^{-|\\Delta| / d_\\mathrm{corr}},
        \\qquad F(\\mathbf r) = \\sqrt{2/M} \\sum_{m=1}^{M} \\cos(\\mathbf k_m \\cdot \\mathbf r + \\phi_m),

    tabulated on a ``params.shadow_grid_m`` lattice over the scene and bilinearly interpolated.

    References
    ----------
    .. [1] M. Gudmundson (1991), "Correlation model for shadow fading in mobile radio systems",
       *Electronics Letters* 27(23), 2145-2146.
    .. [2] A. Rahimi, B. Recht (2007), "Random features for large-scale kernel machines", *NIPS 20*.
    """
    params = params or ChannelParams()
    xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    if not np.all(np.isfinite(xy)):
        raise UserError("xy_m contains NaN or infinite values")
    table, step = _table_for(scene, params)
    return _interp(table, step, xy[:, 0], xy[:, 1]).astype(float)


def _table_for(scene: Scene, params: ChannelParams):
    lx, ly, _ = scene.size_m
    return _shadow_table(
        scene.seed, lx, ly, params.shadow_corr_m, params.shadow_features, params.shadow_grid_m
    )


def _interp(table: np.ndarray, step: float, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of ``table [ny, nx]`` (lattice step ``step``) at ``(x, y)``. [float64]"""
    x, y = np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(y, dtype=float)
    return _interp_loop(table, np.float32(1.0 / step), x, y)


@njit(cache=True, nogil=True)
def interp_at(table, inv_step, x, y):
    """The field at one point ``(x, y)``: ``table [ny, nx]`` (float32) interpolated bilinearly on a
    lattice of step ``1 / inv_step`` (float32); outside the lattice the nearest edge's value. The
    position is rounded to float32, the weights are float64. [-]"""
    ny, nx = table.shape
    gx = min(max(np.float32(x) * inv_step, np.float32(0.0)), np.float32(nx - 1.001))
    gy = min(max(np.float32(y) * inv_step, np.float32(0.0)), np.float32(ny - 1.001))
    ix, iy = int(gx), int(gy)
    fx, fy = np.float64(gx) - ix, np.float64(gy) - iy
    t00, t01, t10, t11 = table[iy, ix], table[iy, ix + 1], table[iy + 1, ix], table[iy + 1, ix + 1]
    top = np.float64(t00) + np.float64(t01 - t00) * fx
    bot = np.float64(t10) + np.float64(t11 - t10) * fx
    return top + (bot - top) * fy


@njit(cache=True, nogil=True)
def _interp_loop(table, inv_step, x, y):
    out = np.empty(x.shape[0])
    for i in range(x.shape[0]):
        out[i] = interp_at(table, inv_step, x[i], y[i])
    return out
