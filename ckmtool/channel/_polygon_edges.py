"""Compiled search of the single-edge diffracted rays on footprint polygons (``diffraction: utd``):
:mod:`ckmtool.channel._edges` for prisms of any simple footprint.

A prism contributes its convex vertical corners (``z`` in ``[0, h]``; a reflex corner of a concave
footprint is no diffracting wedge) and its roof edges (each wall's top edge, at ``z = h``). A
corner between the walls ``c - 1 -> c`` and ``c -> c + 1`` of the counter-clockwise footprint has
the faces' outward normals ``n0``, ``nn`` (the walls turned clockwise), the edge ``n0 x nn`` (up)
and the exterior angle ``n pi`` with ``n = 1 + turn / pi``, ``turn`` the footprint's turning angle
there (``n = 1.5`` for a right angle, as for a box); a roof edge has the roof (up) and its wall as
faces, ``n = 1.5``. The Keller point, the wedge test (an end behind both faces sees no ray), the
UTD power, the bounds and the order of the traces are :mod:`ckmtool.channel._edges`'s; the legs are
tested against the prisms (:func:`ckmtool.channel._polygon_direct._leg_blocked`).

**Search** (``docs/channel.md`` section 8a). Not every edge of the city is examined: a corner only
where the reach disk of its roof allows a Keller point below it
(:func:`ckmtool.channel._polygon_direct.reach_buildings`), a building's edges only where the lower
end's horizon does not hide it (:func:`_visible`: a sweep out from that end, ring by ring, through
the grid cells where the tallest roof could still be seen, the facades of the buildings kept joining
the horizon). Every ray left out is above its roof or has a blocked leg; the bounds of the blocked
ones are left out of the trace's remainder too, so the power stays within ``rtol`` of the sum of
every clear ray (``exhaustive=True`` examines every edge, as before, for the tests).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ckmtool.channel._edges import _load, _maybe_between, _store
from ckmtool.channel._polygon_direct import _leg_blocked, leg_scratch, reach_buildings
from ckmtool.channel._reflections import WALL_OFFSET_M
from ckmtool.horizon import (
    _SECTORS,
    _hidden,
    _point_hidden,
    _visible,
)
from ckmtool.wedge import _axpy, _cross, _dot, _frame, _power_bound_framed, _sub, _unit, _wedge_power_framed

_SLACK_M = 0.02
"""What a diffraction point's traced leg may start outside its building's box or above its roof
(the leg starts ``WALL_OFFSET_M`` off the edge), with room to spare (the horizon's ``slack``,
:func:`ckmtool.horizon._hidden`). [m]"""


@njit(cache=True, nogil=True, inline="always")
def _corners_possible(box, a, g):
    """:func:`ckmtool.channel._edges._corners_possible` on the footprint's bounding box: it bounds
    the Keller point's height from below (the nearest point to the lower end no farther, the
    farthest corner from the higher end no nearer than the footprint's own), so a False is exact."""
    x0, y0, x1, y1, h = box[0], box[1], box[2], box[3], box[4]
    lo, hi = (g, a) if g[2] <= a[2] else (a, g)
    if lo[2] > h:
        return False
    px, py = max(x0 - lo[0], 0.0, lo[0] - x1), max(y0 - lo[1], 0.0, lo[1] - y1)
    qx, qy = max(abs(hi[0] - x0), abs(hi[0] - x1)), max(abs(hi[1] - y0), abs(hi[1] - y1))
    d_lo, d_hi = math.hypot(px, py), math.hypot(qx, qy)
    return lo[2] + (hi[2] - lo[2]) * d_lo / max(d_lo + d_hi, 1e-9) <= h * (1.0 + 1e-9) + 1e-9


