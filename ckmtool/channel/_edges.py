"""Compiled search of the single-edge diffracted rays (``diffraction: utd``,
:func:`ckmtool.channel._kernel._utd_edge_power`).

Every building contributes eight straight edges: its four vertical corners (``z`` in ``[0, h]``) and
its four roof edges (at ``z = h``). For each pair and edge the diffraction point is found by
Keller's law (the point of the edge's line where the unfolded path is straight: at the fraction
``r_a / (r_a + r_b)`` of the way along the edge, ``r`` the ends' distances to the line); it must lie
on the edge, with both ends outside the wedge (not behind both faces). Its UTD power is
:func:`ckmtool.wedge.wedge_power` (the form of :func:`ckmtool.channel.formulas.wedge_diffraction_power`,
which is the float64 reference the tests compare this with). An angle-only
:func:`ckmtool.wedge.power_bound` orders a
pair's rays; they are traced (both legs tested against the buildings,
:func:`ckmtool.channel._reflections._blocked_grid`, then the exact power) until what the bounds
leave is negligible (:func:`edge_power`).

Buildings are rows ``(x_min, y_min, x_max, y_max, height)`` sorted tallest first, in float64.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ckmtool.channel._reflections import WALL_OFFSET_M, _blocked_grid
from ckmtool.wedge import (
    _axpy,
    _cross,
    _dot,
    _frame,
    _power_bound_framed,
    _sub,
    _unit,
    _wedge_power_framed,
)

_SURE = 1e-9
"""Relative margin of the cheap pre-tests (:func:`_corners_possible`, :func:`_wedge`): outside it they
decide what the exact ``hypot`` forms decide, inside it those forms are evaluated. [-]"""


@njit(cache=True, nogil=True, inline="always")
def _maybe_between(ua, va, ug, vg, la, lg, e0, e1):
    """False only when the Keller point ``l = la + (lg - la) r_a / (r_a + r_g)``, ``r = |(u, v)|``, lies
    off ``[e0, e1]`` by more than the relative margin ``_SURE``: the ``sqrt`` form of the
    ``hypot`` test of :func:`_wedge`, which it lets through whenever that test could pass."""
    ra, rg = math.sqrt(ua * ua + va * va), math.sqrt(ug * ug + vg * vg)
    lq = la + (lg - la) * ra / max(ra + rg, 1e-9)
    tol = _SURE * (abs(la) + abs(lg) + abs(e0) + abs(e1) + 1.0)
    return e0 - tol <= lq <= e1 + tol


@njit(cache=True, nogil=True, inline="always")
def _wedge(b, j, e, a, g):
    """Edge ``e`` (0-3 vertical corners, 4-7 roof edges) of building ``j`` as seen by the ends
    ``a, g``: ``(ok, q, edge, n0, nn)``, ``q`` the Keller point, ``ok`` False when it is off the edge
    or an end lies behind both faces."""
    x0, y0, x1, y1, h = b[j, 0], b[j, 1], b[j, 2], b[j, 3], b[j, 4]
    up = (0.0, 0.0, 1.0)
    if e < 4:  # corners (x0, y0), (x1, y0), (x1, y1), (x0, y1)
        sx = -1.0 if e == 0 or e == 3 else 1.0
        sy = -1.0 if e < 2 else 1.0
        cx, cy = (x0 if sx < 0 else x1), (y0 if sy < 0 else y1)
        n0, nn = (sx, 0.0, 0.0), (0.0, sy, 0.0)
        edge = (0.0, 0.0, sx * sy)
        if ((a[0] - cx) * sx < 0 and (a[1] - cy) * sy < 0) or ((g[0] - cx) * sx < 0 and (g[1] - cy) * sy < 0):
            return False, up, edge, n0, nn
        if not _maybe_between(a[0] - cx, a[1] - cy, g[0] - cx, g[1] - cy, a[2], g[2], 0.0, h):
            return False, up, edge, n0, nn
        ra, rg = math.hypot(a[0] - cx, a[1] - cy), math.hypot(g[0] - cx, g[1] - cy)
        zq = a[2] + (g[2] - a[2]) * ra / max(ra + rg, 1e-9)
        return 0.0 <= zq <= h, (cx, cy, zq), edge, n0, nn
    along_x = e < 6  # roof edges: along x at y0, y1; along y at x0, x1
    s = -1.0 if e % 2 == 0 else 1.0
    if along_x:
        e0, e1, wall = x0, x1, (y0 if s < 0 else y1)
        pa, pg, la, lg = a[1] - wall, g[1] - wall, a[0], g[0]
        nn = (0.0, s, 0.0)
    else:
        e0, e1, wall = y0, y1, (x0 if s < 0 else x1)
        pa, pg, la, lg = a[0] - wall, g[0] - wall, a[1], g[1]
        nn = (s, 0.0, 0.0)
    edge = _cross(up, nn)
    if (pa * s < 0 and a[2] < h) or (pg * s < 0 and g[2] < h):
        return False, up, edge, up, nn
    if not _maybe_between(pa, a[2] - h, pg, g[2] - h, la, lg, e0, e1):
        return False, up, edge, up, nn
    ra, rg = math.hypot(pa, a[2] - h), math.hypot(pg, g[2] - h)
    lq = la + (lg - la) * ra / max(ra + rg, 1e-9)
    q = (lq, wall, h) if along_x else (wall, lq, h)
    return e0 <= lq <= e1, q, edge, up, nn


@njit(cache=True, nogil=True, inline="always")
def _ray(a, g, b, j, e, k):
    """The ray ``a -> q -> g`` round edge ``e`` of building ``j``: ``(ok, q, n0, nn, ki, s1, s2, frame,
    bound)`` with ``bound`` its :func:`ckmtool.wedge.power_bound` over free space at the length ``s1 + s2`` (multiply
    by ``(d / (s1 + s2))^2`` for the direct length ``d``); ``ok`` False when there is no such ray."""
    ok, q, edge, n0, nn = _wedge(b, j, e, a, g)
    zero = (0.0, 0.0, 0.0)
    if ok:
        v1, v2 = _sub(q, a), _sub(g, q)
        s1, s2 = math.sqrt(_dot(v1, v1)), math.sqrt(_dot(v2, v2))
        if s1 >= 1e-6 and s2 >= 1e-6:
            ki, ko = (v1[0] / s1, v1[1] / s1, v1[2] / s1), (v2[0] / s2, v2[1] / s2, v2[2] / s2)
            frame = _frame(ki, ko, edge, n0, nn, 1.5)
            return True, q, n0, nn, ki, s1, s2, frame, _power_bound_framed(ki, frame, s1, s2, k, 1.5)
    return False, q, n0, nn, zero, 1.0, 1.0, (zero, zero, zero, zero, 0.0, 0.0), 0.0


@njit(cache=True, nogil=True, inline="always")
def _corners_possible(b, j, a, g):
    """Whether a corner of building ``j`` can hold a Keller point below its roof: the point's height
    ``z_g + (z_a - z_g) r_g / (r_a + r_g)`` is at least its value at the footprint's nearest point to
    ``g`` and its farthest corner from ``a``.

    That value is ``z_lo + (z_hi - z_lo) d_lo / (d_lo + d_hi) <= h``, i.e. ``d_lo (z_hi - h) <=
    d_hi (h - z_lo)``: decided from ``sqrt`` distances when the two sides differ by more than the
    relative margin ``_SURE`` (far more than either form's rounding), by the ``hypot`` form otherwise,
    so the answer is the ``hypot`` form's."""
    x0, y0, x1, y1, h = b[j, 0], b[j, 1], b[j, 2], b[j, 3], b[j, 4]
    lo, hi = (g, a) if g[2] <= a[2] else (a, g)
    if lo[2] > h:
        return False
    px, py = max(x0 - lo[0], 0.0, lo[0] - x1), max(y0 - lo[1], 0.0, lo[1] - y1)
    qx, qy = max(abs(hi[0] - x0), abs(hi[0] - x1)), max(abs(hi[1] - y0), abs(hi[1] - y1))
    d_lo, d_hi = math.sqrt(px * px + py * py), math.sqrt(qx * qx + qy * qy)
    margin = d_lo * (hi[2] - h) - d_hi * (h - lo[2])  # (d_lo + d_hi) (z - h)
    tol = _SURE * (d_lo + d_hi + 1.0) * (abs(hi[2]) + abs(h) + 1.0)
    if margin < -tol:
        return True
    if margin > tol:
        return False
    d_lo, d_hi = math.hypot(px, py), math.hypot(qx, qy)
    return lo[2] + (hi[2] - lo[2]) * d_lo / max(d_lo + d_hi, 1e-9) <= h


@njit(cache=True, nogil=True)
def edge_power(uav, gu, rows, b, grid, start, items, top, k, eta, min_power, rtol=0.01):
    """Summed power of the clear single-edge rays of pairs ``rows``, over free space. [-, len(rows)]

    Per pair, the :func:`ckmtool.wedge.power_bound` of every edge that can hold a ray; the rays are then traced
    exactly (legs, :func:`ckmtool.wedge.wedge_power`) in decreasing order of their bounds until the bounds left
    add up to less than ``rtol`` times the power found (so the untraced ones change the sum by less
    than ``10 log10(1 + rtol)`` = 0.04 dB). Rays bounded below ``min_power`` are never traced."""
    out = np.zeros(rows.shape[0])
    stamp = np.full(b.shape[0], -1, np.int64)
    bound = np.empty(8 * b.shape[0])
    rays = np.empty((8 * b.shape[0], 28))  # each bounded ray's geometry, for its trace
    sid = 0
    for m in range(rows.shape[0]):
        i = rows[m]
        a, g = (uav[i, 0], uav[i, 1], uav[i, 2]), (gu[i, 0], gu[i, 1], gu[i, 2])
        d = math.sqrt(_dot(_sub(g, a), _sub(g, a)))
        xl, xh, yl, yh = min(a[0], g[0]), max(a[0], g[0]), min(a[1], g[1]), max(a[1], g[1])
        n_c, left = 0, 0.0
        for j in range(b.shape[0]):
            corners = _corners_possible(b, j, a, g)
            over_x = b[j, 0] <= xh and b[j, 2] >= xl  # a roof edge's Keller point lies between the ends
            over_y = b[j, 1] <= yh and b[j, 3] >= yl
            for e in range(8):
                if (e < 4 and not corners) or (4 <= e < 6 and not over_x) or (e >= 6 and not over_y):
                    continue
                ok, q, n0, nn, ki, s1, s2, frame, p = _ray(a, g, b, j, e, k)
                if not ok:
                    continue
                p *= (d / (s1 + s2)) ** 2
                if p >= min_power:
                    bound[n_c] = p
                    _store(rays[n_c], q, n0, nn, ki, s1, s2, frame)
                    n_c += 1
                    left += p
        total = 0.0
        for c in np.argsort(-bound[:n_c]):
            if left < rtol * total:
                break
            left -= bound[c]
            q, n0, nn, ki, s1, s2, frame = _load(rays[c])
            off = _axpy(WALL_OFFSET_M, _unit((n0[0] + nn[0], n0[1] + nn[1], n0[2] + nn[2])), q)
            # the user's leg first: shorter, and blocked more often than the UAV's
            if not (
                _blocked_grid(off, g, b, grid, start, items, top, stamp, sid + 1)
                or _blocked_grid(a, off, b, grid, start, items, top, stamp, sid)
            ):
                scale = (d / (s1 + s2)) ** 2
                total += min(_wedge_power_framed(ki, frame, s1, s2, k, eta, 1.5) * scale, 1.0)
            sid += 2
        out[m] = total
    return out


@njit(cache=True, nogil=True, inline="always")
def _store(row, q, n0, nn, ki, s1, s2, frame):
    """One ray's geometry into ``row [28]`` (:func:`_load` reads it back)."""
    edge, f0, fn, t0, phi_i, phi_d = frame
    for o, v in enumerate((q, n0, nn, ki, edge, f0, fn, t0)):
        row[3 * o], row[3 * o + 1], row[3 * o + 2] = v
    row[24], row[25], row[26], row[27] = s1, s2, phi_i, phi_d


@njit(cache=True, nogil=True, inline="always")
def _load(row):
    """``(q, n0, nn, ki, s1, s2, frame)`` stored by :func:`_store`."""
    q, n0, nn, ki = _vec(row, 0), _vec(row, 3), _vec(row, 6), _vec(row, 9)
    frame = (_vec(row, 12), _vec(row, 15), _vec(row, 18), _vec(row, 21), row[26], row[27])
    return q, n0, nn, ki, row[24], row[25], frame


@njit(cache=True, nogil=True, inline="always")
def _vec(row, o):
    return (row[o], row[o + 1], row[o + 2])
