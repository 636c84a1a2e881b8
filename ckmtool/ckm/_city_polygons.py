"""Compiled building columns of the field map's city features on footprint polygons
(:func:`ckmtool.ckm.city.city_features`, module docstring "Polygons"): one loop per row.

A row's candidates are the buildings listed in the grid cells within its Fresnel margin
(:mod:`ckmtool.footprint_index`), taller than its lower end minus the margin, whose bounding box
grown by the margin its horizontal segment meets; they are taken in the scene's order (tallest
first), as the box path takes its candidates. In float32 like the box path; the per-row sums of the
inside length in float64. Never imports the world model.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ckmtool.footprint_index import near_buildings, sort_head

_F0 = np.float32(0.0)
_F1 = np.float32(1.0)
_MIN_T1T = np.float32(1e-6)
_SAFE_DH = np.float32(1e-4)


@njit(cache=True, nogil=True, inline="always")
def _c(q, t):
    """``sqrt(q / max(t (1 - t), 1e-6))``: ``v`` per metre of clearance at parameter ``t``."""
    return np.sqrt(q / max(t * (_F1 - t), _MIN_T1T))


@njit(cache=True, nogil=True)
def polygon_columns(ax, ay, az, dz, dh, d, ex, ey, inv_dh, q, iz, ix, iy, margin, bx, by,
                    verts, offsets, boxes, grid, start, items, v_min, v_max, clip_m, out):  # fmt: skip
    """Columns ``los, n_crossed, inside_m, roof_clearance_m, v_roof, v_side_near, v_side_far``
    (0, 1, 2, 3, 5, 7, 9 of :data:`ckmtool.ckm.city.FEATURES`) of every row into ``out [n, 11]``.

    Per row (float32 ``[n]`` arrays of :class:`ckmtool.ckm.city._Links`, from the lower end ``a``
    to the higher end ``b = (bx, by)``): ``verts [V, 2]`` float32, ``offsets [B + 1]``, ``boxes
    [B, 5]`` float32 bounding boxes and roofs, tallest first, ``grid, start, items`` of
    :func:`ckmtool.footprint_index.polygon_grid`. The J columns are left to the caller.
    """
    n = ax.shape[0]
    nb = boxes.shape[0]
    kmax = 0
    for j in range(nb):
        kmax = max(kmax, offsets[j + 1] - offsets[j])
    cross = np.empty(max(kmax, 1), np.float32)
    found = np.empty(max(nb, 1), np.int64)
    stamp = np.full(max(nb, 1), -1, np.int64)
    tops = boxes[:, 4].copy() if nb else np.zeros(1, np.float32)
    neg = np.float32(-np.inf)
    for i in range(n):
        out[i, 0] = 1.0
        out[i, 3] = -clip_m
        out[i, 5] = v_min
        out[i, 7] = v_min
        out[i, 9] = v_min
        if nb == 0:
            continue
        g = margin[i]
        n_near = near_buildings(
            ax[i], ay[i], bx[i], by[i], g, az[i] - g, tops, grid, start, items, stamp, i, found
        )
        n_crossed = 0
        inside_sum = 0.0
        have = False
        best = neg
        b_h, b_roof, b_near, b_far = _F0, _F0, _F0, _F0
        dh_safe = max(dh[i], _SAFE_DH)
        for m in range(n_near):
            j = found[m]
            # the segment's 2-D crossing of the bounding box grown by the margin (the box path's test)
            tx0, tx1 = (boxes[j, 0] - (ax[i] + g)) * ix[i], (boxes[j, 2] - (ax[i] - g)) * ix[i]
            ty0, ty1 = (boxes[j, 1] - (ay[i] + g)) * iy[i], (boxes[j, 3] - (ay[i] - g)) * iy[i]
            lo_b = max(max(min(tx0, tx1), min(ty0, ty1)), _F0)
            hi_b = min(min(max(tx0, tx1), max(ty0, ty1)), _F1)
            if not lo_b <= hi_b:
                continue
            top = boxes[j, 4]
            v0, v1 = offsets[j], offsets[j + 1]
            k = v1 - v0
            # crossings of the path's line u = 0 with the edges (half-open rule), sorted
            nc = 0
            v_plus, v_minus = neg, neg
            t_plus, t_minus = _F0, _F0
            for c in range(k):
                e = c + 1 if c + 1 < k else 0
                rx0, ry0 = verts[v0 + c, 0] - ax[i], verts[v0 + c, 1] - ay[i]
                rx1, ry1 = verts[v0 + e, 0] - ax[i], verts[v0 + e, 1] - ay[i]
                s0, u0 = rx0 * ex[i] + ry0 * ey[i], ry0 * ex[i] - rx0 * ey[i]
                s1, u1 = rx1 * ex[i] + ry1 * ey[i], ry1 * ex[i] - rx1 * ey[i]
                if (u0 > 0) != (u1 > 0):
                    cross[nc] = (s0 + (s1 - s0) * (u0 / (u0 - u1))) / dh_safe
                    nc += 1
                # side edges: the vertices between the terminals
                t_v = s0 * inv_dh[i]
                if t_v >= 0 and t_v <= 1:
                    uc = u0 * _c(q[i], t_v)
                    if uc > v_plus:
                        v_plus, t_plus = uc, t_v
                    if -uc > v_minus:
                        v_minus, t_minus = -uc, t_v
            sort_head(cross, nc)
            t_in, t_out = np.float32(np.inf), np.float32(-np.inf)
            t_roof = (top - az[i]) * iz[i]
            inside = 0.0
            crossed = False
            for p in range(0, nc - 1, 2):
                lo_c, hi_c = max(cross[p], _F0), min(cross[p + 1], _F1)
                if lo_c <= hi_c:
                    t_in, t_out = min(t_in, lo_c), max(t_out, hi_c)
                    part = max(min(hi_c, t_roof) - lo_c, _F0)
                    if part > 0:
                        crossed = True
                    inside += np.float64(part * d[i])
            crossing = t_in <= t_out
            if not crossing:
                t_in, t_out = _F0, _F0
            n_crossed += crossed
            inside_sum += inside
            h_in = top - (az[i] + t_in * dz[i])
            h_out = top - (az[i] + t_out * dz[i])
            v_in, v_out = h_in * _c(q[i], t_in), h_out * _c(q[i], t_out)
            v_roof = v_in if v_in >= v_out else v_out
            h_roof = h_in if v_in >= v_out else h_out
            has_corner = v_plus > neg
            v_near, v_far = min(v_plus, v_minus), max(v_plus, v_minus)
            t_near = t_minus if v_minus <= v_plus else t_plus
            if not crossing:
                h_roof = top - (az[i] + t_near * dz[i])
                v_roof = h_roof * _c(q[i], t_near)
            if not has_corner:
                v_near = v_max if crossing else neg
                v_far = v_near
            if not (crossing or has_corner):
                continue
            obstruction = min(v_roof, v_near)
            if not have or obstruction >= best:  # ties: the later candidate, as the box path
                have, best = True, obstruction
                b_h, b_roof, b_near, b_far = h_roof, v_roof, v_near, v_far
        out[i, 0] = n_crossed == 0
        out[i, 1] = n_crossed
        out[i, 2] = inside_sum
        if have and best >= v_min:
            out[i, 3] = min(max(b_h, -clip_m), clip_m)
            out[i, 5] = min(max(b_roof, v_min), v_max)
            out[i, 7] = min(max(b_near, v_min), v_max)
            out[i, 9] = min(max(b_far, v_min), v_max)
