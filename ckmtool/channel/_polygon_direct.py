"""Compiled direct path of the world model on footprint polygons (float32): the LoS test, the three
knife edges per building with Epstein-Peterson's sum or Deygout's method, and the foliage depth --
:mod:`ckmtool.channel._direct`'s model for buildings that are prisms of any simple footprint.

The model per building is the box kernel's, with the box's four corners replaced by the polygon's
vertices (``docs/channel.md`` section 2): in path coordinates (``s`` along the horizontal path from
the higher end ``a``, ``u`` across it),

- the **roof edge** is taken where the path's line enters the footprint first or leaves it last
  within the segment (a concave footprint may be crossed several times; the line's crossings of the
  edges are counted by the half-open rule, so a line through a vertex crosses once), the worse of
  the two ends;
- the **side edges** clear the footprint clipped to the slab ``0 <= s <= d_h``: its vertices inside
  the slab and the extreme crossings of its edges with the lines ``s = 0`` and ``s = d_h``; going
  round the ``+u`` side must clear every such point, ``v_+ = max u c(t)``, and ``v_-`` likewise;
- a ray beside the footprint takes its roof edge at the nearest of those points on its clear side.

For an axis-aligned rectangle these are exactly the box kernel's corners and chords, so a box scene
given as polygons gets the box kernel's losses up to float32 rounding (``tests/test_world_polygons.py``).

**Index** (:mod:`ckmtool.footprint_index`). A uniform grid over the footprints' bounding boxes (a building is listed in every cell
its box touches); a pair visits the cells its horizontal segment, grown by its Fresnel margin,
passes through (column by column), collects the buildings listed there once each, and tests them
in the scene's order (tallest first), so the result does not depend on the grid. The cost per pair
grows with the buildings near the path, not with the city.

Pairs are not mirrored into octants (the box kernel's exact symmetry trick needs boxes).

**Wall rays** (:func:`wall_rays`) examine only the walls of the buildings whose bounding box meets the
reach disk of their roof (:func:`reach_disk`, :func:`reach_buildings`): a specular point outside it
lies above the roof, so the rays found are those of every wall, in the same order.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ckmtool.channel._direct import (
    _F0,
    _F1,
    _HEIGHT_SLACK,
    _MARGIN_CM,
    _SAFE_DH,
    _geometry,
    _slab,
    _t1t,
    edges_loss,
    pair_terms,
    shadow_terms,
    side_extremes,
)
from ckmtool.channel._reflections import WALL_OFFSET_M, _grow, ground_ray_terms
from ckmtool.footprint_index import box_distance, box_gap, column_rows, inside_polygon, sort_head, tier_box
from ckmtool.footprint_index import near_buildings as _near_buildings
from ckmtool.horizon import double_reach_m


@njit(cache=True, nogil=True)
def _polygon_building(verts, v0, v1, top, ax, ay, az, geo, point, ts, us, oks, cross):
    """Loss of one prism (vertices ``verts[v0:v1]``, roof ``top``) for one path: ``(loss_db, blocks)``,
    and the point of its least obstructed edge written to ``point [3]`` when it is not empty
    (module docstring; :func:`ckmtool.channel._direct._building` for a box). ``ts, us, oks`` hold
    ``v1 - v0 + 4`` points, ``cross`` ``v1 - v0`` crossings."""
    dz, dh, ex, ey, q = geo[2], geo[3], geo[5], geo[6], geo[7]
    k = v1 - v0
    dh_safe = max(dh, _SAFE_DH)
    lo0, hi0, lod, hid = np.float32(np.inf), np.float32(-np.inf), np.float32(np.inf), np.float32(-np.inf)
    n_cross = 0
    for c in range(k):
        px, py = verts[v0 + c, 0] - ax, verts[v0 + c, 1] - ay
        s_c = px * ex + py * ey
        u_c = py * ex - px * ey
        us[c] = u_c
        oks[c] = s_c >= _F0 and s_c <= dh
        ts[c] = min(max(s_c / dh_safe, _F0), _F1)
    for c in range(k):
        d = c + 1 if c + 1 < k else 0
        pxc, pyc = verts[v0 + c, 0] - ax, verts[v0 + c, 1] - ay
        pxd, pyd = verts[v0 + d, 0] - ax, verts[v0 + d, 1] - ay
        sc, sd = pxc * ex + pyc * ey, pxd * ex + pyd * ey
        uc, ud = us[c], us[d]
        # the path's line u = 0 (half-open rule: a vertex on the line counts on the + side)
        if (uc > _F0) != (ud > _F0):
            s_x = sc + (sd - sc) * (uc / (uc - ud))
            cross[n_cross] = s_x / dh_safe
            n_cross += 1
        # the slab's lines s = 0 and s = dh: the extreme u of the edges' crossings
        if (sc > _F0) != (sd > _F0):
            u_x = uc + (ud - uc) * (sc / (sc - sd))
            lo0, hi0 = min(lo0, u_x), max(hi0, u_x)
        if (sc > dh) != (sd > dh):
            u_x = uc + (ud - uc) * ((sc - dh) / (sc - sd))
            lod, hid = min(lod, u_x), max(hid, u_x)
    us[k], us[k + 1], us[k + 2], us[k + 3] = lo0, hi0, lod, hid
    ts[k], ts[k + 1], ts[k + 2], ts[k + 3] = _F0, _F0, _F1, _F1
    oks[k] = oks[k + 1] = lo0 <= hi0
    oks[k + 2] = oks[k + 3] = lod <= hid

    # roof: the first entry and the last exit of the line's inside intervals that meet [0, 1]
    sort_head(cross, n_cross)
    t_in, t_out = _F1, _F0
    crossing = False
    for m in range(0, n_cross - 1, 2):
        lo, hi = max(cross[m], _F0), min(cross[m + 1], _F1)
        if lo <= hi:
            if not crossing:
                t_in = lo
            t_out = hi
            crossing = True
    h_in = top - (az + t_in * dz)
    h_out = top - (az + t_out * dz)
    blocks = crossing and max(h_in, h_out) > _F0
    v_in = h_in * np.sqrt(q / _t1t(t_in))
    v_out = h_out * np.sqrt(q / _t1t(t_out))

    relevant, k_plus, v_plus, k_minus, v_minus = side_extremes(ts, us, oks, k + 4, q)
    if not relevant:
        return _F0, False
    loss = edges_loss(
        top,
        ax,
        ay,
        az,
        geo,
        crossing,
        t_in,
        t_out,
        v_in,
        v_out,
        ts,
        us,
        k_plus,
        k_minus,
        v_plus,
        v_minus,
        point,
    )
    return loss, blocks


@njit(cache=True, nogil=True)
def _sub_path_loss(verts, v0, v1, top, a, b, q_scale, no_point, ts, us, oks, cross):
    """Loss of one prism for the sub-path ``a -- b`` (either end may be the higher). [dB]"""
    hi, lo = (a, b) if a[2] >= b[2] else (b, a)
    geo = _geometry(hi[0], hi[1], hi[2], lo[0], lo[1], lo[2], q_scale)
    loss, _ = _polygon_building(verts, v0, v1, top, hi[0], hi[1], hi[2], geo, no_point, ts, us, oks, cross)
    return loss


@njit(cache=True, nogil=True)
def direct_path(
    uav,
    gu,
    verts,
    offsets,
    boxes,
    grid,
    start,
    items,
    plants,
    q_scale,
    margin_c,
    deygout,
    vegetation,
    tail,
    table,
    out,
    depth,
):
    """:func:`ckmtool.channel._direct.direct_path` for prisms: ``verts [V, 2]`` float32 and
    ``offsets [B + 1]`` (building ``j``'s vertices ``verts[offsets[j]:offsets[j + 1]]``), ``boxes
    [B, 5]`` float32 their bounding boxes and roofs, tallest first; ``grid, start, items`` the
    index of :func:`ckmtool.footprint_index.polygon_grid`; ``plants [P, 5]`` float32 boxes, tallest first. Same outputs."""
    nb = boxes.shape[0]
    kmax = 0
    for j in range(nb):
        kmax = max(kmax, offsets[j + 1] - offsets[j])
    losses = np.empty(max(nb, 1), np.float32)
    cands = np.empty(max(nb, 1), np.int64)
    points = np.empty((max(nb, 1), 3), np.float32)
    found = np.empty(max(nb, 1), np.int64)
    stamp = np.full(max(nb, 1), -1, np.int64)
    tops = boxes[:, 4].copy() if nb else np.zeros(1, np.float32)
    no_point = np.empty(0, np.float32)
    ts, us = np.empty(kmax + 4, np.float32), np.empty(kmax + 4, np.float32)
    oks, cross = np.empty(kmax + 4, np.bool_), np.empty(max(kmax, 1), np.float32)
    for i in range(uav.shape[0]):
        pu, pg = uav[i], gu[i]
        hi, lo = (pu, pg) if pu[2] >= pg[2] else (pg, pu)
        ax, ay, az = np.float32(hi[0]), np.float32(hi[1]), np.float32(hi[2])
        bx, by, bz = np.float32(lo[0]), np.float32(lo[1]), np.float32(lo[2])
        geo = _geometry(ax, ay, az, bx, by, bz, q_scale)
        dz, dist, ix, iy, iz = geo[2], geo[4], geo[8], geo[9], geo[10]
        grow = margin_c * np.sqrt(dist) + _MARGIN_CM
        floor = bz - grow - _HEIGHT_SLACK
        n_near = 0
        if nb:
            n_near = _near_buildings(ax, ay, bx, by, grow, floor, tops, grid, start, items, stamp, i, found)
        n_c = 0
        blocked = False
        total64 = 0.0
        for m in range(n_near):
            j = found[m]
            t_in, t_out = _slab(boxes[j], ax, ay, az, ix, iy, iz, grow)
            if t_in < t_out:
                loss, blocks = _polygon_building(
                    verts,
                    offsets[j],
                    offsets[j + 1],
                    boxes[j, 4],
                    ax,
                    ay,
                    az,
                    geo,
                    points[n_c],
                    ts,
                    us,
                    oks,
                    cross,
                )
                blocked = blocked or blocks
                losses[n_c], cands[n_c] = loss, j
                n_c += 1
                total64 += np.float64(loss)
        diff_i = _F0
        if not deygout:
            diff_i = np.float32(total64)
        elif n_c:
            main = 0
            for c in range(1, n_c):
                if losses[c] > losses[main]:
                    main = c
            total = losses[main]
            a = (ax, ay, az)
            b = (bx, by, az + dz)
            mp = (points[main, 0], points[main, 1], points[main, 2])
            for side in range(2):
                p0, p1 = (a, mp) if side == 0 else (mp, b)
                worst = _F0
                for c in range(n_c):
                    if c == main or not losses[c] > _F0:
                        continue
                    j = cands[c]
                    sub = _sub_path_loss(
                        verts,
                        offsets[j],
                        offsets[j + 1],
                        boxes[j, 4],
                        p0,
                        p1,
                        q_scale,
                        no_point,
                        ts,
                        us,
                        oks,
                        cross,
                    )
                    if not worst >= sub:
                        worst = sub
                total = total + worst
            diff_i = total
        depth_i = _F0
        if vegetation and plants.shape[0] and bz < plants[0, 4]:
            acc = _F0
            for j in range(plants.shape[0]):
                if not plants[j, 4] > bz:
                    break
                t_in, t_out = _slab(plants[j], ax, ay, az, ix, iy, iz, _F0)
                acc = acc + max(t_out - t_in, _F0)
            depth_i = acc * dist
        depth[i] = depth_i
        pair_terms(i, pu, pg, blocked, diff_i, depth_i, vegetation, tail, out)
    if tail[5]:
        shadow_terms(gu, tail, table, out)


# ------------------------------------------------------------------------------------ ground ray
@njit(cache=True, nogil=True)
def _hits_prism(p, q, verts, v0, v1, box, cuts):
    """Whether the segment ``p -> q`` passes through the prism ``verts[v0:v1] x [0, top]`` (float64;
    ``box`` its bounding box and ``top``): the part of the segment below the roof, cut where it
    crosses the footprint's edges, has a piece whose midpoint lies inside the footprint. That part's
    bounding box is tested against the footprint's first. ``cuts`` is scratch of ``v1 - v0 + 2``."""
    top = np.float64(box[4])
    dz = q[2] - p[2]
    ta, tb = 0.0, 1.0
    if dz > 0.0:
        tb = min(1.0, (top - p[2]) / dz)
    elif dz < 0.0:
        ta = max(0.0, (top - p[2]) / dz)
    elif p[2] >= top:
        return False
    if not ta < tb:
        return False
    ax, ay = p[0] + ta * (q[0] - p[0]), p[1] + ta * (q[1] - p[1])
    bx, by = p[0] + tb * (q[0] - p[0]), p[1] + tb * (q[1] - p[1])
    if max(ax, bx) <= box[0] or min(ax, bx) >= box[2] or max(ay, by) <= box[1] or min(ay, by) >= box[3]:
        return False
    ex, ey = bx - ax, by - ay
    n = 0
    cuts[n] = 0.0
    n += 1
    k = v1 - v0
    for c in range(k):
        d = c + 1 if c + 1 < k else 0
        xc, yc = verts[v0 + c, 0], verts[v0 + c, 1]
        fx, fy = verts[v0 + d, 0] - xc, verts[v0 + d, 1] - yc
        den = ex * fy - ey * fx
        if den == 0.0:
            continue
        s = ((xc - ax) * fy - (yc - ay) * fx) / den
        r = ((xc - ax) * ey - (yc - ay) * ex) / den
        if 0.0 < s < 1.0 and 0.0 <= r <= 1.0:
            cuts[n] = s
            n += 1
    cuts[n] = 1.0
    n += 1
    cuts[:n].sort()
    for m in range(n - 1):
        if cuts[m + 1] - cuts[m] <= 1e-12:
            continue
        s = 0.5 * (cuts[m] + cuts[m + 1])
        if inside_polygon(verts, v0, v1, ax + s * ex, ay + s * ey):
            return True
    return False


@njit(cache=True, nogil=True)
def leg_scratch(offsets, boxes):
    """The scratch of :func:`_leg_blocked` for prisms ``boxes`` (``offsets`` their vertices):
    ``(stamp [B], found [B], tops [B], cuts [k_max + 2])``."""
    nb = boxes.shape[0]
    kmax = 0
    for j in range(nb):
        kmax = max(kmax, offsets[j + 1] - offsets[j])
    tops = boxes[:, 4].copy() if nb else np.zeros(1, np.float32)
    return np.full(max(nb, 1), -1, np.int64), np.empty(max(nb, 1), np.int64), tops, np.empty(kmax + 2)


@njit(cache=True, nogil=True)
def _leg_blocked(p, q, verts, offsets, boxes, grid, start, items, tops, stamp, tag, found, cuts):
    """Whether the segment ``p -> q`` passes through a prism: the grid cells along the horizontal
    projection of its part below the tallest roof (``tops`` tallest first; column by column from
    ``p``'s end), each listed building taller than the segment's lower end tested once (``stamp``,
    ``tag``) as it is met, stopping at the first hit. ``found`` is unused (the signature of the
    direct path's search)."""
    gx0, gy0, cell, nx, ny = grid[0], grid[1], grid[2], np.int64(grid[3]), np.int64(grid[4])
    floor = min(p[2], q[2])
    # only the part of the segment below the tallest roof can meet a prism: its cells are walked
    roof = np.float64(tops[0]) * (1.0 + 1e-9) + 1e-9
    if floor > roof:
        return False
    t0, t1 = 0.0, 1.0
    dz = q[2] - p[2]
    if p[2] > roof:
        t0 = (roof - p[2]) / dz
    elif q[2] > roof:
        t1 = (roof - p[2]) / dz
    ax, ay = p[0] + t0 * (q[0] - p[0]), p[1] + t0 * (q[1] - p[1])
    bx, by = p[0] + t1 * (q[0] - p[0]), p[1] + t1 * (q[1] - p[1])
    grow = 0.01
    c_a = min(max(np.int64(np.floor((ax - gx0) / cell)), 0), nx - 1)
    c_b = min(max(np.int64(np.floor((bx - gx0) / cell)), 0), nx - 1)
    step = 1 if c_b >= c_a else -1
    cx = c_a
    while True:
        lo, hi, r0, r1 = column_rows(cx, ax, ay, bx, by, grow, gx0, gy0, cell, ny)
        if lo <= hi:
            for cy in range(r0, r1 + 1):
                c = cx * ny + cy
                for kk in range(start[c], start[c + 1]):
                    j = items[kk]
                    if stamp[j] == tag or not tops[j] > floor:
                        continue
                    stamp[j] = tag
                    if _hits_prism(p, q, verts, offsets[j], offsets[j + 1], boxes[j], cuts):
                        return True
        if cx == c_b:
            break
        cx += step
    return False


@njit(cache=True, nogil=True)
def ground_rays(uav, gu, los, verts, offsets, boxes, grid, start, items, min_distance_m):
    """:func:`ckmtool.channel._reflections.ground_rays` for prisms (the same image method and
    outputs; the legs tested against the footprints listed along them in :func:`ckmtool.footprint_index.polygon_grid`)."""
    n = uav.shape[0]
    nb = boxes.shape[0]
    pair = np.empty(n, np.int64)
    psi = np.empty(n)
    ratio = np.empty(n)
    stamp, found, tops, cuts = leg_scratch(offsets, boxes)
    verts64 = verts.astype(np.float64)
    m = 0
    for i in range(n):
        if not los[i]:
            continue
        u = (uav[i, 0], uav[i, 1], uav[i, 2])
        g = (gu[i, 0], gu[i, 1], gu[i, 2])
        zs = u[2] + g[2]
        if zs <= 0.0:
            continue
        f = u[2] / zs
        spec = (u[0] + f * (g[0] - u[0]), u[1] + f * (g[1] - u[1]), 0.0)
        if nb:
            if f <= 0.0 or f >= 1.0:
                if _leg_blocked(
                    u, g, verts64, offsets, boxes, grid, start, items, tops, stamp, 2 * i, found, cuts
                ):
                    continue
            elif _leg_blocked(
                u, spec, verts64, offsets, boxes, grid, start, items, tops, stamp, 2 * i, found, cuts
            ) or _leg_blocked(
                spec, g, verts64, offsets, boxes, grid, start, items, tops, stamp, 2 * i + 1, found, cuts
            ):
                continue
        pair[m] = i
        psi[m], ratio[m] = ground_ray_terms(u, g, zs, min_distance_m)
        m += 1
    return pair[:m], psi[:m], ratio[:m]


# ------------------------------------------------------------------------------------ wall rays
def wall_table(verts: np.ndarray, offsets: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Every wall of the prisms as a column ``(p_x, p_y, t_x, t_y, length, n . p, t . p, top, j)``
    of a ``[9, W]`` float64 array (``t`` the unit edge direction, ``n = (t_y, -t_x)`` its outward
    normal, ``j`` the building; one contiguous row per quantity, which the search streams), in the
    buildings' order (tallest first); zero-length edges left out."""
    rows = []
    for j in range(len(boxes)):
        ring = np.asarray(verts[offsets[j] : offsets[j + 1]], dtype=float)
        d = np.roll(ring, -1, axis=0) - ring
        length = np.hypot(d[:, 0], d[:, 1])
        keep = length > 0
        p, d, length = ring[keep], d[keep], length[keep]
        t = d / length[:, None]
        n = np.column_stack([t[:, 1], -t[:, 0]])
        rows.append(
            np.column_stack(
                [
                    p,
                    t,
                    length,
                    (n * p).sum(1),
                    (t * p).sum(1),
                    np.full(len(p), float(boxes[j, 4])),
                    np.full(len(p), j),
                ]
            )
        )
    return np.ascontiguousarray((np.concatenate(rows) if rows else np.zeros((0, 9))).T)


_REACH_SLACK_M = 1e-3
"""Margin of the reach pruning (:func:`reach_disk`): a building is left out only when its bounding
box lies this much (plus a relative ``1e-7``) outside the disk, far beyond the rounding of the
float32 footprints and of the float64 tests it replaces. [m]"""


@njit(cache=True, nogil=True, inline="always")
def reach_disk(lx, ly, lz, hx, hy, hz, top):
    """Where a point of a path's height profile can lie at most ``top`` high: ``(bounded, cx, cy, r)``.

    A ray from the higher end ``h`` to the lower end ``l`` bent at a point ``X`` (a specular point
    on a wall, a Keller point on a vertical corner) passes ``X`` at the height
    ``z_l + (z_h - z_l) |X - l| / (|X - l| + |X - h|)`` (horizontal distances: the unfolded path is
    straight), which is at most ``top`` iff ``|X - l| <= k |X - h|`` with ``rho = (top - z_l) /
    (z_h - z_l)`` and ``k = rho / (1 - rho)``. For ``k < 1`` that is Apollonius' disk of centre
    ``(l - k^2 h) / (1 - k^2)`` and radius ``k |l - h| / (1 - k^2)`` around the lower end; for
    ``top`` at least the midpoint's height (or a level path) it is unbounded (``bounded`` False).
    """
    dz = hz - lz
    if not dz > 1e-6:
        return False, lx, ly, np.inf
    rho = (top - lz) / dz
    if rho >= 0.5 - 1e-6:
        return False, lx, ly, np.inf
    rho = max(rho, 0.0)
    k = rho / (1.0 - rho)
    k2 = k * k
    cx, cy = (lx - k2 * hx) / (1.0 - k2), (ly - k2 * hy) / (1.0 - k2)
    return True, cx, cy, k * np.sqrt((lx - hx) ** 2 + (ly - hy) ** 2) / (1.0 - k2)


@njit(cache=True, nogil=True, inline="always")
def beyond_reach(distance, r):
    """Whether ``distance`` exceeds the reach ``r``, by the margin :data:`_REACH_SLACK_M`."""
    return distance > r * (1.0 + 1e-7) + _REACH_SLACK_M


@njit(cache=True, nogil=True, inline="always")
def box_outside_disk(box, cx, cy, r):
    """Whether the bounding box ``box`` (``x0, y0, x1, y1``) lies wholly outside the disk, by the
    margin :data:`_REACH_SLACK_M`."""
    return beyond_reach(box_distance(box, cx, cy), r)


@njit(cache=True, nogil=True)
def reach_buildings(lo_end, hi_end, floor, tops, boxes, bounds, numbers, start, items, stamp, tag, found):
    """The buildings at least ``floor`` tall whose bounding box meets the reach disk of their own
    roof (:func:`reach_disk` for the path ``hi_end -> lo_end``), ascending (the scene's order), into
    ``found``; their number. Each height tier (:func:`ckmtool.footprint_index.tiered_grid`) is asked
    for the disk of its tallest roof (all of it where that disk is unbounded), then each building
    for its own; so the result is every such building, whatever the grids."""
    n = 0
    for t in range(bounds.shape[0] - 1):
        lo, hi = bounds[t], bounds[t + 1]
        if lo == hi:
            continue
        if tops[lo] < floor:
            break
        bounded, cx, cy, r = reach_disk(
            lo_end[0], lo_end[1], lo_end[2], hi_end[0], hi_end[1], hi_end[2], np.float64(tops[lo])
        )
        if bounded:
            m = r * (1.0 + 1e-7) + _REACH_SLACK_M
            n = tier_box(
                t, cx - m, cy - m, cx + m, cy + m, floor, tops, numbers, start, items, stamp, tag, found, n
            )
        else:
            for j in range(lo, hi):
                if tops[j] >= floor:
                    stamp[j] = tag
                    found[n] = j
                    n += 1
    if n > 32:
        found[:n].sort()
    else:
        sort_head(found, n)
    kept = 0
    for m in range(n):
        j = found[m]
        bounded, cx, cy, r = reach_disk(
            lo_end[0], lo_end[1], lo_end[2], hi_end[0], hi_end[1], hi_end[2], np.float64(tops[j])
        )
        if bounded and box_outside_disk(boxes[j], cx, cy, r):
            continue
        found[kept] = j
        kept += 1
    return kept


@njit(cache=True, nogil=True)
def wall_rays(
    uav,
    gu,
    walls,
    wall_start,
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
    exhaustive,
):
    """Every (pair, wall) of the prisms with a clear first-order specular reflection, as
    :func:`ckmtool.channel._reflections.candidates` and ``legs_clear`` for boxes.

    A wall (a column of :func:`wall_table`) is an edge ``p -> q`` of a counter-clockwise footprint,
    its outward normal ``n`` (the edge turned clockwise). It reflects a pair iff both ends lie in
    front of it (``du = n . (u - p) > 0``, ``dg = n . (g - p) > 0``), the specular point -- at the
    fraction ``du / (du + dg)`` from the UAV towards the user's image -- lies on the edge (its
    coordinate along the edge, ``(dg u_t + du g_t) / (du + dg)``, in ``[0, |q - p|]``) and not
    above the roof, and both legs miss every prism. Returns ``(pair [m], d_r [m], sin_psi [m],
    which [m])``: the reflected length ``sqrt((du + dg)^2 + (g_t - u_t)^2 + (g_z - u_z)^2)``, the
    sine of the grazing angle ``(du + dg) / d_r`` and the building (its wall material), in the
    order of the walls for each pair.

    The walls examined are those of the buildings at least as tall as the pair's lower end whose
    bounding box meets the reach disk of their roof (:func:`reach_buildings`; ``wall_start [B + 1]``
    each building's columns of ``walls``, ``tiers, t_numbers, t_start, t_items`` the index of
    :func:`ckmtool.footprint_index.tiered_grid`): a wall outside it has its specular point above the
    roof, so the rays found are those of every wall (``exhaustive`` examines every wall, for the
    tests).
    """
    n = uav.shape[0]
    nw = walls.shape[1]
    cap = max(16, n // 4)
    pair = np.empty(cap, np.int64)
    which = np.empty(cap, np.int64)
    d_r = np.empty(cap)
    sin_psi = np.empty(cap)
    stamp, found, tops, cuts = leg_scratch(offsets, boxes)
    near = np.empty(found.shape[0], np.int64)
    near_stamp = np.full(found.shape[0], -1, np.int64)
    tag = 0
    m = 0
    for i in range(n):
        ex, ey, ez = uav[i, 0], uav[i, 1], uav[i, 2]
        fx, fy, fz = gu[i, 0], gu[i, 1], gu[i, 2]
        u, g = (ex, ey, ez), (fx, fy, fz)
        zl = min(ez, fz)
        if exhaustive:
            n_near = nw
        else:
            lo_end, hi_end = (g, u) if fz <= ez else (u, g)
            n_near = reach_buildings(
                lo_end, hi_end, zl, tops, boxes, tiers, t_numbers, t_start, t_items, near_stamp, i, near
            )
        for b_ in range(n_near):
            w0, w1 = (b_, b_ + 1) if exhaustive else (wall_start[near[b_]], wall_start[near[b_] + 1])
            for w_ in range(w0, w1):
                top = walls[7, w_]
                if top < zl:
                    break  # tallest first
                tx, ty = walls[2, w_], walls[3, w_]
                nx, ny = ty, -tx  # outward for a counter-clockwise ring
                du = nx * ex + ny * ey - walls[5, w_]
                dg = nx * fx + ny * fy - walls[5, w_]
                if not (du > 0.0 and dg > 0.0):
                    continue
                s_ = du + dg
                if ez * dg + fz * du > top * s_:  # the specular point above the roof
                    continue
                ut = tx * ex + ty * ey - walls[6, w_]
                gt = tx * fx + ty * fy - walls[6, w_]
                w_s = ut * dg + gt * du
                length = walls[4, w_]
                if w_s < 0.0 or w_s > length * s_:
                    continue
                t = du / s_
                w = ut + t * (gt - ut)
                px, py = walls[0, w_], walls[1, w_]
                spec = (
                    px + w * tx + WALL_OFFSET_M * nx,
                    py + w * ty + WALL_OFFSET_M * ny,
                    ez + t * (fz - ez),
                )
                # the user's leg first: shorter, and blocked more often than the UAV's
                blocked = _leg_blocked(
                    g, spec, verts, offsets, boxes, grid, start, items, tops, stamp, tag, found, cuts
                ) or _leg_blocked(
                    u, spec, verts, offsets, boxes, grid, start, items, tops, stamp, tag + 1, found, cuts
                )
                tag += 2
                if blocked:
                    continue
                if m == cap:
                    cap *= 2
                    pair = _grow(pair, cap)
                    which = _grow(which, cap)
                    d_r = _grow(d_r, cap)
                    sin_psi = _grow(sin_psi, cap)
                dist = np.sqrt(s_ * s_ + (gt - ut) ** 2 + (fz - ez) ** 2)
                pair[m] = i
                which[m] = np.int64(walls[8, w_])
                d_r[m] = dist
                sin_psi[m] = s_ / dist
                m += 1
    return pair[:m], d_r[:m], sin_psi[:m], which[:m]


@njit(cache=True, nogil=True, inline="always")
def _tier_disk(t, lo, hi, lx, ly, floor, r, tops, numbers, start, items, stamp, tag, found, n):
    """Append the buildings of height tier ``t`` (``lo .. hi``) at least ``floor`` tall whose
    bounding box may lie within ``r`` of ``(lx, ly)`` (all of them for an infinite ``r``)."""
    if np.isfinite(r):
        g_ = r * (1.0 + 1e-7) + 1e-6
        return tier_box(
            t, lx - g_, ly - g_, lx + g_, ly + g_, floor, tops, numbers, start, items, stamp, tag, found, n
        )
    for j in range(lo, hi):
        if tops[j] >= floor and stamp[j] != tag:
            stamp[j] = tag
            found[n] = j
            n += 1
    return n


@njit(cache=True, nogil=True)
def double_wall_rays(
    uav,
    gu,
    walls,
    wall_start,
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
    exhaustive,
    hidx,
    kept_all,
    n_kept,
):
    """Every (pair, wall, wall) of the prisms with a clear second-order specular reflection: higher
    end -> wall 1 -> wall 2 -> lower end (image method: the lower end mirrored in wall 2, that image
    in wall 1; the straight line from the higher end to the second image crosses wall 1 at ``s_1``,
    the line from ``s_1`` to the first image crosses wall 2 at ``s_2``, each on its wall's edge and
    not above its roof; the three legs miss every prism, ``s_1`` and ``s_2`` moved
    :data:`WALL_OFFSET_M` off their walls).

    The walls examined are those of the buildings at least as tall as the lower end whose bounding
    box lies within :func:`double_reach_m` of the lower end (by height tier for the first wall, that
    tier's reach for the second): every ray outside has a specular point above its roof; wall 2
    only where the lower end's horizon does not hide its building (pair ``i``'s horizon keeps the
    buildings ``kept_all[hidx[i], :n_kept[hidx[i]]]``, :func:`ckmtool.channel._polygon_edges.horizons`;
    ``-1``: every building): the leg from the lower end to ``s_2`` crosses a wall below its roof
    otherwise; and for each wall-1 building only the wall-2 buildings whose boxes leave ``c + b``
    (each leg at least the distance of its ends' boxes) within wall 1's reach. So the rays found are
    the same. Returns
    ``(pair [m], d_r [m], sin1 [m], sin2 [m], which1 [m], which2 [m])``: the unfolded length
    ``|h - l''|``, the sines of the grazing angles at the two walls and their buildings
    (``exhaustive`` examines every pair of walls, for the tests)."""
    n = uav.shape[0]
    cap = max(16, n // 4)
    pair = np.empty(cap, np.int64)
    which1 = np.empty(cap, np.int64)
    which2 = np.empty(cap, np.int64)
    d_r = np.empty(cap)
    sin1 = np.empty(cap)
    sin2 = np.empty(cap)
    stamp, found, tops, cuts = leg_scratch(offsets, boxes)
    near = np.empty(found.shape[0], np.int64)
    near2 = np.empty(found.shape[0], np.int64)
    near_stamp = np.full(found.shape[0], -1, np.int64)
    near2_stamp = np.full(found.shape[0], -1, np.int64)
    f_start = np.empty(found.shape[0] + 1, np.int64)
    nw = walls.shape[1]
    f_w = np.empty(max(nw, 1), np.int64)
    f_dl = np.empty(max(nw, 1))
    f_lx = np.empty(max(nw, 1))
    f_ly = np.empty(max(nw, 1))
    gap2 = np.empty(found.shape[0])  # the lower end's distance to each of near2's boxes
    seen = np.full(found.shape[0], -1, np.int64)  # seen[j] == i: the horizon of pair i keeps j
    pair2 = np.empty(found.shape[0], np.int64)  # near2's entries that may pair with one wall-1 building
    tag = 0
    m = 0
    for i in range(n):
        h_ = hidx[i]
        horizon = not exhaustive and n_kept[h_] >= 0
        if horizon:
            for r_ in range(n_kept[h_]):
                seen[kept_all[h_, r_]] = i
        if gu[i, 2] <= uav[i, 2]:
            lx, ly, lz, hx, hy, hz = gu[i, 0], gu[i, 1], gu[i, 2], uav[i, 0], uav[i, 1], uav[i, 2]
        else:
            lx, ly, lz, hx, hy, hz = uav[i, 0], uav[i, 1], uav[i, 2], gu[i, 0], gu[i, 1], gu[i, 2]
        d_h = np.sqrt((hx - lx) ** 2 + (hy - ly) ** 2)
        # wall 1's candidates: the buildings within the reach of their tier's tallest roof
        n_near = 0
        r_max = 0.0
        for t in range(tiers.shape[0] - 1):
            lo, hi = tiers[t], tiers[t + 1]
            if lo == hi:
                continue
            if tops[lo] < lz:
                break
            r = np.inf if exhaustive else double_reach_m(lz, hz, np.float64(tops[lo]), d_h)
            m0 = n_near
            n_near = _tier_disk(
                t, lo, hi, lx, ly, lz, r, tops, t_numbers, t_start, t_items, near_stamp, i, near, n_near
            )
            if n_near > m0:
                r_max = max(r_max, r)
        # wall 2's: within r_max, and within the reach of its own roof (double_reach_m, length d + 2 r_max)
        n_near2 = 0
        for t in range(tiers.shape[0] - 1):
            lo, hi = tiers[t], tiers[t + 1]
            if lo == hi:
                continue
            if tops[lo] < lz or n_near == 0:
                break
            r = min(r_max, double_reach_m(lz, hz, np.float64(tops[lo]), d_h + 2.0 * r_max))
            n_near2 = _tier_disk(
                t, lo, hi, lx, ly, lz, r, tops, t_numbers, t_start, t_items, near2_stamp, i, near2, n_near2
            )
        # wall 2's walls that face the lower end, with its image l' in each, once per pair; the
        # buildings without one (or that the lower end's horizon hides) dropped from near2
        n_f = 0
        n_b2 = 0
        for b2 in range(n_near2):
            j2 = near2[b2]
            if horizon and seen[j2] != i:
                continue  # the lower end's horizon hides it
            f0 = n_f
            for w2 in range(wall_start[j2], wall_start[j2 + 1]):
                nx2, ny2 = walls[3, w2], -walls[2, w2]
                dl2 = nx2 * lx + ny2 * ly - walls[5, w2]
                if dl2 > 0.0:
                    f_w[n_f] = w2
                    f_dl[n_f] = dl2
                    f_lx[n_f] = lx - 2.0 * dl2 * nx2
                    f_ly[n_f] = ly - 2.0 * dl2 * ny2
                    n_f += 1
            if n_f > f0:
                near2[n_b2] = j2
                f_start[n_b2] = f0
                gap2[n_b2] = box_distance(boxes[j2], lx, ly)
                n_b2 += 1
        n_near2 = n_b2
        f_start[n_near2] = n_f
        if n_near2 == 0:
            continue
        for b1 in range(n_near):
            j1 = near[b1]
            r1 = np.inf if exhaustive else double_reach_m(lz, hz, np.float64(tops[j1]), d_h)  # its own roof
            if box_outside_disk(boxes[j1], lx, ly, r1):
                continue  # s_1 would be above its roof
            # wall 2's buildings that can pair with this one: s_2 within its own reach, and the legs
            # l -> s_2 -> s_1 (c + b, each at least its boxes' distance) within wall 1's reach r_1
            n_pair = 0
            for b2 in range(n_near2):
                j2 = near2[b2]
                r2 = min(r1, double_reach_m(lz, hz, np.float64(tops[j2]), d_h + 2.0 * r1))
                if beyond_reach(gap2[b2], r2):
                    continue  # s_2 would be above wall 2's roof, or out of wall 1's reach
                if np.isfinite(r1) and beyond_reach(gap2[b2] + box_gap(boxes[j2], boxes[j1]), r1):
                    continue
                pair2[n_pair] = b2
                n_pair += 1
            if n_pair == 0:
                continue
            for w1 in range(wall_start[j1], wall_start[j1 + 1]):
                top1 = walls[7, w1]
                tx1, ty1 = walls[2, w1], walls[3, w1]
                nx1, ny1 = ty1, -tx1
                dh1 = nx1 * hx + ny1 * hy - walls[5, w1]
                if not dh1 > 0.0:
                    continue  # the higher end behind wall 1
                for p2 in range(n_pair):
                    b2 = pair2[p2]
                    for f in range(f_start[b2], f_start[b2 + 1]):
                        w2 = f_w[f]
                        if w2 == w1:
                            continue
                        dl2, l1x, l1y = f_dl[f], f_lx[f], f_ly[f]
                        dl1 = nx1 * l1x + ny1 * l1y - walls[5, w1]
                        if not dl1 > 0.0:
                            continue  # l' behind wall 1
                        # s1: the line h -> l'' meets wall 1's plane at h + t1 (l'' - h), l'' = l' mirrored
                        l2x, l2y = l1x - 2.0 * dl1 * nx1, l1y - 2.0 * dl1 * ny1
                        t1 = dh1 / (dh1 + dl1)
                        s1z = hz + t1 * (lz - hz)
                        if s1z > top1 or s1z < 0.0:
                            continue
                        s1x, s1y = hx + t1 * (l2x - hx), hy + t1 * (l2y - hy)
                        a1 = tx1 * s1x + ty1 * s1y - walls[6, w1]
                        if a1 < 0.0 or a1 > walls[4, w1]:
                            continue
                        # s2: the line s1 -> l' meets wall 2's plane
                        tx2, ty2 = walls[2, w2], walls[3, w2]
                        nx2, ny2 = ty2, -tx2
                        ds2 = nx2 * s1x + ny2 * s1y - walls[5, w2]
                        if not ds2 > 0.0:
                            continue
                        t2 = ds2 / (ds2 + dl2)
                        s2z = s1z + t2 * (lz - s1z)
                        if s2z > walls[7, w2] or s2z < 0.0:
                            continue
                        s2x, s2y = s1x + t2 * (l1x - s1x), s1y + t2 * (l1y - s1y)
                        a2 = tx2 * s2x + ty2 * s2y - walls[6, w2]
                        if a2 < 0.0 or a2 > walls[4, w2]:
                            continue
                        p1 = (s1x + WALL_OFFSET_M * nx1, s1y + WALL_OFFSET_M * ny1, s1z)
                        p2 = (s2x + WALL_OFFSET_M * nx2, s2y + WALL_OFFSET_M * ny2, s2z)
                        lo_end, hi_end = (lx, ly, lz), (hx, hy, hz)
                        blocked = (
                            _leg_blocked(
                                lo_end,
                                p2,
                                verts,
                                offsets,
                                boxes,
                                grid,
                                start,
                                items,
                                tops,
                                stamp,
                                tag,
                                found,
                                cuts,
                            )
                            or _leg_blocked(
                                p2,
                                p1,
                                verts,
                                offsets,
                                boxes,
                                grid,
                                start,
                                items,
                                tops,
                                stamp,
                                tag + 1,
                                found,
                                cuts,
                            )
                            or _leg_blocked(
                                hi_end,
                                p1,
                                verts,
                                offsets,
                                boxes,
                                grid,
                                start,
                                items,
                                tops,
                                stamp,
                                tag + 2,
                                found,
                                cuts,
                            )
                        )
                        tag += 3
                        if blocked:
                            continue
                        if m == cap:
                            cap *= 2
                            pair = _grow(pair, cap)
                            which1 = _grow(which1, cap)
                            which2 = _grow(which2, cap)
                            d_r = _grow(d_r, cap)
                            sin1 = _grow(sin1, cap)
                            sin2 = _grow(sin2, cap)
                        vx, vy, vz = l2x - hx, l2y - hy, lz - hz
                        dist = np.sqrt(vx * vx + vy * vy + vz * vz)
                        c1 = (vx * nx1 + vy * ny1) / dist  # the incident direction on wall 1
                        # after wall 1 the direction is mirrored: its component along n2
                        rx, ry = vx / dist - 2.0 * c1 * nx1, vy / dist - 2.0 * c1 * ny1
                        pair[m] = i
                        which1[m] = np.int64(walls[8, w1])
                        which2[m] = np.int64(walls[8, w2])
                        d_r[m] = dist
                        sin1[m] = abs(c1)
                        sin2[m] = abs(rx * nx2 + ry * ny2)
                        m += 1
    return pair[:m], d_r[:m], sin1[:m], sin2[:m], which1[:m], which2[:m]
