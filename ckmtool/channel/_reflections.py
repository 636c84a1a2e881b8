"""Compiled loops of the reflected rays: the wall reflections' image-method search
(``World.wall_reflections``, :func:`ckmtool.channel._kernel._wall_power`) and the blocking test of
the legs of every reflected ray, walls and ground (:func:`ckmtool.channel._kernel._reflection_db`).

Both are loops with early exits: a wall is rejected after a few multiplications for most pairs,
and a pair or leg only meets the buildings taller than its lower end (a specular point lies between
the two ends' heights and below the roof). In NumPy each would be a dense ``[pairs, buildings]``
array pass; Numba compiles them to the same loops in machine code (``cache=True``: once per machine).

Buildings are rows ``(x_min, y_min, x_max, y_max, height)`` sorted tallest first, in float64.
"""

from __future__ import annotations

import numpy as np
from numba import njit

WALL_OFFSET_M = 0.01
"""The specular point is moved this far off its wall (outwards) for the legs' blocking test. [m]"""


@njit(cache=True, nogil=True)
def _n_taller(b, z):
    """Number of buildings (tallest first) at least ``z`` high (binary search)."""
    lo, hi = 0, b.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if b[mid, 4] >= z:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True, nogil=True)
def candidates(uav, gu, b):
    """Every (pair, wall) whose specular point lies inside the wall. [arrays of the hits]

    Returns ``(pair [m], spec [m, 3], d_r [m], sin_psi [m])``: the pair's index, the specular point
    (moved :data:`WALL_OFFSET_M` off the wall), the reflected length ``|u - g'|`` and the sine of
    the grazing angle ``(du + dg) / d_r``. Both ends must lie outside the wall's plane, so of the two
    walls of a building across one axis at most one can reflect a pair.
    """
    n = uav.shape[0]
    cap = max(16, n // 4)
    pair = np.empty(cap, np.int64)
    spec = np.empty((cap, 3))
    d_r = np.empty(cap)
    sin_psi = np.empty(cap)
    m = 0
    for i in range(n):
        # the ends as scalars (arrays here would be reloaded after every store to the outputs)
        ex, ey, ez = uav[i, 0], uav[i, 1], uav[i, 2]
        fx, fy, fz = gu[i, 0], gu[i, 1], gu[i, 2]
        kk = _n_taller(b, min(ez, fz))
        # the specular point's other coordinate lies between the ends': a wall outside that range
        # cannot reflect the pair (the exact test below would reject it too)
        xl, xh = min(ex, fx), max(ex, fx)
        yl, yh = min(ey, fy), max(ey, fy)
        for k in range(kk):
            h = b[k, 4]
            for axis in range(2):
                if axis == 0:
                    if b[k, 3] < yl or b[k, 1] > yh:
                        continue
                    ea, fa, eo, fo = ex, fx, ey, fy
                else:
                    if b[k, 2] < xl or b[k, 0] > xh:
                        continue
                    ea, fa, eo, fo = ey, fy, ex, fx
                lo, hi = b[k, axis], b[k, axis + 2]
                if ea < lo and fa < lo:
                    c, sign = lo, -1.0
                elif ea > hi and fa > hi:
                    c, sign = hi, 1.0
                else:
                    continue
                du = sign * (ea - c)
                dg = sign * (fa - c)
                s_ = du + dg
                # the specular point p = (dg e + du f) / (du + dg): tested without the division
                if ez * dg + fz * du > h * s_:  # above the roof (heights >= 0: never below ground)
                    continue
                other = 1 - axis
                ws = eo * dg + fo * du
                if ws < b[k, other] * s_ or ws > b[k, other + 2] * s_:
                    continue
                t = du / s_
                w = eo + t * (fo - eo)
                z = ez + t * (fz - ez)
                if m == cap:  # grow the outputs
                    cap *= 2
                    pair = _grow(pair, cap)
                    spec = _grow(spec, cap)
                    d_r = _grow(d_r, cap)
                    sin_psi = _grow(sin_psi, cap)
                across = s_
                dist = np.sqrt(across * across + (fo - eo) ** 2 + (fz - ez) ** 2)
                spec[m, axis] = c + sign * WALL_OFFSET_M
                spec[m, other] = w
                spec[m, 2] = z
                pair[m] = i
                d_r[m] = dist
                sin_psi[m] = across / dist
                m += 1
    return pair[:m], spec[:m], d_r[:m], sin_psi[:m]


@njit(cache=True, nogil=True)
def _grow(x, cap):
    """``x`` copied into a longer array of ``cap`` rows."""
    out = np.empty((cap,) + x.shape[1:], x.dtype)
    out[: len(x)] = x
    return out


@njit(cache=True, nogil=True)
def _hits_building(p, q, b, k):
    """Whether the segment ``p -> q`` passes through building ``k`` (slab test on the box ``[x0, x1] x
    [y0, y1] x [0, h]``; the horizontal bounding box of the part below the roof is tested first)."""
    dx, dy, dz = q[0] - p[0], q[1] - p[1], q[2] - p[2]
    ta, tb = 0.0, 1.0  # the part of the segment at or below the roof h
    if dz > 0.0:
        tb = min(1.0, (b[k, 4] - p[2]) / dz)
    elif dz < 0.0:
        ta = max(0.0, (b[k, 4] - p[2]) / dz)
    xa, xb = p[0] + ta * dx, p[0] + tb * dx
    ya, yb = p[1] + ta * dy, p[1] + tb * dy
    if max(xa, xb) <= b[k, 0] or min(xa, xb) >= b[k, 2] or max(ya, yb) <= b[k, 1] or min(ya, yb) >= b[k, 3]:
        return False  # that part's bounding box misses the footprint
    t0, t1 = 0.0, 1.0
    for axis in range(3):
        lo = b[k, axis] if axis < 2 else 0.0
        hi = b[k, axis + 2] if axis < 2 else b[k, 4]
        d = q[axis] - p[axis]
        if d == 0.0:
            if p[axis] <= lo or p[axis] >= hi:
                return False
        else:
            a0 = (lo - p[axis]) / d
            a1 = (hi - p[axis]) / d
            if a0 > a1:
                a0, a1 = a1, a0
            t0 = max(t0, a0)
            t1 = min(t1, a1)
            if t0 >= t1:
                return False
    return t0 < t1


@njit(cache=True, nogil=True)
def _blocked(p, q, b):
    """Whether the segment ``p -> q`` passes through a building, testing every building taller than
    its lower end (``b`` tallest first): the plain reference of :func:`_blocked_grid`."""
    for k in range(_n_taller(b, min(p[2], q[2]))):
        if _hits_building(p, q, b, k):
            return True
    return False


@njit(cache=True, nogil=True)
def _blocked_grid(p, q, b, grid, start, items, top, stamp, sid):
    """:func:`_blocked` through the footprint grid: :func:`_blocked_path` of the one leg ``p -> q``."""
    return _blocked_path(p, q, q, 1.0, b, grid, start, items, top, stamp, sid)


@njit(cache=True, nogil=True)
def _z_at(p, m, q, f, s):
    """Height of the path ``p -> m -> q`` at the fraction ``s`` of its horizontal projection."""
    if s <= f:
        return p[2] + (m[2] - p[2]) * (s / f)
    return m[2] + (q[2] - m[2]) * ((s - f) / (1.0 - f))


@njit(cache=True, nogil=True)
def _blocked_path(p, m, q, f, b, grid, start, items, top, stamp, sid):
    """Whether the path ``p -> m -> q`` passes through a building; ``m`` lies over the fraction ``f``
    (``0 < f <= 1``) of the horizontal segment ``p -> q`` and not above the chord (a straight leg:
    ``m = q, f = 1``; a ground-reflected ray: ``m`` its specular point at z = 0).

    The cells of :func:`footprint_grid` that the horizontal projection crosses are walked once (a
    2-D DDA, Amanatides & Woo 1987), only along the part below the tallest roof, each building
    tested once (``stamp``). In a cell, only the buildings taller than the path's lowest point in
    that cell can be hit there (``top``: the cell's tallest building; the items run tallest first),
    so a path skips the cells it crosses high up. A building is hit in some cell that it covers,
    where the path lies below its roof, so the pruning changes no result."""
    kk = _n_taller(b, min(p[2], m[2], q[2]))
    if kk == 0:
        return False
    x0, y0, cell, nx, ny = grid[0], grid[1], grid[2], int(grid[3]), int(grid[4])
    two = f < 1.0
    # the part below the tallest roof h (one interval: the path is convex)
    h = b[0, 4]
    if p[2] < h:
        ta = 0.0
    elif m[2] < h:
        ta = f * (p[2] - h) / (p[2] - m[2])
    elif two and q[2] < h:
        ta = f + (1.0 - f) * (m[2] - h) / (m[2] - q[2])
    else:
        return False
    if two and q[2] < h:
        tb = 1.0
    elif two and m[2] < h:
        tb = f + (1.0 - f) * (h - m[2]) / (q[2] - m[2])
    elif not two and m[2] < h:
        tb = 1.0
    else:
        tb = f * (h - p[2]) / (m[2] - p[2])
    # ... clipped to the grid's rectangle (no building outside it)
    dx, dy = q[0] - p[0], q[1] - p[1]
    for o, d, lo, hi in ((p[0], dx, x0, x0 + nx * cell), (p[1], dy, y0, y0 + ny * cell)):
        if d == 0.0:
            if o < lo or o > hi:
                return False
        else:
            a0, a1 = (lo - o) / d, (hi - o) / d
            if a0 > a1:
                a0, a1 = a1, a0
            ta, tb = max(ta, a0), min(tb, a1)
    if ta > tb:
        return False
    gx, gy = (p[0] + ta * dx - x0) / cell, (p[1] + ta * dy - y0) / cell
    ddx, ddy = (tb - ta) * dx / cell, (tb - ta) * dy / cell  # the clipped part, in cells
    ix, iy = min(nx - 1, max(0, int(np.floor(gx)))), min(ny - 1, max(0, int(np.floor(gy))))
    inf = np.inf
    sx = 1 if ddx > 0 else -1
    sy = 1 if ddy > 0 else -1
    tmx = ((ix + 1 - gx) / ddx if ddx > 0 else (ix - gx) / ddx) if ddx != 0.0 else inf
    tmy = ((iy + 1 - gy) / ddy if ddy > 0 else (iy - gy) / ddy) if ddy != 0.0 else inf
    tdx = 1.0 / abs(ddx) if ddx != 0.0 else inf
    tdy = 1.0 / abs(ddy) if ddy != 0.0 else inf
    t_in = 0.0
    for _ in range(nx + ny + 2):
        c = ix * ny + iy
        t_out = min(tmx, tmy, 1.0)
        s_in, s_out = ta + (tb - ta) * t_in, ta + (tb - ta) * t_out
        z_low = min(_z_at(p, m, q, f, s_in), _z_at(p, m, q, f, s_out))  # lowest point in the cell
        if s_in <= f <= s_out:
            z_low = min(z_low, m[2])
        if z_low < top[c]:
            for j in range(start[c], start[c + 1]):
                k = items[j]
                if k >= kk or b[k, 4] <= z_low:
                    break  # tallest first: the rest are lower than the path in this cell
                if stamp[k] == sid:
                    continue
                stamp[k] = sid
                if _hits_building(p, m, b, k) or (two and _hits_building(m, q, b, k)):
                    return True
        if min(tmx, tmy) > 1.0:
            break
        t_in = t_out
        if tmx < tmy:
            ix += sx
            tmx += tdx
        else:
            iy += sy
            tmy += tdy
        if ix < 0 or ix >= nx or iy < 0 or iy >= ny:
            break
    return False


@njit(cache=True, nogil=True)
def legs_clear(start, end, pair, spec, b, grid, start_, items, top):
    """Whether both legs ``start[pair] -> spec`` and ``spec -> end[pair]`` of each reflected ray miss
    every building (:func:`_blocked_grid`; ``grid, start_, items`` as for :func:`ground_rays`). [bool, m]"""
    out = np.empty(pair.shape[0], np.bool_)
    stamp = np.full(b.shape[0], -1, np.int64)
    for m in range(pair.shape[0]):
        i = pair[m]
        p, q = (start[i, 0], start[i, 1], start[i, 2]), (spec[m, 0], spec[m, 1], spec[m, 2])
        r = (end[i, 0], end[i, 1], end[i, 2])
        out[m] = not _blocked_grid(p, q, b, grid, start_, items, top, stamp, 2 * m) and not _blocked_grid(
            q, r, b, grid, start_, items, top, stamp, 2 * m + 1
        )
    return out


@njit(cache=True, nogil=True)
def ground_rays(uav, gu, los, b, min_distance_m, grid, start, items, top):
    """The ground-reflected rays of the LoS pairs whose two legs miss every building.

    Image method over flat ground: the specular point lies at the fraction ``z_u / (z_u + z_g)`` of
    the way from the UAV to the user, at z = 0. Returns ``(pair [m], psi [m], ratio [m])``: the
    pair's index, the grazing angle ``atan((z_u + z_g) / d_h)`` and ``max(d, d_min) / max(d_r,
    d_min)`` (direct over reflected length, both floored at ``min_distance_m``). ``grid, start,
    items, top``: :func:`footprint_grid` of ``b`` (``grid`` = its first five numbers as floats).
    """
    n = uav.shape[0]
    pair = np.empty(n, np.int64)
    psi = np.empty(n)
    ratio = np.empty(n)
    stamp = np.full(b.shape[0], -1, np.int64)
    m = 0
    for i in range(n):
        if not los[i]:
            continue
        # points as tuples: kept in registers through the walk
        u, g = (uav[i, 0], uav[i, 1], uav[i, 2]), (gu[i, 0], gu[i, 1], gu[i, 2])
        zs = u[2] + g[2]
        if zs <= 0.0:
            continue
        f = u[2] / zs
        spec = (u[0] + f * (g[0] - u[0]), u[1] + f * (g[1] - u[1]), 0.0)
        if f <= 0.0 or f >= 1.0:  # an end at z = 0 is its own specular point: one leg
            if _blocked_grid(u, g, b, grid, start, items, top, stamp, i):
                continue
        elif _blocked_path(u, spec, g, f, b, grid, start, items, top, stamp, i):  # both legs, one walk
            continue
        pair[m] = i
        psi[m], ratio[m] = ground_ray_terms(u, g, zs, min_distance_m)
        m += 1
    return pair[:m], psi[:m], ratio[:m]


@njit(cache=True, nogil=True, inline="always")
def ground_ray_terms(u, g, zs, min_distance_m):
    """``(psi, ratio)`` of a clear ground ray from ``u`` to ``g`` (``zs = z_u + z_g``): the grazing
    angle ``atan(zs / d_h)`` and ``max(d, d_min) / max(d_r, d_min)``."""
    dh = np.hypot(u[0] - g[0], u[1] - g[1])
    dist = np.sqrt(dh * dh + (u[2] - g[2]) ** 2)
    return np.arctan2(zs, dh), max(dist, min_distance_m) / max(np.hypot(dh, zs), min_distance_m)


GRID_CELL_M = 50.0
"""Side of the cells of :func:`footprint_grid` (about one building side). [m]"""


def footprint_grid(b: np.ndarray, cell_m: float = GRID_CELL_M):
    """Uniform grid of the footprints: ``(x0, y0, cell, nx, ny, start, items, top)``, the buildings of
    cell ``(i, j)`` being ``items[start[c]:start[c + 1]]`` with ``c = i * ny + j``, ascending (tallest
    first), and ``top[c]`` the height of its tallest building (0 for an empty cell)."""
    x0 = float(min(b[:, 0].min(), 0.0)) if len(b) else 0.0
    y0 = float(min(b[:, 1].min(), 0.0)) if len(b) else 0.0
    nx = max(1, int(np.ceil((float(b[:, 2].max()) - x0) / cell_m))) if len(b) else 1
    ny = max(1, int(np.ceil((float(b[:, 3].max()) - y0) / cell_m))) if len(b) else 1
    cells = [[] for _ in range(nx * ny)]
    for k, (bx0, by0, bx1, by1, _) in enumerate(b):
        i0, i1 = (min(nx - 1, max(0, int((v - x0) // cell_m))) for v in (bx0, bx1))
        j0, j1 = (min(ny - 1, max(0, int((v - y0) // cell_m))) for v in (by0, by1))
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                cells[i * ny + j].append(k)
    start = np.zeros(nx * ny + 1, np.int64)
    start[1:] = np.cumsum([len(c) for c in cells])
    items = np.array([k for c in cells for k in c], np.int64)
    top = np.array([float(b[c[0], 4]) if c else 0.0 for c in cells])
    return x0, y0, float(cell_m), nx, ny, start, items, top