@njit(cache=True, nogil=True, inline="always")
def _corner(verts, v0, k, c, h, a, g):
    """Vertical corner ``c`` of the prism ``verts[v0:v0 + k]``: ``(ok, q, edge, n0, nn, n)``."""
    up = (0.0, 0.0, 1.0)
    p = c - 1 if c > 0 else k - 1
    d = c + 1 if c + 1 < k else 0
    cx, cy = verts[v0 + c, 0], verts[v0 + c, 1]
    tpx, tpy = cx - verts[v0 + p, 0], cy - verts[v0 + p, 1]
    tnx, tny = verts[v0 + d, 0] - cx, verts[v0 + d, 1] - cy
    lp, ln = math.hypot(tpx, tpy), math.hypot(tnx, tny)
    if lp <= 0.0 or ln <= 0.0:
        return False, up, up, up, up, 1.5
    tpx, tpy, tnx, tny = tpx / lp, tpy / lp, tnx / ln, tny / ln
    turn = math.atan2(tpx * tny - tpy * tnx, tpx * tnx + tpy * tny)
    n0, nn = (tpy, -tpx, 0.0), (tny, -tnx, 0.0)
    if not 1e-9 < turn < math.pi - 1e-6:  # reflex, straight, or a needle (float32 vertices): no wedge
        return False, up, up, n0, nn, 1.5
    n = 1.0 + turn / math.pi
    edge = _unit(_cross(n0, nn))
    if ((a[0] - cx) * n0[0] + (a[1] - cy) * n0[1] < 0 and (a[0] - cx) * nn[0] + (a[1] - cy) * nn[1] < 0) or (
        (g[0] - cx) * n0[0] + (g[1] - cy) * n0[1] < 0 and (g[0] - cx) * nn[0] + (g[1] - cy) * nn[1] < 0
    ):
        return False, up, edge, n0, nn, n
    if not _maybe_between(a[0] - cx, a[1] - cy, g[0] - cx, g[1] - cy, a[2], g[2], 0.0, h):
        return False, up, edge, n0, nn, n
    ra, rg = math.hypot(a[0] - cx, a[1] - cy), math.hypot(g[0] - cx, g[1] - cy)
    zq = a[2] + (g[2] - a[2]) * ra / max(ra + rg, 1e-9)
    return 0.0 <= zq <= h, (cx, cy, zq), edge, n0, nn, n


@njit(cache=True, nogil=True, inline="always")
def _roof(verts, v0, k, c, h, a, g):
    """Roof edge of wall ``c -> c + 1`` of the prism: ``(ok, q, edge, n0, nn, n)``."""
    up = (0.0, 0.0, 1.0)
    d = c + 1 if c + 1 < k else 0
    px, py = verts[v0 + c, 0], verts[v0 + c, 1]
    tx, ty = verts[v0 + d, 0] - px, verts[v0 + d, 1] - py
    length = math.hypot(tx, ty)
    if length <= 0.0:
        return False, up, up, up, up, 1.5
    tx, ty = tx / length, ty / length
    nn = (ty, -tx, 0.0)
    edge = _cross(up, nn)
    pa = nn[0] * (a[0] - px) + nn[1] * (a[1] - py)
    pg = nn[0] * (g[0] - px) + nn[1] * (g[1] - py)
    if (pa < 0 and a[2] < h) or (pg < 0 and g[2] < h):
        return False, up, edge, up, nn, 1.5
    la, lg = tx * (a[0] - px) + ty * (a[1] - py), tx * (g[0] - px) + ty * (g[1] - py)
    if not _maybe_between(pa, a[2] - h, pg, g[2] - h, la, lg, 0.0, length):
        return False, up, edge, up, nn, 1.5
    ra, rg = math.hypot(pa, a[2] - h), math.hypot(pg, g[2] - h)
    lq = la + (lg - la) * ra / max(ra + rg, 1e-9)
    return 0.0 <= lq <= length, (px + lq * tx, py + lq * ty, h), edge, up, nn, 1.5


