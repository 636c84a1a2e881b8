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
import threading

import numpy as np
from numba import njit

from ckmtool.channel._edges import _load, _maybe_between, _store
from ckmtool.channel._polygon_direct import _leg_blocked, leg_scratch, reach_buildings
from ckmtool.channel._reflections import WALL_OFFSET_M
from ckmtool.footprint_index import sort_head
from ckmtool.wedge import _axpy, _cross, _dot, _frame, _power_bound_framed, _sub, _unit, _wedge_power_framed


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


_SECTORS = 64
"""Sectors of the lower end's horizon (:func:`_add_walls`), equal in the diamond angle
(:func:`_diamond`)."""

_RINGS = np.array(
    [0.0, 6.0, 12.0, 20.0, 30.0, 45.0, 65.0, 90.0, 130.0, 180.0, 250.0, 350.0, 500.0, 700.0, 1000.0]
    + [1400.0, 2000.0, 2800.0, 4000.0, 5600.0, 8000.0, 11000.0, 16000.0, 1e300]
)
"""The distances of the horizon's rings, from the lower end: the sweep (:func:`_visible`) goes out
ring by ring, and a ring's blocking slope counts the walls wholly nearer than its inner radius. [m]"""

_GIVE_UP = 0.5
"""The sweep (:func:`_visible`) gives up once it has met this fraction of the buildings (a sparse
city hides little): every building that the horizon built so far does not hide is examined then
(and the horizon still serves the traces, :func:`_point_hidden`)."""

_SLACK_M = 0.02
"""What a diffraction point's traced leg may start outside its building's box or above its roof
(the leg starts ``WALL_OFFSET_M`` off the edge), with room to spare. [m]"""

_MARGIN_M = 1e-3
"""Height and distance margin of the horizon's blocking test, far beyond float64 rounding. [m]"""


@njit(cache=True, nogil=True, inline="always")
def _norm(x, y):
    """``sqrt(x^2 + y^2)`` (``math.hypot`` calls the C library; these lengths need no guard)."""
    return math.sqrt(x * x + y * y)


@njit(cache=True, nogil=True, inline="always")
def _diamond(dx, dy):
    """The diamond angle of ``(dx, dy) != 0``, in ``[0, 4)``: monotone in the polar angle, 0 along
    ``+x``, 1 along ``+y``, 2 along ``-x``, 3 along ``-y`` (one division, no ``atan2``)."""
    if dy >= 0.0:
        return dy / (dx + dy) if dx >= 0.0 else 1.0 - dx / (dy - dx)
    return 2.0 - dy / (-dx - dy) if dx < 0.0 else 3.0 + dx / (dx - dy)


@njit(cache=True, nogil=True, inline="always")
def _direction(p):
    """The unit direction of diamond angle ``p`` (the inverse of :func:`_diamond`)."""
    p = p % 4.0
    q = math.floor(p)
    f = p - q
    if q == 0:
        x, y = 1.0 - f, f
    elif q == 1:
        x, y = -f, 1.0 - f
    elif q == 2:
        x, y = f - 1.0, -f
    else:
        x, y = f, f - 1.0
    r = _norm(x, y)
    return x / r, y / r


_DIRS = np.array([_direction.py_func(4.0 * s / _SECTORS) for s in range(_SECTORS)])
"""The unit directions of the sectors' first bounding rays (sector ``s`` spans the diamond angles
``[4 s / S, 4 (s + 1) / S]``)."""


@njit(cache=True, nogil=True, inline="always")
def _wrap(d):
    """A difference of diamond angles into ``(-2, 2]``."""
    if d > 2.0:
        return d - 4.0
    if d <= -2.0:
        return d + 4.0
    return d


@njit(cache=True, nogil=True, inline="always")
def _faces(verts, v0, k, c, lx, ly):
    """Whether wall ``c`` of the prism ``verts[v0:v0 + k]`` (from vertex ``c`` to the next) faces the
    point ``(lx, ly)``: the point lies strictly on its outer side."""
    cc, dd = c % k, (c + 1) % k
    px, py = verts[v0 + cc, 0] - lx, verts[v0 + cc, 1] - ly
    tx, ty = verts[v0 + dd, 0] - verts[v0 + cc, 0], verts[v0 + dd, 1] - verts[v0 + cc, 1]
    return ty * px - tx * py < -1e-9 * _norm(tx, ty) * _norm(px, py)


