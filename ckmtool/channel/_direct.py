"""Compiled direct path of the world model (float32): the LoS test, the three knife edges per
building with Epstein-Peterson's sum or Deygout's method, and the foliage depth
(:func:`ckmtool.channel._kernel._evaluate`; ``docs/channel.md`` sections 2 and 7).

One loop per pair, no temporaries: the pair is mirrored into the octant where ``dx, dy >= 0`` (a
reflection of the scene, under which the model is invariant), tested against the buildings taller
than its lower end minus its Fresnel margin (tallest first, so the loop stops at the first shorter
one), and the few buildings whose grown box the segment meets (the *candidates*) get their three
knife edges. Every operation is the float32 operation of the NumPy kernel this replaced (same
order, no fused multiply-adds, the constants rounded to float32 as NumPy rounds Python scalars), so
the gains are those of that kernel bit for bit; the one exception is the foliage depth of a ray
through three or more plant boxes, now summed over the boxes in order (NumPy's pairwise sum grouped
them by its block size), a change in the last bit of the depth.

Boxes are rows ``(x_min, y_min, x_max, y_max, top)``, float32, in four mirrored copies
``[4, k, 5]`` (octant ``o``: ``x -> -x`` if ``o & 2``, ``y -> -y`` if ``o & 1``), tallest first.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ckmtool.channel.formulas import KNIFE_EDGE_V_MIN, weissberger_db
from ckmtool.channel.shadowing import interp_at

_F0 = np.float32(0.0)
_F1 = np.float32(1.0)
_TINY = np.float32(1e-6)  # floor of |dx|, |dy|, |dz| in the slab tests [m]
_MIN_T1T = np.float32(1e-6)  # floor of t (1 - t) in v
_SAFE_DH = np.float32(1e-4)  # below this horizontal length the path's direction is taken as +x
_MIN_DIST = np.float32(1e-3)
_V_MIN = np.float32(KNIFE_EDGE_V_MIN)
_V_SHIFT = np.float32(0.1)
_J_SCALE = np.float32(10.0 ** (-0.69))  # 10^(-J/10) = _J_SCALE / r^2 with J = 6.9 + 20 log10 r
_MINUS_10 = np.float32(-10.0)
_NEG_INF = np.float32(-np.inf)
_MARGIN_CM = np.float32(0.01)
_HEIGHT_SLACK = np.float32(1.0)  # buildings tested: top > lower end - margin - this [m]


def margin_coefficient(lam: float) -> np.float32:
    """``c`` of the Fresnel margin ``c sqrt(D) + 1 cm`` beyond which ``v < -0.78`` on a path of length
    ``D``: ``v = h sqrt(2 D / (lambda d1 d2))`` and ``d1 d2 <= D^2 / 4``, so ``|h| >= 0.78 sqrt(lambda
    D / 8)`` gives ``J = 0``; 1 % and 1 cm are added for float32 rounding."""
    return np.float32(-KNIFE_EDGE_V_MIN * 1.01 * np.sqrt(lam / 8.0))


@njit(cache=True, nogil=True, inline="always")
def _inv(x):
    """``1 / x`` with ``|x|`` floored at 1e-6 (keeps the sign)."""
    if abs(x) < _TINY:
        x = -_TINY if x < _F0 else _TINY
    return _F1 / x


@njit(cache=True, nogil=True, inline="always")
def _t1t(t):
    return max(t * (_F1 - t), _MIN_T1T)


@njit(cache=True, nogil=True, inline="always")
def _edge_power(v):
    """``10^(-J(v) / 10)``: the power fraction that one knife edge lets through. [-]"""
    if not v > _V_MIN:
        return _F1
    a = max(v, _V_MIN) - _V_SHIFT
    r = np.sqrt(a * a + _F1) + a
    return _J_SCALE / (r * r)


@njit(cache=True, nogil=True, inline="always")
def _geometry(ax, ay, az, bx, by, bz, q_scale):
    """The path's float32 geometry from its higher end ``a`` to its lower end ``b``:
    ``(dx, dy, dz, dh, dist, ex, ey, q, ix, iy, iz)``."""
    dx, dy, dz = bx - ax, by - ay, bz - az
    dh = np.sqrt(dx * dx + dy * dy)
    dist = max(np.sqrt(dh * dh + dz * dz), _MIN_DIST)
    if dh > _SAFE_DH:
        ex, ey = dx / dh, dy / dh
    else:
        ex, ey = _F1, _F0
    q = q_scale / dist  # v = h sqrt(q / (t (1 - t)))
    iz = _F1 / min(dz, -_TINY)  # dz <= 0
    return dx, dy, dz, dh, dist, ex, ey, q, _inv(dx), _inv(dy), iz


@njit(cache=True, nogil=True, inline="always")
def _interval(x0, y0, x1, y1, xl, xh, yl, yh, ix, iy):
    """Parameters ``(lo, hi)`` between which the 2-D line ``a + t d`` runs inside ``[x0, x1] x [y0, y1]``
    (any direction; ``ix, iy = 1 / d``; ``xl, xh`` are ``a_x`` seen from the box's low and high side,
    e.g. ``a_x + g`` and ``a_x - g`` for a box grown by ``g``). It meets the footprint iff ``lo <= hi``."""
    tx0, tx1 = (x0 - xl) * ix, (x1 - xh) * ix
    ty0, ty1 = (y0 - yl) * iy, (y1 - yh) * iy
    return max(min(tx0, tx1), min(ty0, ty1)), min(max(tx0, tx1), max(ty0, ty1))


@njit(cache=True, nogil=True, inline="always")
def _slab(box, ax, ay, az, ix, iy, iz, g):
    """``(t_in, t_out)`` of the segment ``a + t (b - a)``, ``t in [0, 1]``, in the box
    ``[x0, x1] x [y0, y1] x [-inf, top]`` grown by ``g`` on every side (``dz <= 0``); it meets the box
    iff ``t_in < t_out``."""
    lo, hi = _interval(box[0], box[1], box[2], box[3], ax + g, ax - g, ay + g, ay - g, ix, iy)
    tz = (box[4] - (az - g)) * iz
    return max(lo, max(tz, _F0)), min(hi, _F1)


@njit(cache=True, nogil=True)
def _building(box, ax, ay, az, bx, by, geo, point, ts, us, oks):
    """Loss of one building for one path: ``(loss_db, blocks)``, and the point of its least obstructed
    edge (smallest ``v``, Deygout's split point) written to ``point [3]`` when ``point`` is not empty.
    ``ts, us, oks [8]`` are scratch arrays.

    Three knife edges -- the roof and the two vertical sides (left and right of the path in the
    horizontal plane) -- added in power; see ``docs/channel.md``.
    """
    dx, dy, dz, dh, dist, ex, ey, q, ix, iy, iz = geo
    x0, y0, x1, y1, top = box[0], box[1], box[2], box[3], box[4]

    # Roof: 2-D crossing of the footprint, t in [t_in, t_out]; the worst of its two ends (max v).
    lo, hi = _interval(x0, y0, x1, y1, ax, ax, ay, ay, ix, iy)
    t_in, t_out = max(lo, _F0), min(hi, _F1)
    crossing = t_in <= t_out
    h_in = top - (az + t_in * dz)
    h_out = top - (az + t_out * dz)
    blocks = crossing and max(h_in, h_out) > _F0
    v_in = h_in * np.sqrt(q / _t1t(t_in))
    v_out = h_out * np.sqrt(q / _t1t(t_out))

    # Sides: the footprint clipped to the slab 0 <= s <= dh along the path, in path coordinates
    # (s along, u across): its corners inside the slab and its chords on the lines s = 0, s = dh.
    dh_safe = max(dh, _SAFE_DH)
    for c in range(4):
        cx = (x0 if c == 0 or c == 3 else x1) - ax
        cy = (y0 if c < 2 else y1) - ay
        s_c = cx * ex + cy * ey
        us[c] = cy * ex - cx * ey
        oks[c] = s_c >= _F0 and s_c <= dh
        ts[c] = min(max(s_c / dh_safe, _F0), _F1)
    inx, iny = _inv(-ey), _inv(ex)  # the lines run along n = (-ey, ex)
    lo0, hi0 = _interval(x0, y0, x1, y1, ax, ax, ay, ay, inx, iny)
    lod, hid = _interval(x0, y0, x1, y1, bx, bx, by, by, inx, iny)
    us[4], us[5], us[6], us[7] = lo0, hi0, lod, hid
    ts[4], ts[5], ts[6], ts[7] = _F0, _F0, _F1, _F1
    oks[4] = oks[5] = lo0 <= hi0
    oks[6] = oks[7] = lod <= hid
    relevant, k_plus, v_plus, k_minus, v_minus = side_extremes(ts, us, oks, 8, q)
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


@njit(cache=True, nogil=True, inline="always")
def side_extremes(ts, us, oks, n, q):
    """``(relevant, k_plus, v_plus, k_minus, v_minus)`` of the side points ``ts, us`` whose ``oks``
    hold (of the first ``n``): going round the ``+u`` side must clear every point, so ``v_plus =
    max u c(t)``, ``v_minus = max (-u) c(t)``, ``k_*`` the points that set them."""
    relevant = False
    k_plus, k_minus, v_plus, v_minus = 0, 0, _NEG_INF, _NEG_INF
    for c in range(n):
        if oks[c]:
            relevant = True
            vc = us[c] * np.sqrt(q / _t1t(ts[c]))
            if c == 0 or vc > v_plus:
                k_plus, v_plus = c, vc
            if c == 0 or -vc > v_minus:
                k_minus, v_minus = c, -vc
    return relevant, k_plus, v_plus, k_minus, v_minus


@njit(cache=True, nogil=True, inline="always")
def edges_loss(
    top, ax, ay, az, geo, crossing, t_in, t_out, v_in, v_out, ts, us, k_plus, k_minus, v_plus, v_minus, point
):
    """The three knife edges' loss of one building from its roof crossing (``crossing``, the ends
    ``t_in, t_out`` and their ``v``) and its side points (``ts, us``; ``k_plus, k_minus`` the ones
    that set ``v_plus, v_minus``), and the point of its least obstructed edge into ``point`` when
    it is not empty (Deygout's split point). [dB] The tail of :func:`_building` and of the polygon
    kernel's ``_polygon_building``."""
    dx, dy, dz, dh, ex, ey, q = geo[0], geo[1], geo[2], geo[3], geo[5], geo[6], geo[7]
    v_roof_cross = max(v_in, v_out)
    # A ray beside the footprint: its roof edge is taken at the nearest point on the clear side
    # (continuous with the crossing case as the ray slides off a corner).
    near = k_minus if v_minus <= v_plus else k_plus
    t_near = ts[near]
    v_roof_side = (top - (az + t_near * dz)) * np.sqrt(q / _t1t(t_near))
    v_roof = v_roof_cross if crossing else v_roof_side

    # (P+ + P-) is symmetric, so the result is exactly invariant under the mirror reflections
    power = _edge_power(v_roof) + (_edge_power(v_plus) + _edge_power(v_minus))
    loss = _MINUS_10 * np.log10(min(power, _F1))
    if point.shape[0]:
        # roof: the crossing end with the larger v (or the nearest point beside the footprint)
        t_r = (t_in if v_in >= v_out else t_out) if crossing else t_near
        if v_roof <= min(v_plus, v_minus):
            point[0], point[1], point[2] = ax + t_r * dx, ay + t_r * dy, top
        else:
            # side: the clipped footprint point that sets v+ (v-), on the vertical edge at the ray's height
            k_side = k_plus if v_plus <= v_minus else k_minus
            t_s, u_s = ts[k_side], us[k_side]
            s_s = t_s * dh
            point[0] = ax + s_s * ex - u_s * ey
            point[1] = ay + s_s * ey + u_s * ex
            point[2] = az + t_s * dz
    return loss


@njit(cache=True, nogil=True)
def _sub_path_loss(box, a, b, q_scale, no_point, ts, us, oks):
    """Loss of one building for the sub-path ``a -- b`` (either end may be the higher). [dB]"""
    hi, lo = (a, b) if a[2] >= b[2] else (b, a)
    geo = _geometry(hi[0], hi[1], hi[2], lo[0], lo[1], lo[2], q_scale)
    loss, _ = _building(box, hi[0], hi[1], hi[2], lo[0], lo[1], geo, no_point, ts, us, oks)
    return loss


@njit(cache=True, nogil=True)
def direct_path(
    uav, gu, mirror, buildings, plants, q_scale, margin_c, deygout, vegetation, tail, table, out, depth
):
    """Every direct-path term of the pairs ``uav, gu [n, 3]`` (float64; computed in float32 from the
    higher end ``a`` to the lower end ``b``, each pair mirrored into its octant when ``mirror``).

    ``q_scale = 2 / lambda`` and ``margin_c`` (:func:`margin_coefficient`) as float32; ``deygout``:
    Deygout's method (the main building plus the largest loss on each side of its split point, one
    level), else the knife-edge losses of all buildings summed (in float64). ``tail = (fspl_1m,
    max_diffraction_db, wb_lin, wb_power, wb_cap, shadowing, inv_step, sigma_los, sigma_nlos)``, with
    ``table`` the shadowing lattice (:func:`ckmtool.channel.shadowing.interp_at`). Writes ``out =
    (los, fspl_db, diffraction_db, vegetation_db, shadow_db, gain_db)`` ``[n]`` and the foliage depth
    ``depth [n]`` (float32, m).
    """
    shadowing = tail[5]
    nb = buildings.shape[1]
    n_cand_max = max(nb, 1)
    losses = np.empty(n_cand_max, np.float32)
    cands = np.empty(n_cand_max, np.int64)
    points = np.empty((n_cand_max, 3), np.float32)
    no_point = np.empty(0, np.float32)
    ts, us, oks = np.empty(8, np.float32), np.empty(8, np.float32), np.empty(8, np.bool_)
    for i in range(uav.shape[0]):
        pu, pg = uav[i], gu[i]
        hi, lo = (pu, pg) if pu[2] >= pg[2] else (pg, pu)
        hx, hy, hz = np.float32(hi[0]), np.float32(hi[1]), np.float32(hi[2])
        lx, ly, lz = np.float32(lo[0]), np.float32(lo[1]), np.float32(lo[2])
        o = ((2 if hx > lx else 0) + (1 if hy > ly else 0)) if mirror else 0
        sx = np.float32(-1.0) if o & 2 else _F1
        sy = np.float32(-1.0) if o & 1 else _F1
        ax, ay, az = sx * hx, sy * hy, hz
        bx, by, bz = sx * lx, sy * ly, lz
        geo = _geometry(ax, ay, az, bx, by, bz, q_scale)
        dz, dist, ix, iy, iz = geo[2], geo[4], geo[8], geo[9], geo[10]
        grow = margin_c * np.sqrt(dist) + _MARGIN_CM
        floor = bz - grow - _HEIGHT_SLACK
        bo = buildings[o]
        n_c = 0
        blocked = False
        total64 = 0.0
        for j in range(nb):
            if not bo[j, 4] > floor:
                break
            t_in, t_out = _slab(bo[j], ax, ay, az, ix, iy, iz, grow)
            if t_in < t_out:
                loss, blocks = _building(bo[j], ax, ay, az, bx, by, geo, points[n_c], ts, us, oks)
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
            m = (points[main, 0], points[main, 1], points[main, 2])
            for side in range(2):
                p0, p1 = (a, m) if side == 0 else (m, b)
                worst = _F0
                for c in range(n_c):
                    if c == main or not losses[c] > _F0:
                        continue
                    sub = _sub_path_loss(bo[cands[c]], p0, p1, q_scale, no_point, ts, us, oks)
                    if not worst >= sub:
                        worst = sub
                total = total + worst
            diff_i = total
        depth_i = _F0
        po = plants[o]
        if vegetation and po.shape[0] and bz < po[0, 4]:
            acc = _F0
            for j in range(po.shape[0]):
                if not po[j, 4] > bz:
                    break
                t_in, t_out = _slab(po[j], ax, ay, az, ix, iy, iz, _F0)
                acc = acc + max(t_out - t_in, _F0)
            depth_i = acc * dist
        depth[i] = depth_i
        pair_terms(i, pu, pg, blocked, diff_i, depth_i, vegetation, tail, out)
    if shadowing:
        shadow_terms(gu, tail, table, out)


@njit(cache=True, nogil=True, inline="always")
def pair_terms(i, pu, pg, blocked, diff_i, depth_i, vegetation, tail, out):
    """The float64 terms of pair ``i`` from its geometry (blocked, diffraction and foliage depth in
    float32) into ``out`` (:func:`direct_path`'s): FSPL, the diffraction cap, Weissberger's loss."""
    fspl_1m, max_diff_db, wb_lin, wb_power, wb_cap = tail[0], tail[1], tail[2], tail[3], tail[4]
    o_los, o_fspl, o_diff, o_veg, o_gain = out[0], out[1], out[2], out[3], out[5]
    # |u - g|^2 summed as (x^2 + z^2) + y^2, NumPy's einsum order (bit for bit)
    ux, uy, uz = pu[0] - pg[0], pu[1] - pg[1], pu[2] - pg[2]
    d64 = np.sqrt((ux * ux + uz * uz) + uy * uy)
    # FSPL(max(d, 1 m)) = FSPL(1 m) + 20 log10(max(d, 1 m)) (ITU-R P.525)
    fspl = fspl_1m + 20.0 * np.log10(max(d64, 1.0))
    diff_db = min(np.float64(diff_i), max_diff_db)
    gain = -(fspl + diff_db)
    o_los[i], o_fspl[i], o_diff[i] = not blocked, fspl, diff_db
    if vegetation:
        veg = weissberger_db(np.float64(depth_i), wb_lin, wb_power, wb_cap)
        gain -= veg
        o_veg[i] = veg
    o_gain[i] = gain


@njit(cache=True, nogil=True)
def shadow_terms(gu, tail, table, out):
    """The shadowing term of every pair into ``out`` (a loop of its own: its table reads, cache
    misses, overlap)."""
    inv_step, sigma_los, sigma_nlos = tail[6], tail[7], tail[8]
    o_los, o_shadow, o_gain = out[0], out[4], out[5]
    for i in range(gu.shape[0]):
        shadow = (sigma_los if o_los[i] else sigma_nlos) * interp_at(table, inv_step, gu[i, 0], gu[i, 1])
        o_gain[i] += shadow
        o_shadow[i] = shadow
