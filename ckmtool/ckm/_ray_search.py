"""Compiled search of :mod:`ckmtool.ckm.rays`: the edge and wall rays of blocked links, leg-tested.

One loop per link (float64): the buildings listed in the footprints' grid cells within ``band`` of
its horizontal segment (:func:`ckmtool.footprint_index.near_buildings`); for each of their vertices
the vertical corner's and the roof edge's Keller point and the wall's specular point
(:mod:`ckmtool.ckm.rays`, module docstring), the candidates that pass the cheap tests (on the edge,
inside the ellipse, knife-edge power above the floor) leg-tested by :func:`segment_blocker`. Returns
the clear rays' geometry; the UTD powers and the per-link sums stay in NumPy. Never imports the
world model.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ckmtool.ckm.city import KNIFE_EDGE_V_MIN
from ckmtool.footprint_index import box_distance, box_gap, inside_polygon, near_buildings
from ckmtool.horizon import _SECTORS, _point_hidden, _visible, double_reach_m
from ckmtool.wedge import wedge_power

_TWO_PI = 2.0 * math.pi
EDGE_COLUMNS = 10
"""Columns of a clear edge ray: ``power, v, phi_low, phi_high, wedge_n, vertical, s1, s2, sin_beta,
wedge_power``; the last is the ray's UTD power over free space at ``s1 + s2`` for a wedge of its
building's material, from the higher end (:func:`ckmtool.wedge.wedge_power`; 0 when the search
keeps every candidate, ``wedges=False``: those maps price their rays on a perfectly conducting
wedge instead)."""
WALL_COLUMNS = 2
"""Columns of a clear wall ray: ``d_r, sin_psi``."""


@njit(cache=True, nogil=True, inline="always")
def _knife_edge_j_db(v):
    """``J(v)`` of :func:`ckmtool.ckm.city.knife_edge_j_db`, one float64 value. [dB]"""
    if not v > KNIFE_EDGE_V_MIN:
        return 0.0
    a = v - 0.1
    return 6.9 + 20.0 * math.log10(math.sqrt(a * a + 1.0) + a)


SHADOW_CACHE = 4
"""Blockers remembered per end of a link (:func:`segment_blocker`'s ``hints``)."""
_NO_HINTS = np.full(1, -1, np.int64)


@njit(cache=True, nogil=True, inline="always")
def _to_front(hints, j):
    """Move building ``j`` to the front of ``hints`` (inserted when absent, the last one dropped)."""
    k = hints.shape[0] - 1
    for i in range(hints.shape[0]):
        if hints[i] == j or hints[i] < 0:
            k = i
            break
    for i in range(k, 0, -1):
        hints[i] = hints[i - 1]
    hints[0] = j


@njit(cache=True, nogil=True, inline="always")
def _prism_blocks(j, px, py, pz, dx, dy, dz, dh, vertex, first, bbox, tops, cross):
    """Whether a positive length of the segment ``p -> p + (dx, dy, dz)`` (``dz >= 0``, horizontal
    length ``dh``) lies inside building ``j``'s prism; ``cross`` a work buffer for the crossings."""
    qx, qy = px + dx, py + dy
    # bounding-box slab test in 2-D
    if max(px, qx) < bbox[j, 0] or min(px, qx) > bbox[j, 2]:
        return False
    if max(py, qy) < bbox[j, 1] or min(py, qy) > bbox[j, 3]:
        return False
    top = tops[j]
    # the part of the segment below the roof: t < t_roof
    if dz > 1e-12:
        t_roof = (top - pz) / dz
    else:
        t_roof = np.inf if pz < top else -np.inf
    if t_roof <= 0.0:
        return False
    v0, v1 = first[j], first[j + 1]
    k = v1 - v0
    if dh < 1e-9:  # vertical segment: inside the footprint (even-odd rule)?
        return inside_polygon(vertex, v0, v1, px, py)
    ex, ey = dx / dh, dy / dh
    nc = 0
    for c in range(k):
        e = c + 1 if c + 1 < k else 0
        rx0, ry0 = vertex[v0 + c, 0] - px, vertex[v0 + c, 1] - py
        rx1, ry1 = vertex[v0 + e, 0] - px, vertex[v0 + e, 1] - py
        u0, u1 = ry0 * ex - rx0 * ey, ry1 * ex - rx1 * ey
        if (u0 > 0) != (u1 > 0):  # half-open rule: a line through a vertex crosses once
            s0, s1 = rx0 * ex + ry0 * ey, rx1 * ex + ry1 * ey
            t = (s0 + (s1 - s0) * (u0 / (u0 - u1))) / dh
            # insertion into the sorted crossings
            i = nc
            while i > 0 and cross[i - 1] > t:
                cross[i] = cross[i - 1]
                i -= 1
            cross[i] = t
            nc += 1
    hi_t = min(1.0, t_roof)
    for p in range(0, nc - 1, 2):
        lo_c, hi_c = max(cross[p], 0.0), min(cross[p + 1], hi_t)
        if hi_c - lo_c > 0.0:
            return True
    return False


@njit(cache=True, nogil=True)
def segment_blocker(px, py, pz, qx, qy, qz, hints, vertex, first, bbox, tops, grid, start, items, stamp,
                    tag, found, cross, roof):  # fmt: skip
    """A building that blocks the segment ``p -> q`` (a positive length of it inside the prism of
    its footprint from 0 to its roof), or -1 when it misses every building. The buildings of
    ``hints`` (-1: none) are tried first: the blockers of the last legs from the same end usually
    block the next (a shadow cache). Then the buildings of the grid cells the horizontal segment
    visits below ``roof`` (the tallest roof: only that part can meet a prism) and taller than its
    lower end; ``stamp``/``tag`` mark each once, ``found`` and ``cross`` are work buffers
    (buildings, one footprint's crossings)."""
    if pz > qz:
        px, py, pz, qx, qy, qz = qx, qy, qz, px, py, pz
    dx, dy, dz = qx - px, qy - py, qz - pz
    dh = math.sqrt(dx * dx + dy * dy)
    roof = roof * (1.0 + 1e-9) + 1e-9
    if pz > roof:
        return -1
    cx, cy = qx, qy  # the end of the part below the roof
    if qz > roof:
        f = (roof - pz) / dz
        cx, cy = px + f * dx, py + f * dy
    for h in range(hints.shape[0]):
        j = hints[h]
        if j < 0:
            break
        if _prism_blocks(j, px, py, pz, dx, dy, dz, dh, vertex, first, bbox, tops, cross):
            return j
    n = near_buildings(px, py, cx, cy, 0.0, pz, tops, grid, start, items, stamp, tag, found)
    for m in range(n):
        j = found[m]
        if _prism_blocks(j, px, py, pz, dx, dy, dz, dh, vertex, first, bbox, tops, cross):
            return j
    return -1


@njit(cache=True, nogil=True)
def segment_clear(px, py, pz, qx, qy, qz, vertex, first, bbox, tops, grid, start, items, stamp, tag,
                  found, cross):  # fmt: skip
    """Whether the segment ``p -> q`` misses every building (:func:`segment_blocker`)."""
    return (
        segment_blocker(px, py, pz, qx, qy, qz, _NO_HINTS, vertex, first, bbox, tops, grid, start, items, stamp,
                        tag, found, cross, np.max(tops) if tops.shape[0] else 0.0) < 0
    )  # fmt: skip


@njit(cache=True, nogil=True, inline="always")
def _grow(buf, n):
    """``buf`` with room for row ``n`` (doubled when full)."""
    if n < buf.shape[0]:
        return buf
    bigger = np.empty((2 * buf.shape[0], buf.shape[1]), buf.dtype)
    bigger[: buf.shape[0]] = buf
    return bigger


@njit(cache=True, nogil=True, inline="always")
def _corner_angle(x, y, vx, vy, angle0, exterior):
    """Angle of ``(x, y)`` round the corner at ``(vx, vy)`` from its first face, over its exterior angle."""
    ang = math.atan2(y - vy, x - vx) - angle0
    ang = ang - _TWO_PI * math.floor(ang / _TWO_PI)
    return ang / max(exterior, 1e-9)


@njit(cache=True, nogil=True, inline="always")
def _roof_angle(off, z):
    """Angle round a roof edge from the roof face over the top, over the right-angled wedge's 1.5 pi."""
    ang = math.pi - math.atan2(z, off)
    ang = ang - _TWO_PI * math.floor(ang / _TWO_PI)
    return ang / (1.5 * math.pi)


@njit(cache=True, nogil=True, inline="always")
def _legs_clear(px, py, pz, ax, ay, az, bx, by, bz, hints, vertex, first, bbox, tops, grid, start, items,
                stamp, counter, found, cross, roof):  # fmt: skip
    """Whether both legs ``p -> a`` and ``p -> b`` miss every building (the second tested only when
    the first is clear); ``hints`` holds each end's last blockers, most recent first (:func:`segment_blocker`)."""
    for end in range(2):
        qx, qy, qz = (ax, ay, az) if end == 0 else (bx, by, bz)
        if _hinted_blocked(px, py, pz, qx, qy, qz, hints[end], vertex, first, bbox, tops, grid, start, items,
                           stamp, counter, found, cross, roof):  # fmt: skip
            return False
    return True


@njit(cache=True, nogil=True, inline="always")
def _hinted_blocked(px, py, pz, qx, qy, qz, hints, vertex, first, bbox, tops, grid, start, items, stamp, counter,
                    found, cross, roof):  # fmt: skip
    """Whether a building blocks the segment ``p -> q`` (:func:`segment_blocker` with a new tag),
    its blocker moved to the front of ``hints``."""
    counter[0] += 1
    j = segment_blocker(px, py, pz, qx, qy, qz, hints, vertex, first, bbox, tops, grid, start, items, stamp,
                        counter[0], found, cross, roof)  # fmt: skip
    if j >= 0:
        _to_front(hints, j)
        return True
    return False


@njit(cache=True, nogil=True, inline="always")
def _inside_any(x, y, z, vertex, first, bbox, tops, grid, start, items, stamp, tag, found, cross):
    """Whether the point lies inside a building's prism (below its roof, inside its footprint by the
    even-odd rule of :func:`_prism_blocks`): then every segment from it is blocked."""
    n = near_buildings(x, y, x, y, 0.0, z, tops, grid, start, items, stamp, tag, found)
    for m in range(n):
        if _prism_blocks(found[m], x, y, z, 0.0, 0.0, 1.0, 0.0, vertex, first, bbox, tops, cross):
            return True
    return False


_SLACK_M = 1e-3
"""Margin of :func:`_building_reach`'s bounds (rounding). [m]"""


@njit(cache=True, nogil=True, inline="always")
def _building_reach(ax, ay, az, bx, by, dz, dh, radius, box, h):
    """Which rays of a building (footprint box ``box``, roof ``h``) can exist for the link ``a -> b``
    (``a`` the lower end): ``(near_a, in_ellipse, below_roof)``. Bounds only, so a building they rule
    out has none of those rays (the per-vertex tests would all fail).

    - ``in_ellipse``: some point of the box has ``r_a + r_b <= d_h + R`` (``r >=`` the distance to
      the box): edge rays.
    - ``near_a``: a wall's specular point ``S`` (or a vertical edge's Keller point) lies at most
      ``h`` high, so its fraction of the way from ``a`` is ``f <= F = (h - z_a) / dz``; with
      ``|S - a| = f |b' - a|`` and ``|b' - a| <= d_h + 2 |S - a|``, ``|S - a| <= F d_h / (1 - 2F)``
      when ``F < 1/2``, and ``S`` is in the box: wall and vertical-edge rays.
    - ``below_roof``: ``z_a < h``: roof-edge rays.
    """
    ex = max(box[0] - ax, 0.0, ax - box[2])
    ey = max(box[1] - ay, 0.0, ay - box[3])
    dist_a = math.sqrt(ex * ex + ey * ey)
    ex = max(box[0] - bx, 0.0, bx - box[2])
    ey = max(box[1] - by, 0.0, by - box[3])
    dist_b = math.sqrt(ex * ex + ey * ey)
    in_ellipse = dist_a + dist_b <= dh + radius + _SLACK_M
    below_roof = az < h
    near_a = az <= h
    if near_a and dz > 1e-9:
        f = (h - az) / dz
        if f < 0.5:
            near_a = dist_a <= f * dh / (1.0 - 2.0 * f) + _SLACK_M
    return near_a, in_ellipse, below_roof


@njit(cache=True, nogil=True, inline="always")
def _box_in_ellipse(ax, ay, bx, by, reach, box):
    """Whether every corner of ``box`` has ``r_a + r_b <= reach``."""
    for c in range(4):
        x = box[0] if c < 2 else box[2]
        y = box[1] if c % 2 == 0 else box[3]
        if math.hypot(x - ax, y - ay) + math.hypot(x - bx, y - by) > reach:
            return False
    return True


@njit(cache=True, nogil=True, inline="always")
def _search_scratch(first, nb):
    """The work buffers of a search over ``nb`` prisms (vertices ``first``): ``(stamp, found, legs
    [nb], cross [k_max + 1], visible [nb], counter [1])`` -- the stamps and their tag (one per
    building search), the found buildings, one footprint's crossings, each building's horizon slot."""
    kmax = 1
    for j in range(nb):
        kmax = max(kmax, first[j + 1] - first[j])
    size = max(nb, 1)
    return (
        np.full(size, -1, np.int64),
        np.empty(size, np.int64),
        np.empty(size, np.int64),
        np.empty(kmax + 1, np.float64),
        np.full(size, -1, np.int64),
        np.zeros(1, np.int64),
    )


@njit(cache=True, nogil=True, inline="always")
def _tallest(tops):
    """The tallest roof of ``tops`` (``-inf`` for none). [m]"""
    h = -np.inf
    for j in range(tops.shape[0]):
        h = max(h, tops[j])
    return h


@njit(cache=True, nogil=True)
def horizons(lows, slots, offset, vertex, first, bbox, tops, grid, start, items, slopes, kept_all, n_kept):
    """The horizon of each lower end ``lows[i]`` among the prisms (:func:`ckmtool.horizon._visible`)
    into ``slopes[slots[i]]``, its visible buildings into ``kept_all[slots[i]]`` and their number
    (``-1``: the sweep gave up) into ``n_kept[slots[i]]``, for :func:`ray_search`. Its slack covers
    the legs' start ``offset`` off a building. A horizon depends on its lower end only
    (:class:`ckmtool.horizon.HorizonCache` keeps it across calls)."""
    stamp, found, _, cross, _, _ = _search_scratch(first, tops.shape[0])
    ang, rs = np.empty_like(cross), np.empty(_SECTORS + 2)  # a footprint's walls, the sectors
    grid2 = grid.reshape(1, 5)
    h_top = _tallest(tops)
    slack = offset * (1.0 + 1e-6) + 1e-3
    for i in range(lows.shape[0]):
        s = slots[i]
        n_kept[s] = _visible(
            (lows[i, 0], lows[i, 1], lows[i, 2]), vertex, first, bbox, tops, h_top, slack, grid2, start, items,
            slopes[s], stamp, i, found, kept_all[s], ang, rs,
        )  # fmt: skip


@njit(cache=True, nogil=True, inline="always")
def _mark_visible(slot, kept_all, n_kepts, visible):
    """Tag the buildings that horizon ``slot`` keeps visible (``visible[j] = slot``): ``(slot, their
    number)``, ``-1`` where its sweep gave up (every building then counts as visible)."""
    n_kept = n_kepts[slot]
    for q in range(max(n_kept, 0)):
        visible[kept_all[slot, q]] = slot
    return slot, n_kept


@njit(cache=True, nogil=True)
def ray_search(a, b, band, lam, radius, min_power, offset, vertex, top, along, length, normal,
               bisector, angle0, exterior, first, bbox, tops, grid, start, items, etas, wedges,
               horizon, slopes, kept_all, n_kepts, hidx):  # fmt: skip
    """The clear edge and wall rays of the links ``a -> b`` (``[n, 3]``, ``a`` the lower end):
    ``(edge_rows, edge [m, EDGE_COLUMNS], wall_rows, wall [w, WALL_COLUMNS])``, links in order.

    Per link, the vertices of the buildings within ``band[i]`` of its horizontal segment; a vertex's
    corner and roof-edge rays inside the ellipse ``r_a + r_b <= d_h + radius`` with knife-edge power
    above ``min_power``, and its wall's specular ray, each kept when both legs (from the point moved
    ``offset`` off the building) are clear (:func:`segment_blocker`); ``etas [B]`` the complex
    permittivity of each building's walls and roof (the edge rays' wedge power). ``wedges``: an edge
    is a wedge -- no ray at a reflex corner, nor where an end lies behind both of its faces (the
    world model's rule, :func:`ckmtool.channel._edges._wedge`); False keeps every such candidate
    (maps trained before the material wedge).

    ``horizon``: link ``i``'s lower end's horizon, ``slopes[hidx[i]]`` with its visible buildings
    ``kept_all[hidx[i], :n_kepts[hidx[i]]]`` (:func:`horizons`), leaves out the buildings it hides
    and the candidates whose point it hides before their leg tests: every one of them has a blocked
    leg from ``a``, so the rays found are the same, in the same order, as without it."""
    n = a.shape[0]
    wavenumber = 2.0 * math.pi / lam
    up = (0.0, 0.0, 1.0)
    nb = tops.shape[0]
    stamp, found, legs, cross, visible, counter = _search_scratch(first, nb)
    edge = np.empty((256, EDGE_COLUMNS), np.float64)
    edge_rows = np.empty((256, 1), np.int64)
    wall = np.empty((64, WALL_COLUMNS), np.float64)
    wall_rows = np.empty((64, 1), np.int64)
    ne, nw = 0, 0
    hints = np.full((2, SHADOW_CACHE), -1, np.int64)  # the last blockers of the legs to a and to b
    h_top = _tallest(tops)
    slot = -1
    n_kept = -1
    for i in range(n):
        ax, ay, az = a[i, 0], a[i, 1], a[i, 2]
        bx, by, bz = b[i, 0], b[i, 1], b[i, 2]
        dx, dy, dz = bx - ax, by - ay, bz - az
        dh = math.sqrt(dx * dx + dy * dy)
        d = max(math.sqrt(dh * dh + dz * dz), 1e-3)
        counter[0] += 1
        if _inside_any(
            ax, ay, az, vertex, first, bbox, tops, grid, start, items, stamp, counter[0], legs, cross
        ):
            continue  # every leg from a starts inside a building: no ray
        slope = slopes[hidx[i]]
        if horizon and hidx[i] != slot:
            slot, n_kept = _mark_visible(hidx[i], kept_all, n_kepts, visible)
        lo = (ax, ay, az)
        counter[0] += 1
        hints[:, :] = -1
        m = near_buildings(
            ax, ay, bx, by, band[i], -np.inf, tops, grid, start, items, stamp, counter[0], found
        )
        for q in range(m):
            j = found[q]
            if horizon and n_kept >= 0 and visible[j] != slot:
                continue  # the horizon hides the whole building: every leg from a to it is blocked
            near_a, in_ellipse, below_roof = _building_reach(
                ax, ay, az, bx, by, dz, dh, radius, bbox[j], tops[j]
            )
            if not (near_a or in_ellipse):
                continue
            # the whole box inside the ellipse (r_a + r_b is convex: its largest value is at a corner)
            all_in = in_ellipse and _box_in_ellipse(ax, ay, bx, by, dh + radius - _SLACK_M, bbox[j])
            for k in range(first[j], first[j + 1]):
                vx, vy = vertex[k, 0], vertex[k, 1]
                h = top[k]
                rax, ray_ = ax - vx, ay - vy
                rbx, rby = bx - vx, by - vy
                ra, rb = 0.0, 0.0
                if near_a or (in_ellipse and not all_in):
                    ra = math.sqrt(rax * rax + ray_ * ray_)
                    rb = math.sqrt(rbx * rbx + rby * rby)
                # ---- the wall of the side that starts at k (no ellipse rule)
                du = rax * normal[k, 0] + ray_ * normal[k, 1]
                dg = rbx * normal[k, 0] + rby * normal[k, 1]
                if near_a and du > 0.0 and dg > 0.0:
                    frac = du / (du + dg)
                    imx, imy = bx - 2.0 * dg * normal[k, 0], by - 2.0 * dg * normal[k, 1]
                    sx, sy = ax + (imx - ax) * frac, ay + (imy - ay) * frac
                    zs = az + dz * frac
                    ts = (sx - vx) * along[k, 0] + (sy - vy) * along[k, 1]
                    if ts >= 0.0 and ts <= length[k] and zs >= 0.0 and zs <= h:
                        px, py = sx + offset * normal[k, 0], sy + offset * normal[k, 1]
                        if not (horizon and _point_hidden((px, py, zs), lo, slope)) and _legs_clear(px, py, zs, ax, ay, az, bx, by, bz, hints, vertex, first, bbox,
                                       tops, grid, start, items, stamp, counter, legs, cross, h_top):  # fmt: skip
                            hx, hy = imx - ax, imy - ay
                            d_r = math.sqrt(hx * hx + hy * hy + dz * dz)
                            wall = _grow(wall, nw)
                            wall_rows = _grow(wall_rows, nw)
                            wall[nw, 0] = d_r
                            wall[nw, 1] = (du + dg) / max(d_r, 1e-9)
                            wall_rows[nw, 0] = i
                            nw += 1
                if not in_ellipse or (not all_in and ra + rb > dh + radius):
                    continue
                for kind in range(2):
                    if kind == 0:  # the vertical edge at the vertex
                        if not near_a:
                            continue
                        zp = az + dz * ra / max(ra + rb, 1e-9)
                        if not (zp >= 0.0 and zp <= h):
                            continue
                        ex_, ey_, ez_ = vx, vy, zp
                        sx_, sy_, sz_ = offset * bisector[k, 0], offset * bisector[k, 1], 0.0
                        wedge = exterior[k] / math.pi
                        vertical = 1.0
                        r_edge = ra
                        kp = k - 1 if k > first[j] else first[j + 1] - 1  # the side ending at k: face 0
                        n0 = (normal[kp, 0], normal[kp, 1], 0.0)
                        nn = (normal[k, 0], normal[k, 1], 0.0)
                        axis = up
                        if wedges and (
                            wedge <= 1.0 + 1e-9
                            or (rax * n0[0] + ray_ * n0[1] < 0.0 and du < 0.0)
                            or (rbx * n0[0] + rby * n0[1] < 0.0 and dg < 0.0)
                        ):
                            continue  # a reflex corner, or an end behind both faces
                    else:  # the roof edge of the side k -> next at z = h
                        if not below_roof:
                            continue
                        tau_a = rax * along[k, 0] + ray_ * along[k, 1]
                        tau_b = rbx * along[k, 0] + rby * along[k, 1]
                        za, zb = az - h, bz - h
                        r_a = math.sqrt(du * du + za * za)
                        r_b = math.sqrt(dg * dg + zb * zb)
                        tau = tau_a + (tau_b - tau_a) * r_a / max(r_a + r_b, 1e-9)
                        if not (tau >= 0.0 and tau <= length[k] and za < 0.0):
                            continue
                        ex_, ey_, ez_ = vx + tau * along[k, 0], vy + tau * along[k, 1], h
                        sx_, sy_, sz_ = offset * normal[k, 0], offset * normal[k, 1], offset
                        wedge = 1.5
                        vertical = 0.0
                        r_edge = r_a
                        n0 = up  # the roof, then the wall: the edge runs along up x (wall normal)
                        nn = (normal[k, 0], normal[k, 1], 0.0)
                        axis = (-normal[k, 1], normal[k, 0], 0.0)
                        if wedges and (du < 0.0 or (zb < 0.0 and dg < 0.0)):
                            continue  # an end below the roof and behind the wall (a is below it)
                    px, py, pz = ex_ + sx_, ey_ + sy_, ez_ + sz_
                    if horizon and _point_hidden((px, py, pz), lo, slope):
                        continue  # the leg from a enters a prism below its roof
                    s1 = math.sqrt((ex_ - ax) ** 2 + (ey_ - ay) ** 2 + (ez_ - az) ** 2)
                    s2 = math.sqrt((bx - ex_) ** 2 + (by - ey_) ** 2 + (bz - ez_) ** 2)
                    s = s1 + s2
                    v = 2.0 * math.sqrt(max(s - d, 0.0) / lam)
                    power = 10.0 ** (-_knife_edge_j_db(v) / 10.0) * (d / s) ** 2
                    if not power > min_power:
                        continue
                    if not _legs_clear(px, py, pz, ax, ay, az, bx, by, bz, hints, vertex, first, bbox,
                                       tops, grid, start, items, stamp, counter, legs, cross, h_top):  # fmt: skip
                        continue
                    if kind == 0:
                        phi_a = _corner_angle(ax, ay, vx, vy, angle0[k], exterior[k])
                        phi_b = _corner_angle(bx, by, vx, vy, angle0[k], exterior[k])
                    else:
                        phi_a = _roof_angle(du, az - h)
                        phi_b = _roof_angle(dg, bz - h)
                    edge = _grow(edge, ne)
                    edge_rows = _grow(edge_rows, ne)
                    edge[ne, 0] = power
                    edge[ne, 1] = v
                    edge[ne, 2] = phi_a
                    edge[ne, 3] = phi_b
                    edge[ne, 4] = wedge
                    edge[ne, 5] = vertical
                    edge[ne, 6] = s1
                    edge[ne, 7] = s2
                    edge[ne, 8] = r_edge / max(s1, 1e-9)
                    utd = 0.0
                    if wedges and s1 > 1e-6 and s2 > 1e-6:  # from the higher end b, as the world traces
                        ki = ((ex_ - bx) / s2, (ey_ - by) / s2, (ez_ - bz) / s2)
                        ko = ((ax - ex_) / s1, (ay - ey_) / s1, (az - ez_) / s1)
                        utd = wedge_power(ki, ko, axis, n0, nn, s2, s1, wavenumber, etas[j], wedge)
                    edge[ne, 9] = utd
                    edge_rows[ne, 0] = i
                    ne += 1
    return edge_rows[:ne, 0].copy(), edge[:ne].copy(), wall_rows[:nw, 0].copy(), wall[:nw].copy()


TWO_WALL_COLUMNS = 3
"""Columns of a clear two-wall ray: ``d_r, sin_psi1, sin_psi2``."""


@njit(cache=True, nogil=True, inline="always")
def _bounce(px, py, pz, dp, qx, qy, dq, az, k, vertex, top, along, length):
    """Where the ray from ``p`` (``dp`` in front of wall ``k``) to the image ``q`` (``dq`` behind it,
    horizontally) crosses the wall's plane, its height going from ``pz`` to the lower end's ``az``
    along the unfolded path: ``(on the wall and not above its roof, x, y, z)``."""
    t = dp / (dp + dq)
    z = pz + t * (az - pz)
    if z > top[k] or z < 0.0:
        return False, 0.0, 0.0, z
    x, y = px + t * (qx - px), py + t * (qy - py)
    s = (x - vertex[k, 0]) * along[k, 0] + (y - vertex[k, 1]) * along[k, 1]
    return 0.0 <= s <= length[k], x, y, z


@njit(cache=True, nogil=True)
def two_wall_search(a, b, radius, offset, vertex, top, along, length, normal, first, bbox, tops, grid, start,
                    items, horizon, slopes, kept_all, n_kepts, hidx):  # fmt: skip
    """The clear second-order wall reflections of the links ``a -> b`` (``[n, 3]``, ``a`` the lower
    end): ``(rows, ray [m, TWO_WALL_COLUMNS])``, links in order, each ray ``b -> s_1 -> s_2 -> a``
    (image method: ``a`` mirrored in wall 2 is ``a'``, ``a'`` mirrored in wall 1 is ``a''``; the line
    ``b -> a''`` meets wall 1 at ``s_1``, the line ``s_1 -> a'`` meets wall 2 at ``s_2``; each on its
    wall and not above its roof; the three legs clear, from the points moved ``offset`` off their
    walls), with ``d_r = |b - a''|`` and the sines of the grazing angles at the two walls.

    The walls examined are those of the buildings taller than ``a`` whose box lies within
    :func:`ckmtool.horizon.double_reach_m` of ``a`` (wall 1 by its roof, wall 2 by its roof with ``length = d_h + 2
    r_1``), at most ``radius``; a pair of buildings only where the gap of their boxes plus wall 2's
    box's distance from ``a`` is within wall 1's reach; wall 2 only where the lower end's horizon (as
    in :func:`ray_search`) does not hide its building or ``s_2``. Each bound leaves out only rays
    above a roof or with a blocked leg from ``a``."""
    n = a.shape[0]
    nb = tops.shape[0]
    stamp, found, legs, cross, visible, counter = _search_scratch(first, nb)
    reach1 = np.empty(max(nb, 1))
    gap = np.empty(max(nb, 1))
    partner = np.empty(max(nb, 1), np.int64)
    out = np.empty((64, TWO_WALL_COLUMNS), np.float64)
    out_rows = np.empty((64, 1), np.int64)
    h_top = _tallest(tops)
    hints = np.full((2, SHADOW_CACHE), -1, np.int64)
    hints_mid = np.full(SHADOW_CACHE, -1, np.int64)
    slot = -1
    n_kept = -1
    m = 0
    for i in range(n):
        ax, ay, az = a[i, 0], a[i, 1], a[i, 2]
        bx, by, bz = b[i, 0], b[i, 1], b[i, 2]
        dh = math.sqrt((bx - ax) ** 2 + (by - ay) ** 2)
        dz = bz - az
        slope = slopes[hidx[i]]
        if horizon and hidx[i] != slot:
            slot, n_kept = _mark_visible(hidx[i], kept_all, n_kepts, visible)
        lo = (ax, ay, az)
        r_all = min(double_reach_m(az, bz, h_top, dh), radius)
        counter[0] += 1
        nf = near_buildings(ax, ay, ax, ay, r_all, az, tops, grid, start, items, stamp, counter[0], found)
        # wall 1's buildings: within their own reach
        n1 = 0
        r1_max = 0.0
        for q in range(nf):
            j = found[q]
            r = min(double_reach_m(az, bz, tops[j], dh), radius)
            g = box_distance(bbox[j], ax, ay)
            if g <= r * (1.0 + 1e-9) + 1e-6:
                found[n1] = j
                reach1[n1] = r
                gap[n1] = g
                n1 += 1
                r1_max = max(r1_max, r)
        if n1 == 0:
            continue
        hints[:, :] = -1
        hints_mid[:] = -1
        for q2 in range(n1):
            j2 = found[q2]
            if horizon and n_kept >= 0 and visible[j2] != slot:
                continue  # the horizon hides it: the leg from a to s_2 is blocked
            r2 = min(double_reach_m(az, bz, tops[j2], dh + 2.0 * r1_max), radius)
            if gap[q2] > r2 * (1.0 + 1e-9) + 1e-6:
                continue  # s_2 would lie above its roof
            # wall 1's buildings that can pair with it: with B = |s_1 - s_2| at least the boxes' gap and
            # C = |s_2 - a| at least gap[q2], B + C within wall 1's reach, and s_2 below its own roof
            # for B <= r_1 (double_reach_m with length d_h + 2 r_1)
            n_pair = 0
            for q1 in range(n1):
                r1 = reach1[q1]
                if gap[q2] + box_gap(bbox[found[q1]], bbox[j2]) > r1 * (1.0 + 1e-9) + 1e-6:
                    continue
                if (
                    gap[q2]
                    > min(double_reach_m(az, bz, tops[j2], dh + 2.0 * r1), radius) * (1.0 + 1e-9) + 1e-6
                ):
                    continue
                partner[n_pair] = q1
                n_pair += 1
            for w2 in range(first[j2], first[j2 + 1]):
                n2x, n2y = normal[w2, 0], normal[w2, 1]
                du2 = (ax - vertex[w2, 0]) * n2x + (ay - vertex[w2, 1]) * n2y
                if not du2 > 0.0:
                    continue  # a behind wall 2
                l1x, l1y = ax - 2.0 * du2 * n2x, ay - 2.0 * du2 * n2y  # a'
                for pq in range(n_pair):
                    j1 = found[partner[pq]]
                    for w1 in range(first[j1], first[j1 + 1]):
                        if w1 == w2:
                            continue
                        n1x, n1y = normal[w1, 0], normal[w1, 1]
                        dg1 = (bx - vertex[w1, 0]) * n1x + (by - vertex[w1, 1]) * n1y
                        if not dg1 > 0.0:
                            continue  # b behind wall 1
                        dl1 = (l1x - vertex[w1, 0]) * n1x + (l1y - vertex[w1, 1]) * n1y
                        if not dl1 > 0.0:
                            continue  # a' behind wall 1
                        l2x, l2y = l1x - 2.0 * dl1 * n1x, l1y - 2.0 * dl1 * n1y  # a''
                        ok, s1x, s1y, s1z = _bounce(
                            bx, by, bz, dg1, l2x, l2y, dl1, az, w1, vertex, top, along, length
                        )
                        if not ok:
                            continue
                        ds2 = (s1x - vertex[w2, 0]) * n2x + (s1y - vertex[w2, 1]) * n2y
                        if not ds2 > 0.0:
                            continue
                        ok, s2x, s2y, s2z = _bounce(
                            s1x, s1y, s1z, ds2, l1x, l1y, du2, az, w2, vertex, top, along, length
                        )
                        if not ok:
                            continue
                        p1x, p1y = s1x + offset * n1x, s1y + offset * n1y
                        p2x, p2y = s2x + offset * n2x, s2y + offset * n2y
                        if horizon and _point_hidden((p2x, p2y, s2z), lo, slope):
                            continue  # the leg from a enters a prism below its roof
                        # the legs a -> s_2 and s_1 -> b (shadow caches per end), then s_2 -> s_1
                        if (
                            _hinted_blocked(p2x, p2y, s2z, ax, ay, az, hints[0], vertex, first, bbox, tops, grid,
                                            start, items, stamp, counter, legs, cross, h_top)
                            or _hinted_blocked(p1x, p1y, s1z, bx, by, bz, hints[1], vertex, first, bbox, tops, grid,
                                               start, items, stamp, counter, legs, cross, h_top)
                            or _hinted_blocked(p2x, p2y, s2z, p1x, p1y, s1z, hints_mid, vertex, first, bbox, tops,
                                               grid, start, items, stamp, counter, legs, cross, h_top)
                        ):  # fmt: skip
                            continue
                        vx, vy = l2x - bx, l2y - by
                        d_r = math.sqrt(vx * vx + vy * vy + dz * dz)
                        c1 = (vx * n1x + vy * n1y) / max(d_r, 1e-9)
                        rx, ry = vx / max(d_r, 1e-9) - 2.0 * c1 * n1x, vy / max(d_r, 1e-9) - 2.0 * c1 * n1y
                        out = _grow(out, m)
                        out_rows = _grow(out_rows, m)
                        out[m, 0] = d_r
                        out[m, 1] = abs(c1)
                        out[m, 2] = abs(rx * n2x + ry * n2y)
                        out_rows[m, 0] = i
                        m += 1
    return out_rows[:m, 0].copy(), out[:m].copy()