@njit(cache=True, nogil=True)
def _add_walls(j, lo, verts, offsets, tops, slope, ang, rs):
    """Add building ``j``'s walls to the lower end's horizon ``slope [S, R]`` (``ang, rs``
    scratch of ``k + 1`` and ``S + 2``).

    ``slope[s, k]`` is the steepest ``(top - z_lo - _MARGIN_M) / r`` of the facades added that every
    ray from ``lo`` within sector ``s`` crosses, ``r`` the farthest such crossing, with
    ``r + _MARGIN_M`` below ring ``k``'s inner radius (so the slopes grow with ``k``). A facade is
    a chain of consecutive walls that face ``lo`` (``lo`` strictly on their outer side): a ray
    strictly between its ends meets it at a wall or at a vertex between two such walls, where it
    enters the footprint. So a straight leg from ``lo`` to a point within sector ``s`` in ring
    ``k`` or beyond that rises by less than ``slope[s, k]`` per metre enters a prism below its
    roof, before the point, and :func:`ckmtool.channel._polygon_direct._leg_blocked` finds it
    blocked. The farthest crossing of a wall within a sector is at one of its ends there (a
    vertex, or the sector's bounding ray)."""
    lx, ly, lz = lo
    rise = np.float64(tops[j]) - lz - _MARGIN_M
    if not rise > 0.0:
        return
    w = 4.0 / _SECTORS
    n_r = _RINGS.shape[0]
    v0 = offsets[j]
    k = offsets[j + 1] - v0
    # a wall that does not face lo, to start the chains after
    first = -1
    for c in range(k):
        if not _faces(verts, v0, k, c, lx, ly):
            first = c
            break
    if first < 0:
        return  # lo inside the footprint
    c = first + 1
    done = 0
    while done < k:
        if not _faces(verts, v0, k, c, lx, ly):
            c += 1
            done += 1
            continue
        # a facade: walls c0 .. c1 - 1 (vertices c0 .. c1), angles decreasing along it
        c0 = c
        while done < k:
            if not _faces(verts, v0, k, c, lx, ly):
                break
            c += 1
            done += 1
        c1 = c
        m = c1 - c0
        ang[0] = _diamond(verts[v0 + c0 % k, 0] - lx, verts[v0 + c0 % k, 1] - ly)
        for i in range(1, m + 1):
            q = (c0 + i) % k
            ang[i] = ang[i - 1] + _wrap(
                _diamond(verts[v0 + q, 0] - lx, verts[v0 + q, 1] - ly) - (ang[i - 1] % 4.0)
            )
        a_lo, a_hi = ang[m], ang[0]
        s_lo = math.ceil((a_lo + 1e-9) / w)
        s_hi = math.floor((a_hi - 1e-9) / w) - 1
        if s_hi < s_lo or s_hi - s_lo >= _SECTORS:
            continue
        for s_ in range(s_hi - s_lo + 1):
            rs[s_] = 0.0
        for i in range(m):  # wall i from vertex i (angle ang[i]) down to vertex i + 1
            qa, qb = (c0 + i) % k, (c0 + i + 1) % k
            ax, ay = verts[v0 + qa, 0] - lx, verts[v0 + qa, 1] - ly
            bx, by = verts[v0 + qb, 0] - lx, verts[v0 + qb, 1] - ly
            hi_a, lo_a = ang[i], ang[i + 1]
            nx_, ny_ = ay - by, bx - ax
            cl = nx_ * ax + ny_ * ay
            e0 = max(s_lo, math.floor(lo_a / w))
            e1 = min(s_hi, math.ceil(hi_a / w) - 1)
            for s_ in range(e0, e1 + 1):
                if lo_a >= s_ * w:
                    r0 = _norm(bx, by)
                else:
                    u = _DIRS[s_ % _SECTORS]
                    r0 = cl / (nx_ * u[0] + ny_ * u[1])
                if hi_a <= (s_ + 1) * w:
                    r1 = _norm(ax, ay)
                else:
                    u = _DIRS[(s_ + 1) % _SECTORS]
                    r1 = cl / (nx_ * u[0] + ny_ * u[1])
                rs[s_ - s_lo] = max(rs[s_ - s_lo], r0, r1)
        for s_ in range(s_lo, s_hi + 1):
            r = rs[s_ - s_lo] * (1.0 + 1e-9) + 1e-9
            q = s_ % _SECTORS
            sl = rise / r
            kk = 0
            while kk < n_r and not _RINGS[kk] > r + _MARGIN_M:
                kk += 1
            while kk < n_r:
                if slope[q, kk] >= sl:
                    break
                slope[q, kk] = sl
                kk += 1