@njit(cache=True, nogil=True, inline="always")
def _building_edges(
    j, verts, offsets, boxes, a, g, d, k, min_power, corners, bound, ns, owner, rays, n_c, left
):
    """Append the bounded rays of building ``j``'s corners (when ``corners``) and roof edges;
    ``(n_c, left)``."""
    h = np.float64(boxes[j, 4])
    v0 = offsets[j]
    kk = offsets[j + 1] - v0
    for e in range(2 * kk):
        if e < kk:
            if not corners:
                continue
            ok, q, edge, n0, nn, n = _corner(verts, v0, kk, e, h, a, g)
        else:
            ok, q, edge, n0, nn, n = _roof(verts, v0, kk, e - kk, h, a, g)
        if not ok:
            continue
        v1, v2 = _sub(q, a), _sub(g, q)
        s1, s2 = math.sqrt(_dot(v1, v1)), math.sqrt(_dot(v2, v2))
        if s1 < 1e-6 or s2 < 1e-6:
            continue
        ki, ko = (v1[0] / s1, v1[1] / s1, v1[2] / s1), (v2[0] / s2, v2[1] / s2, v2[2] / s2)
        frame = _frame(ki, ko, edge, n0, nn, n)
        p = _power_bound_framed(ki, frame, s1, s2, k, n) * (d / (s1 + s2)) ** 2
        if p >= min_power:
            bound[n_c] = p
            ns[n_c] = n
            owner[n_c] = j
            _store(rays[n_c], q, n0, nn, ki, s1, s2, frame)
            n_c += 1
            left += p
    return n_c, left


@njit(cache=True, nogil=True)
def horizons(lows, slots, verts, offsets, boxes, grid, start, items, slopes, kept_all, n_kept):
    """The horizon of each lower end ``lows[i]`` (:func:`_visible`) into ``slopes[slots[i]]``
    ``[S, R]``, its buildings into ``kept_all[slots[i]]`` and their number (``-1``: the sweep gave
    up) into ``n_kept[slots[i]]``, for :func:`edge_power`. A horizon depends on its lower end only,
    so a caller keeps it for every pair and every call with that end."""
    nb = boxes.shape[0]
    stamp, found, tops, cuts = leg_scratch(offsets, boxes)
    kmax = 0
    for j in range(nb):
        kmax = max(kmax, offsets[j + 1] - offsets[j])
    ang, rs = np.empty(kmax + 1), np.empty(_SECTORS + 2)
    grid2 = grid.reshape(1, 5)
    for i in range(lows.shape[0]):
        lo = (lows[i, 0], lows[i, 1], lows[i, 2])
        s = slots[i]
        n_kept[s] = _visible(
            lo,
            verts,
            offsets,
            boxes,
            tops,
            tops[0],  # tallest first
            _SLACK_M,
            grid2,
            start,
            items,
            slopes[s],
            stamp,
            i,
            found,
            kept_all[s],
            ang,
            rs,
        )


