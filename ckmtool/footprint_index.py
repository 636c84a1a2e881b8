"""The uniform grid index of building footprints and its walk along a segment (compiled).

Shared by the world model's polygon kernels (:mod:`ckmtool.channel._polygon_direct`) and the field
map's city features (:mod:`ckmtool.ckm.city`), which must not depend on each other. A building is
listed in every cell its bounding box touches; a segment visits the cells within a margin of its
horizontal projection, column by column, and collects each listed building once, in ascending
index (the scenes' order: tallest first), so that a result does not depend on the grid.
:func:`tiered_grid` indexes the buildings by height tiers, for the polygon ray searches' reach disks
(:func:`ckmtool.channel._polygon_direct.reach_buildings`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

GRID_CELLS_PER_BUILDING = 1.0
"""The grid has about this many cells per building (at least one), square cells over the
footprints' extent: a city of evenly spread buildings lists about one to four per cell."""


def polygon_grid(bbox: np.ndarray):
    """Uniform grid over bounding boxes ``[B, 4]`` (float64 ``x0, y0, x1, y1``):
    ``(numbers [5] = (x0, y0, cell, nx, ny), start [nx ny + 1], items)`` (CSR, ascending building
    index per cell)."""
    nb = len(bbox)
    if nb == 0:
        return np.array([0.0, 0.0, 1.0, 1.0, 1.0]), np.zeros(2, np.int64), np.zeros(0, np.int64)
    x0, y0 = float(bbox[:, 0].min()), float(bbox[:, 1].min())
    wx, wy = float(bbox[:, 2].max()) - x0, float(bbox[:, 3].max()) - y0
    cell = max(np.sqrt(max(wx * wy, 1.0) / max(nb * GRID_CELLS_PER_BUILDING, 1.0)), 1.0)
    nx, ny = int(wx // cell) + 1, int(wy // cell) + 1
    cx0 = np.clip(((bbox[:, 0] - x0) // cell).astype(np.int64), 0, nx - 1)
    cx1 = np.clip(((bbox[:, 2] - x0) // cell).astype(np.int64), 0, nx - 1)
    cy0 = np.clip(((bbox[:, 1] - y0) // cell).astype(np.int64), 0, ny - 1)
    cy1 = np.clip(((bbox[:, 3] - y0) // cell).astype(np.int64), 0, ny - 1)
    cells, owners = [], []
    for b in range(nb):
        xs, ys = np.arange(cx0[b], cx1[b] + 1), np.arange(cy0[b], cy1[b] + 1)
        c = (xs[:, None] * ny + ys[None, :]).ravel()
        cells.append(c)
        owners.append(np.full(len(c), b, np.int64))
    cells, owners = np.concatenate(cells), np.concatenate(owners)
    order = np.lexsort((owners, cells))
    cells, owners = cells[order], owners[order]
    start = np.searchsorted(cells, np.arange(nx * ny + 1)).astype(np.int64)
    return np.array([x0, y0, cell, nx, ny], float), start, owners


@njit(cache=True, nogil=True, inline="always")
def column_rows(cx, ax, ay, bx, by, grow, gx0, gy0, cell, ny):
    """Where the horizontal segment ``a b`` meets grid column ``cx`` (its x range grown by ``grow``):
    ``(lo, hi, r0, r1)``, the x range of the segment's points there (empty when ``lo > hi``) and
    the rows ``r0 .. r1`` their y range, grown by ``grow``, touches."""
    lo = max(gx0 + cx * cell - grow, min(ax, bx))
    hi = min(gx0 + (cx + 1) * cell + grow, max(ax, bx))
    dx = bx - ax
    if abs(dx) > 1e-9:
        ya = ay + (lo - ax) / dx * (by - ay)
        yb = ay + (hi - ax) / dx * (by - ay)
    else:
        ya, yb = ay, by
    yl, yh = min(ya, yb) - grow, max(ya, yb) + grow
    r0 = max(np.int64(np.floor((yl - gy0) / cell)), 0)
    r1 = min(np.int64(np.floor((yh - gy0) / cell)), ny - 1)
    return lo, hi, r0, r1


SORT_HEAD_MAX = 32
"""Longer lists of candidates are sorted by NumPy's sort, shorter ones by insertion."""


@njit(cache=True, nogil=True)
def near_buildings(ax, ay, bx, by, grow, floor, tops, grid, start, items, stamp, tag, found):
    """Indices of the buildings listed in the grid cells within ``grow`` of the horizontal segment
    ``a b`` and taller than ``floor``, ascending (the scene's order), into ``found``; their number.
    ``stamp [B]`` marks a building once per pair (``tag``)."""
    gx0, gy0, cell, nx, ny = grid[0], grid[1], grid[2], np.int64(grid[3]), np.int64(grid[4])
    xl, xh = min(ax, bx) - grow, max(ax, bx) + grow
    c0 = max(np.int64(np.floor((xl - gx0) / cell)), 0)
    c1 = min(np.int64(np.floor((xh - gx0) / cell)), nx - 1)
    n = 0
    for cx in range(c0, c1 + 1):
        _, _, r0, r1 = column_rows(cx, ax, ay, bx, by, grow, gx0, gy0, cell, ny)
        for cy in range(r0, r1 + 1):
            c = cx * ny + cy
            for k in range(start[c], start[c + 1]):
                j = items[k]
                if stamp[j] != tag and tops[j] > floor:
                    stamp[j] = tag
                    found[n] = j
                    n += 1
    if n > SORT_HEAD_MAX:
        found[:n].sort()
    else:
        sort_head(found, n)
    return n


@njit(cache=True, nogil=True, inline="always")
def sort_head(a, n):
    """Sort ``a[:n]`` ascending in place (insertion sort: the few candidates or crossings of one
    segment)."""
    for i in range(1, n):
        v = a[i]
        j = i - 1
        while j >= 0 and a[j] > v:
            a[j + 1] = a[j]
            j -= 1
        a[j + 1] = v


HEIGHT_TIERS = 5
""":func:`tiered_grid` splits the buildings (tallest first) into this many tiers, each a quarter of
the next one's size (the last holds the lowest three quarters)."""


def tiered_grid(bbox: np.ndarray):
    """Grids of the buildings by height: the scene's order (tallest first) cut into
    :data:`HEIGHT_TIERS` ranges ``bounds[t]:bounds[t + 1]`` (each a quarter of the next), each range
    indexed by :func:`polygon_grid` on its own, so that a search around a point can ask the few tall
    buildings for a large radius and the many low ones for a small one.

    Returns ``(bounds [T + 1], numbers [T, 5], start, items)``: tier ``t``'s cell ``c`` lists the
    buildings ``items[start[s + c]:start[s + c + 1]]`` (global indices, ascending), ``s`` the sum
    of ``nx ny + 1`` over the tiers before it."""
    nb = len(bbox)
    cuts = [0] + [int(round(nb / 4.0**m)) for m in range(HEIGHT_TIERS - 1, 0, -1)] + [nb]
    bounds = np.maximum.accumulate(np.asarray(cuts, np.int64))
    numbers, starts, items = [], [], []
    n_items = 0
    for t in range(HEIGHT_TIERS):
        lo, hi = int(bounds[t]), int(bounds[t + 1])
        num, start, own = polygon_grid(bbox[lo:hi])
        numbers.append(num)
        starts.append(start + n_items)
        items.append(own + lo)
        n_items += len(own)
    return (
        bounds,
        np.ascontiguousarray(np.stack(numbers)),
        np.concatenate(starts).astype(np.int64),
        np.concatenate(items).astype(np.int64),
    )


@njit(cache=True, nogil=True)
def tier_box(t, x0, y0, x1, y1, floor, tops, numbers, start, items, stamp, tag, found, n):
    """Append to ``found[n:]`` the buildings of height tier ``t`` (:func:`tiered_grid`) listed in the
    cells that meet the box ``[x0, x1] x [y0, y1]`` and at least ``floor`` tall, each once per ``tag``
    (``stamp``); the new count. Unsorted."""
    s = 0
    for u in range(t):
        s += np.int64(numbers[u, 3]) * np.int64(numbers[u, 4]) + 1
    gx0, gy0, cell = numbers[t, 0], numbers[t, 1], numbers[t, 2]
    nx, ny = np.int64(numbers[t, 3]), np.int64(numbers[t, 4])
    c0 = max(np.int64(np.floor((x0 - gx0) / cell)), 0)
    c1 = min(np.int64(np.floor((x1 - gx0) / cell)), nx - 1)
    r0 = max(np.int64(np.floor((y0 - gy0) / cell)), 0)
    r1 = min(np.int64(np.floor((y1 - gy0) / cell)), ny - 1)
    for cx in range(c0, c1 + 1):
        for cy in range(r0, r1 + 1):
            c = s + cx * ny + cy
            for k in range(start[c], start[c + 1]):
                j = items[k]
                if stamp[j] != tag and tops[j] >= floor:
                    stamp[j] = tag
                    found[n] = j
                    n += 1
    return n


@njit(cache=True, nogil=True, inline="always")
def inside_polygon(verts, v0, v1, x, y):
    """Whether ``(x, y)`` lies inside the polygon ``verts[v0:v1]`` (crossing number, even-odd: a
    horizontal ray to +x crosses the sides that straddle ``y``)."""
    inside = False
    k = v1 - v0
    for c in range(k):
        d = c + 1 if c + 1 < k else 0
        xc, yc = verts[v0 + c, 0], verts[v0 + c, 1]
        xd, yd = verts[v0 + d, 0], verts[v0 + d, 1]
        if (yc > y) != (yd > y):
            if x < xc + (y - yc) * (xd - xc) / (yd - yc):
                inside = not inside
    return inside


@njit(cache=True, nogil=True, inline="always")
def box_distance(box, cx, cy):
    """Distance from ``(cx, cy)`` to the bounding box ``box`` (``x0, y0, x1, y1``; 0 inside). [m]"""
    px = max(box[0] - cx, 0.0, cx - box[2])
    py = max(box[1] - cy, 0.0, cy - box[3])
    return np.sqrt(px * px + py * py)


@njit(cache=True, nogil=True, inline="always")
def box_gap(a, b):
    """Distance between the bounding boxes ``a`` and ``b`` (0 where they meet). [m]"""
    ex = max(b[0] - a[2], 0.0, a[0] - b[2])
    ey = max(b[1] - a[3], 0.0, a[1] - b[3])
    return np.sqrt(ex * ex + ey * ey)