@njit(cache=True, nogil=True, inline="always")
def _hidden(b, top, lo, slope):
    """Whether the lower end's horizon (:func:`_add_walls`) hides the whole building (box ``b``, roof
    ``top``; grown by :data:`_SLACK_M`, where its traced legs start): every leg from ``lo`` to it
    crosses a wall below its roof, so that each of its rays is blocked."""
    lx, ly, lz = lo
    x0, y0, x1, y1 = b[0] - _SLACK_M, b[1] - _SLACK_M, b[2] + _SLACK_M, b[3] + _SLACK_M
    if x0 <= lx <= x1 and y0 <= ly <= y1:
        return False
    near = _norm(max(x0 - lx, 0.0, lx - x1), max(y0 - ly, 0.0, ly - y1))
    rise = (np.float64(top) + _SLACK_M - lz) / near
    ring = 0
    while _RINGS[ring + 1] <= near:
        ring += 1
    pa = _diamond(x0 - lx, y0 - ly)
    d1 = _wrap(_diamond(x1 - lx, y0 - ly) - pa)
    d2 = _wrap(_diamond(x1 - lx, y1 - ly) - pa)
    d3 = _wrap(_diamond(x0 - lx, y1 - ly) - pa)
    w = 4.0 / _SECTORS
    s0 = math.floor((pa + min(0.0, d1, d2, d3)) / w)
    s1 = math.floor((pa + max(0.0, d1, d2, d3)) / w)
    for s_ in range(s0, s1 + 1):
        if not rise < slope[s_ % _SECTORS, ring]:
            return False
    return True


@njit(cache=True, nogil=True, inline="always")
def _point_hidden(p, lo, slope):
    """Whether the lower end's horizon hides the point ``p``: the straight leg from ``lo`` to it
    crosses a facade below its roof (:func:`_add_walls`), so
    :func:`ckmtool.channel._polygon_direct._leg_blocked` finds it blocked."""
    dx, dy = p[0] - lo[0], p[1] - lo[1]
    r = _norm(dx, dy)
    if not r > 0.0:
        return False
    ring = 0
    while _RINGS[ring + 1] <= r:
        ring += 1
    q = np.int64(_diamond(dx, dy) / (4.0 / _SECTORS)) % _SECTORS
    return (p[2] - lo[2]) / r < slope[q, ring]


