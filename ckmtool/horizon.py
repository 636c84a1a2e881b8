"""The horizon of a point near the ground among footprint prisms: which buildings, and which points,
every straight leg from it reaches only through a wall below a roof (compiled).

Shared by the world model's single-edge search on polygons
(:mod:`ckmtool.channel._polygon_edges`) and the field map's ray features
(:mod:`ckmtool.ckm._ray_search`), which must not depend on each other. The horizon of a lower end
``lo`` is a table of blocking slopes over sectors (equal in the diamond angle) and rings (distances
from ``lo``), built by a sweep out from ``lo`` that adds each visible building's facades
(:func:`_visible`, :func:`_add_walls`). A leg from ``lo`` to a point that rises by less than its
sector's and ring's slope per metre enters a prism below its roof before the point
(:func:`_point_hidden`); a building whose box the horizon covers so has every leg to it blocked
(:func:`_hidden`). ``slack`` is how far outside its building's box, or above its roof, a leg may
start (the callers' offsets). The buildings' vertices are counter-clockwise; ``tops`` need not be
sorted (the sweep is given the tallest roof). :func:`double_reach_m` bounds how far from the lower
end a second-order wall reflection can bounce (the world's and the map's two-wall searches).
"""

from __future__ import annotations

import math
import threading

import numpy as np
from numba import njit

from ckmtool.footprint_index import sort_head

_SECTORS = 64
"""Sectors of the lower end's horizon (:func:`_add_walls`), equal in the diamond angle
(:func:`_diamond`)."""

_RINGS = np.array(
    [0.0, 6.0, 12.0, 20.0, 30.0, 45.0, 65.0, 90.0, 130.0, 180.0, 250.0, 350.0, 500.0, 700.0, 1000.0]
    + [1400.0, 2000.0, 2800.0, 4000.0, 5600.0, 8000.0, 11000.0, 16000.0, 1e300]
)
"""The distances of the horizon's rings, from the lower end: the sweep (:func:`_visible`) goes out
ring by ring, and a ring's blocking slope counts the walls wholly nearer than its inner radius. [m]"""

PRUNE_MIN_BUILDINGS = 200
"""A scene of fewer buildings is searched without horizons: the sweep costs more than it saves
there (its small buildings hide little from the street). [-]"""

_GIVE_UP = 0.5
"""The sweep (:func:`_visible`) gives up once it has met this fraction of the buildings (a sparse
city hides little): every building that the horizon built so far does not hide is examined then
(and the horizon still serves the traces, :func:`_point_hidden`)."""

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
def _hidden(b, top, lo, slope, slack):
    """Whether the lower end's horizon (:func:`_add_walls`) hides the whole building (box ``b``, roof
    ``top``; grown by ``slack``, where its traced legs start): every leg from ``lo`` to it crosses a
    wall below its roof, so that each of its rays is blocked."""
    lx, ly, lz = lo
    x0, y0, x1, y1 = b[0] - slack, b[1] - slack, b[2] + slack, b[3] + slack
    if x0 <= lx <= x1 and y0 <= ly <= y1:
        return False
    near = _norm(max(x0 - lx, 0.0, lx - x1), max(y0 - ly, 0.0, ly - y1))
    rise = (np.float64(top) + slack - lz) / near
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
def _visible(lo, verts, offsets, boxes, tops, h_top, slack, grid, start, items, slope, stamp, tag, found, kept,
             ang, rs):  # fmt: skip
    """The buildings that the lower end's horizon does not hide, ascending, into ``kept``; their
    number (``h_top`` the tallest roof, ``slack`` that of :func:`_hidden`). A sweep out from ``lo`` ring by ring (:data:`_RINGS`): in each ring, the grid cells of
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
    h_max = np.float64(h_top) + slack - lz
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
            if _hidden(boxes[j], tops[j], lo, slope, slack):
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
def double_reach_m(lz, hz, top, length):
    """How far from a path's lower end a bounce point at most ``top`` high can lie when the rest of
    the path is at most ``length`` long horizontally: ``rho length / (1 - 2 rho)``, ``rho = (top -
    z_l) / (z_h - z_l)``; inf for ``rho >= 1/2``.

    A second-order wall reflection has the horizontal legs ``a, b, c`` (higher end -> ``s_1`` ->
    ``s_2`` -> lower end), and the unfolded path is straight, so ``s_1`` lies at the height
    ``z_l + (z_h - z_l) (b + c) / (a + b + c)``: at most ``top`` iff ``b + c <= k a``, ``k = rho /
    (1 - rho)``; with ``a <= d + b + c`` (``d`` the ends' horizontal distance) that gives ``b + c <=
    k d / (1 - k) = rho d / (1 - 2 rho)``, and both points lie within ``b + c`` of the lower end
    (``length = d``). ``s_2`` at most ``top_2`` high: ``c <= k_2 (a + b)`` with ``a + b <= d + 2 b +
    c`` and ``b <= r_1``, the same bound with ``length = d + 2 r_1``."""
    dz = hz - lz
    if not dz > 1e-6:
        return np.inf
    rho = max((top - lz) / dz, 0.0)
    if rho >= 0.5 - 1e-9:
        return np.inf
    return rho * length / (1.0 - 2.0 * rho)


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

    def __init__(self, lookup, n_buildings: int, capacity: int | None = None):
        if capacity is not None:
            self.capacity = int(capacity)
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