@njit(cache=True, nogil=True)
def edge_power(
    uav,
    gu,
    rows,
    verts,
    offsets,
    boxes,
    grid,
    start,
    items,
    tiers,
    t_numbers,
    t_start,
    t_items,
    k,
    etas,
    min_power,
    exhaustive,
    hidx,
    slopes,
    kept_all,
    n_kept,
    rtol=0.01,
):
    """:func:`ckmtool.channel._edges.edge_power` for prisms (``verts`` float64, ``offsets``,
    ``boxes`` float32 bounding boxes and roofs, tallest first; ``grid, start, items`` of
    :func:`ckmtool.footprint_index.polygon_grid`, ``tiers, t_numbers, t_start, t_items`` of
    :func:`ckmtool.footprint_index.tiered_grid`; ``etas [B]`` each building's complex
    permittivity, of both faces of its wedges). [-, len(rows)]

    The edges examined: the corners of the buildings whose box meets the reach disk of their roof
    (:func:`ckmtool.channel._polygon_direct.reach_buildings`: a corner outside it has its Keller
    point above the roof) and the roof edges of every building, less the buildings that the lower
    end's horizon hides (:func:`_hidden`: each of their rays has a blocked leg). Left out of the
    bounds' sum too, those blocked rays can only stop the trace earlier: the power is still within
    ``rtol`` of the sum of every clear ray (``exhaustive`` examines every edge, for the tests).
    A traced ray whose point the horizon hides (:func:`_point_hidden`) is blocked without walking
    its legs. The lower ends' horizons come computed (:func:`horizons`): pair ``m``'s is
    ``slopes[hidx[m]]``, its buildings ``kept_all[hidx[m], :n_kept[hidx[m]]]`` (``-1``: every
    building, each tested against the horizon); ``hidx`` is not read when ``exhaustive``.
    """
    nb = boxes.shape[0]
    n_edges = 2 * offsets[nb] if nb else 1
    out = np.zeros(rows.shape[0])
    stamp, found, tops, cuts = leg_scratch(offsets, boxes)
    bound = np.empty(n_edges)
    ns = np.empty(n_edges)
    owner = np.empty(n_edges, np.int64)
    rays = np.empty((n_edges, 28))
    near = np.empty(max(nb, 1), np.int64)
    near_stamp = np.full(max(nb, 1), -1, np.int64)
    reach_mark = np.full(max(nb, 1), -1, np.int64)
    slope, kept = slopes[0], kept_all[0]
    sid = 0
    # the number of buildings the horizon keeps; -1: every building (exhaustive, or the sweep gave up)
    n_v = -1
    for m in range(rows.shape[0]):
        i = rows[m]
        a, g = (uav[i, 0], uav[i, 1], uav[i, 2]), (gu[i, 0], gu[i, 1], gu[i, 2])
        d = math.sqrt(_dot(_sub(g, a), _sub(g, a)))
        n_c, left = 0, 0.0
        lo = (g, a) if g[2] <= a[2] else (a, g)
        lo = lo[0]
        if not exhaustive and nb:
            hi = a if g[2] <= a[2] else g
            n_r = reach_buildings(
                lo, hi, lo[2], tops, boxes, tiers, t_numbers, t_start, t_items, near_stamp, m, near
            )
            for r in range(n_r):
                reach_mark[near[r]] = m
            h = hidx[m]
            slope, kept, n_v = slopes[h], kept_all[h], n_kept[h]
        for r in range(n_v if n_v >= 0 else nb):
            j = kept[r] if n_v >= 0 else r
            if not exhaustive and n_v < 0 and _hidden(boxes[j], tops[j], lo, slope, _SLACK_M):
                continue
            corners = (exhaustive or reach_mark[j] == m) and _corners_possible(boxes[j], a, g)
            n_c, left = _building_edges(
                j,
                verts,
                offsets,
                boxes,
                a,
                g,
                d,
                k,
                min_power,
                corners,
                bound,
                ns,
                owner,
                rays,
                n_c,
                left,
            )
        total = 0.0
        for c in np.argsort(-bound[:n_c]):
            if left < rtol * total:
                break
            left -= bound[c]
            q, n0, nn, ki, s1, s2, frame = _load(rays[c])
            off = _axpy(WALL_OFFSET_M, _unit((n0[0] + nn[0], n0[1] + nn[1], n0[2] + nn[2])), q)
            if not (
                (not exhaustive and _point_hidden(off, lo, slope))
                or _leg_blocked(
                    off, g, verts, offsets, boxes, grid, start, items, tops, stamp, sid + 1, found, cuts
                )
                or _leg_blocked(
                    a, off, verts, offsets, boxes, grid, start, items, tops, stamp, sid, found, cuts
                )
            ):
                scale = (d / (s1 + s2)) ** 2
                total += min(_wedge_power_framed(ki, frame, s1, s2, k, etas[owner[c]], ns[c]) * scale, 1.0)
            sid += 2
        out[m] = total
    return out