@njit(cache=True, nogil=True)
def _polygon_cells(t, px, py, nv, numbers, start, items, stamp, tag, found, n):
    """Append to ``found[n:]`` the buildings of height tier ``t`` listed in the grid cells that meet
    the convex polygon ``px[:nv], py[:nv]``, each once (``stamp``, ``tag``); the new count."""
    s = 0
    for u in range(t):
        s += np.int64(numbers[u, 3]) * np.int64(numbers[u, 4]) + 1
    gx0, gy0, cell = numbers[t, 0], numbers[t, 1], numbers[t, 2]
    nx, ny = np.int64(numbers[t, 3]), np.int64(numbers[t, 4])
    xl, xh = np.inf, -np.inf
    for v in range(nv):
        xl, xh = min(xl, px[v]), max(xh, px[v])
    c0 = max(np.int64(np.floor((xl - _MARGIN_M - gx0) / cell)), 0)
    c1 = min(np.int64(np.floor((xh + _MARGIN_M - gx0) / cell)), nx - 1)
    for cx in range(c0, c1 + 1):
        sx0 = max(gx0 + cx * cell - _MARGIN_M, xl)
        sx1 = min(gx0 + (cx + 1) * cell + _MARGIN_M, xh)
        yl, yh = np.inf, -np.inf
        for v in range(nv):
            if sx0 <= px[v] <= sx1:
                yl, yh = min(yl, py[v]), max(yh, py[v])
            u = v + 1 if v + 1 < nv else 0
            ex = px[u] - px[v]
            if ex != 0.0:
                for xs in (sx0, sx1):
                    f = (xs - px[v]) / ex
                    if 0.0 <= f <= 1.0:
                        y = py[v] + f * (py[u] - py[v])
                        yl, yh = min(yl, y), max(yh, y)
        if not yl <= yh:
            continue
        r0 = max(np.int64(np.floor((yl - _MARGIN_M - gy0) / cell)), 0)
        r1 = min(np.int64(np.floor((yh + _MARGIN_M - gy0) / cell)), ny - 1)
        for cy in range(r0, r1 + 1):
            c = s + cx * ny + cy
            for kk in range(start[c], start[c + 1]):
                j = items[kk]
                if stamp[j] != tag:
                    stamp[j] = tag
                    found[n] = j
                    n += 1
    return n


@njit(cache=True, nogil=True)
def _visible(lo, verts, offsets, boxes, tops, grid, start, items, slope, stamp, tag, found, kept, ang, rs):
    """The buildings that the lower end's horizon does not hide, ascending, into ``kept``; their
    number. A sweep out from ``lo`` ring by ring (:data:`_RINGS`): in each ring, the grid cells of
    the sectors where the tallest roof could still be seen in that ring are searched (each run of
    such sectors, at most a quarter turn, in a convex quadrilateral about its part of the ring); a
    building found that the horizon does not hide (:func:`_hidden`) is kept and its walls join the
    horizon (:func:`_add_walls`). Every building left out is hidden by walls nearer than it, or lies
    wholly where the tallest roof would be hidden, so each of its rays is blocked. ``ang, rs`` are
    the scratch of :func:`_add_walls`. ``-1`` where the sweep gives up (:data:`_GIVE_UP`)."""
    lx, ly, lz = lo
    slope[:, :] = -np.inf
    n_r = _RINGS.shape[0]
    g0 = grid[0]
    far = 0.0
    for x_ in (g0[0], g0[0] + g0[2] * g0[3]):
        for y_ in (g0[1], g0[1] + g0[2] * g0[4]):
            far = max(far, _norm(x_ - lx, y_ - ly))
    px, py = np.empty(4), np.empty(4)
    n_kept = 0
    n_found = 0
    active = np.empty(_SECTORS, np.bool_)
    h_max = np.float64(tops[0]) + _SLACK_M - lz
    for ring in range(n_r - 1):
        r_in, r_out = _RINGS[ring], _RINGS[ring + 1]
        if r_in > far + 1.0:
            break
        # the sectors where the tallest roof could still be seen in the ring
        some = False
        for s_ in range(_SECTORS):
            active[s_] = not h_max < slope[s_, ring] * r_in
            some = some or active[s_]
        if not some:
            break
        n = 0
        s_ = 0
        while s_ < _SECTORS:
            if not active[s_]:
                s_ += 1
                continue
            e = s_ + 1
            while e < _SECTORS and active[e] and e % (_SECTORS // 4) != 0:
                e += 1
            # the wedge [s_ w, e w] (at most a quarter turn) within the ring, in a convex quadrilateral
            ax, ay = _DIRS[s_ % _SECTORS]
            bx, by = _DIRS[e % _SECTORS]
            cos_half = math.sqrt(max(0.5 * (1.0 + ax * bx + ay * by), 1e-12))
            ro = min(r_out, far + 1.0) / cos_half
            px[0], py[0] = lx + r_in * ax, ly + r_in * ay
            px[1], py[1] = lx + ro * ax, ly + ro * ay
            px[2], py[2] = lx + ro * bx, ly + ro * by
            px[3], py[3] = lx + r_in * bx, ly + r_in * by
            n = _polygon_cells(0, px, py, 4, grid, start, items, stamp, tag, found, n)
            s_ = e
        n_found += n
        if n_found > boxes.shape[0] * _GIVE_UP:
            return -1  # hides little here: every building is cheaper
        for m in range(n):
            j = found[m]
            if _hidden(boxes[j], tops[j], lo, slope):
                continue  # and stays hidden: the horizon only grows
            kept[n_kept] = j
            n_kept += 1
            _add_walls(j, lo, verts, offsets, tops, slope, ang, rs)
    if n_kept > 32:
        kept[:n_kept].sort()
    else:
        sort_head(kept, n_kept)
    return n_kept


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


def horizon_arrays(n: int, n_buildings: int):
    """Room for ``n`` horizons of a scene of ``n_buildings`` (:func:`horizons`): ``(slopes [n, S, R],
    kept_all [n, B] int32, n_kept [n])``."""
    return (
        np.full((n, _SECTORS, _RINGS.shape[0]), -np.inf),
        np.zeros((n, max(n_buildings, 1)), np.int32),
        np.full(n, -1, np.int64),
    )


class HorizonCache:
    """The lower ends' horizons (:func:`horizons`) of one scene, kept across calls: a mission asks
    for the same users slot after slot, so each user's horizon is swept once (exact: a horizon
    depends on its lower end only). At most :attr:`capacity` are kept; when a call needs more room
    the cache starts afresh. Hold :attr:`lock` while using :meth:`chunks` and :attr:`arrays`."""

    capacity = 1024
    """Horizons kept (about 12 kB each, plus 4 bytes per building)."""

    def __init__(self, lookup, n_buildings: int):
        self._lookup = lookup  # (lows, slots, slopes, kept_all, n_kept) -> None: fills the slots
        self._index: dict[bytes, int] = {}
        self._nb = n_buildings
        self.arrays = self._allocate(1)
        self.lock = threading.RLock()

    def _allocate(self, n: int):
        return horizon_arrays(n, self._nb)

    def chunks(self, lows: np.ndarray, exhaustive: bool, workers_map):
        """``(rows, hidx)`` over runs of the sorted lower ends ``lows [n, 3]``: a slice of the rows and
        each row's horizon slot, every slot filled (``workers_map(fn, n)`` runs ``fn`` over slices of
        ``range(n)``, :func:`ckmtool.channel._kernel._map_slices`). ``exhaustive``: one run, no horizons."""
        n = len(lows)
        if exhaustive or n == 0:
            yield slice(0, n), np.zeros(n, np.int64)
            return
        new = np.ones(n, bool)
        new[1:] = np.any(lows[1:] != lows[:-1], axis=1)
        group = np.cumsum(new) - 1
        firsts = np.flatnonzero(new)
        per = self.capacity // 2
        for g0 in range(0, len(firsts), per):
            g1 = min(g0 + per, len(firsts))
            r0, r1 = firsts[g0], (firsts[g1] if g1 < len(firsts) else n)
            keys = [lows[i].tobytes() for i in firsts[g0:g1]]
            missing = [m for m, key in enumerate(keys) if key not in self._index]
            if len(self._index) + len(missing) > self.capacity:
                self._index, missing = {}, list(range(len(keys)))
            need = len(self._index) + len(missing)
            if need > len(self.arrays[2]):
                grown = self._allocate(min(self.capacity, max(need, 2 * len(self.arrays[2]))))
                for old, big in zip(self.arrays, grown, strict=True):
                    big[: len(old)] = old
                self.arrays = grown
            base = len(self._index)
            for s, m in enumerate(missing):
                self._index[keys[m]] = base + s
            if missing:
                which = firsts[g0:g1][missing]
                slots = np.arange(base, base + len(missing), dtype=np.int64)

                def fill(sl, which=which, slots=slots):
                    self._lookup(lows[which[sl]], slots[sl], *self.arrays)

                workers_map(fill, len(missing))
            slot_of = np.array([self._index[key] for key in keys], np.int64)
            yield slice(r0, r1), slot_of[group[r0:r1] - g0]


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
            if not exhaustive and n_v < 0 and _hidden(boxes[j], tops[j], lo, slope):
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
