"""Private float32 kernel of the world model: slab tests, knife edges, blocking, threads, cache.

Only :func:`evaluate` is meant to be called from outside this module (by ``world.py``). The pairs
are grouped by mirror octant and by the number of relevant buildings, every block is tested only
against the boxes that can touch it, and the three-edge diffraction runs only on the few
(pair, building) candidates inside the Fresnel margin (``docs/channel.md``, sections 2 and 7). A
pair's result does not depend on the other pairs of the call, on the blocking or on threading.
"""

from __future__ import annotations

import os
import threading
import weakref
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ckmtool.channel.formulas import (
    KNIFE_EDGE_V_MIN,
    ground_reflection_coefficient,
    weissberger_loss_db,
)
from ckmtool.channel.materials import complex_permittivity
from ckmtool.channel.params import ChannelParams
from ckmtool.channel.shadowing import _interp, _table_for
from ckmtool.scene import Scene
from ckmtool.units import free_space_path_loss_db, wavelength_m

__all__ = ["evaluate"]

_J_SCALE = 10.0 ** (-0.69)  # 10^(-6.9 / 10): J(v) = 6.9 + 20 log10 r  <=>  10^(-J/10) = _J_SCALE / r^2
_MIN_DISTANCE_M = 1.0  # FSPL guard: d -> max(d, 1 m)
_TINY_M = 1e-6  # floor of |dx|, |dy|, |dz| in the slab tests [m]
_MIN_T1T = 1e-6  # floor of t (1 - t) in v (d1 d2 >= 1e-6 D^2)
_SUB_BLOCK = 1024  # pairs per building slab test inside a block
_SLAB_ELEMENTS = 1 << 18  # at most this many (pair, box) elements per slab test
_DEFAULT_WORKERS = min(os.cpu_count() or 1, 8)
_SMALL_BLOCK = 256  # windows up to this size run as one block of mixed directions


# ---------------------------------------------------------------------------------------- geometry
class _Pairs:
    """Per-pair geometry of one block (float32), running from the higher end ``a`` to the lower ``b``.

    The block is mirrored (x -> -x and/or y -> -y) so that ``dx, dy >= 0``; the model is invariant
    under these reflections, and ``dz <= 0`` by construction.
    """

    __slots__ = (
        "ax",
        "ay",
        "az",
        "bx",
        "by",
        "dx",
        "dy",
        "dz",
        "dist",
        "dh",
        "ex",
        "ey",
        "q",
        "margin",
        "ix",
        "iy",
        "iz",
        "lam",
    )

    def __init__(self, ax, ay, az, bx, by, bz, lam: float):
        f32 = np.float32
        self.ax, self.ay, self.az, self.bx, self.by = ax, ay, az, bx, by
        self.lam = lam
        self.dx, self.dy, self.dz = bx - ax, by - ay, bz - az
        self.dh = np.sqrt(self.dx * self.dx + self.dy * self.dy)
        self.dist = np.maximum(np.sqrt(self.dh * self.dh + self.dz * self.dz), f32(1e-3))
        safe = self.dh > 1e-4
        self.ex = np.where(safe, self.dx / np.where(safe, self.dh, f32(1)), f32(1))
        self.ey = np.where(safe, self.dy / np.where(safe, self.dh, f32(1)), f32(0))
        self.q = f32(2.0 / lam) / self.dist  # v = h sqrt(q / (t (1 - t)))
        self.margin = _margin_m(self.dist, lam)
        self.ix, self.iy = _inv(self.dx), _inv(self.dy)
        self.iz = f32(1) / np.minimum(self.dz, f32(-_TINY_M))  # dz <= 0


def _margin_m(dist, lam: float):
    """Clearance beyond which ``v < -0.78`` everywhere on a path of length ``dist``. [m]

    ``v = h sqrt(2 D / (lambda d1 d2))`` and ``d1 d2 <= D^2 / 4``, so ``|h| >= 0.78 sqrt(lambda D / 8)``
    gives ``J = 0``; 1 % and 1 cm are added for float32 rounding.
    """
    return (
        np.float32(-KNIFE_EDGE_V_MIN * 1.01 * np.sqrt(lam / 8.0)) * np.sqrt(dist) + np.float32(0.01)
    ).astype(np.float32)


def _inv(x: np.ndarray) -> np.ndarray:
    """``1 / x`` with ``|x|`` floored at ``_TINY_M`` (keeps the sign; slab tests stay NaN-free)."""
    tiny = np.float32(_TINY_M)
    return np.float32(1) / np.where(np.abs(x) < tiny, np.where(x < 0, -tiny, tiny), x)


class _Workspace(threading.local):
    """Per-thread scratch buffers for the ``[pairs, boxes]`` slab tests (no page faults per block)."""

    def get(self, size: int):
        bufs = getattr(self, "bufs", None)
        if bufs is None or bufs[0].size < size:
            bufs = self.bufs = [np.empty(size, np.float32) for _ in range(3)] + [np.empty(size, bool)]
        return bufs


_WS = _Workspace()


def _slab(p: _Pairs, boxes: np.ndarray, grow: np.ndarray | None, r0: int, r1: int):
    """Entry/exit parameters ``[c, k]`` of each segment with each box, for ``dx, dy >= 0, dz <= 0``.

    Boxes are ``[x0, x1] x [y0, y1] x [-inf, top]``, grown by ``grow [c]`` on every side. The segment
    is ``a + t (b - a)``, ``t in [0, 1]``; it meets the box iff ``t_in < t_out``. Only pairs
    ``r0:r1`` of the block are tested. Returns views into the thread's workspace
    ``(t_in, t_out, scratch, mask)``.
    """
    c, k = r1 - r0, len(boxes)
    a_, t_in, t_out, mask = (buf[: c * k].reshape(c, k) for buf in _WS.get(c * k))
    x0, y0, x1, y1, top = (boxes[None, :, i] for i in range(5))
    r = slice(r0, r1)
    ix, iy, iz = p.ix[r, None], p.iy[r, None], p.iz[r, None]
    ax, ay, az = p.ax[r, None], p.ay[r, None], p.az[r, None]
    if grow is None:
        xl = xh = ax
        yl = yh = ay
        zz = az
    else:
        g = grow[r, None]
        xl, xh, yl, yh, zz = ax + g, ax - g, ay + g, ay - g, az - g
    np.subtract(x0, xl, out=t_in)
    t_in *= ix
    np.subtract(y0, yl, out=a_)
    a_ *= iy
    np.maximum(t_in, a_, out=t_in)
    np.subtract(top, zz, out=a_)
    a_ *= iz
    np.maximum(t_in, a_, out=t_in)
    np.maximum(t_in, 0, out=t_in)
    np.subtract(x1, xh, out=t_out)
    t_out *= ix
    np.subtract(y1, yh, out=a_)
    a_ *= iy
    np.minimum(t_out, a_, out=t_out)
    np.minimum(t_out, 1, out=t_out)
    return t_in, t_out, a_, mask


def _slab_any_direction(p: _Pairs, boxes: np.ndarray, grow: np.ndarray | None, r0: int, r1: int):
    """:func:`_slab` for blocks of mixed directions (any sign of dx, dy; small blocks only)."""
    r = slice(r0, r1)
    g = np.float32(0) if grow is None else grow[r, None]
    x0, y0, x1, y1, top = (boxes[None, :, i] for i in range(5))
    ax, ay, az = p.ax[r, None], p.ay[r, None], p.az[r, None]
    lo, hi = _footprint_interval(x0, y0, x1, y1, ax + g, ax - g, ay + g, ay - g, p.ix[r, None], p.iy[r, None])
    tz = (top - (az - g)) * p.iz[r, None]
    t_in = np.maximum(lo, np.maximum(tz, 0))
    t_out = np.minimum(hi, np.float32(1))
    return t_in, t_out, np.empty_like(t_in), np.empty(t_in.shape, bool)


def _footprint_interval(x0, y0, x1, y1, xl, xh, yl, yh, ix, iy):
    """Parameters ``(lo, hi)`` between which the 2-D line ``a + t d`` runs inside ``[x0, x1] x [y0, y1]``.

    Any direction; ``ix, iy`` are ``1 / d`` (see :func:`_inv`). ``xl, xh`` (``yl, yh``) are ``a_x``
    (``a_y``) as seen from the low and the high side of the box, e.g. ``a_x + g`` and ``a_x - g``
    for a box grown by ``g``. The line meets the footprint iff ``lo <= hi``.
    """
    tx0, tx1 = (x0 - xl) * ix, (x1 - xh) * ix
    ty0, ty1 = (y0 - yl) * iy, (y1 - yh) * iy
    return (
        np.maximum(np.minimum(tx0, tx1), np.minimum(ty0, ty1)),
        np.minimum(np.maximum(tx0, tx1), np.maximum(ty0, ty1)),
    )


def _t1t(t):
    return np.maximum(t * (1 - t), np.float32(_MIN_T1T))


def _building_losses(p: _Pairs, idx: np.ndarray, b: np.ndarray, points: bool = False):
    """Loss of building rows ``b [k, 5]`` for pairs ``idx [k]``: ``(loss_db [k], blocks [k])``.

    Three knife edges per building -- the roof and the two vertical sides (left and right of the
    path in the horizontal plane) -- added in power; see ``docs/channel.md``. ``points``: also the
    point ``[k, 3]`` of the building's least obstructed edge (smallest ``v``: the one most power
    goes round), the split point of Deygout's method (``_deygout``).
    """
    f32 = np.float32
    ax, ay, az = p.ax[idx], p.ay[idx], p.az[idx]
    dz = p.dz[idx]
    dh, ex, ey, q = p.dh[idx], p.ex[idx], p.ey[idx], p.q[idx]
    bx, by = p.bx[idx], p.by[idx]
    x0, y0, x1, y1, top = (b[:, i] for i in range(5))

    # Roof: 2-D crossing of the footprint, t in [t_in, t_out]; the worst of its two ends (max v).
    lo, hi = _footprint_interval(x0, y0, x1, y1, ax, ax, ay, ay, p.ix[idx], p.iy[idx])
    t_in = np.maximum(lo, f32(0))
    t_out = np.minimum(hi, f32(1))
    crossing = t_in <= t_out
    h_in = top - (az + t_in * dz)
    h_out = top - (az + t_out * dz)
    blocks = crossing & (np.maximum(h_in, h_out) > 0)
    v_roof_cross = np.maximum(h_in * np.sqrt(q / _t1t(t_in)), h_out * np.sqrt(q / _t1t(t_out)))

    # Sides: the footprint clipped to the slab 0 <= s <= dh along the path, in path coordinates
    # (s along, u across): its corners inside the slab and its chords on the lines s = 0, s = dh.
    cx = np.stack([x0, x1, x1, x0], axis=1) - ax[:, None]
    cy = np.stack([y0, y0, y1, y1], axis=1) - ay[:, None]
    s_c = cx * ex[:, None] + cy * ey[:, None]
    u_c = cy * ex[:, None] - cx * ey[:, None]
    ok_c = (s_c >= 0) & (s_c <= dh[:, None])
    inx, iny = _inv(-ey), _inv(ex)  # the lines run along n = (-ey, ex)
    chords = []
    for px, py in ((ax, ay), (bx, by)):
        lo, hi = _footprint_interval(x0, y0, x1, y1, px, px, py, py, inx, iny)
        chords.append((lo, hi, lo <= hi))
    (lo0, hi0, ok0), (lod, hid, okd) = chords
    zeros, ones = np.zeros_like(dh), np.ones_like(dh)
    t = np.concatenate(
        [np.clip(s_c / np.maximum(dh, f32(1e-4))[:, None], 0, 1), np.stack([zeros, zeros, ones, ones], 1)], 1
    )
    u = np.concatenate([u_c, np.stack([lo0, hi0, lod, hid], 1)], 1)
    ok = np.concatenate([ok_c, np.stack([ok0, ok0, okd, okd], 1)], 1)
    relevant = ok.any(axis=1)
    c = np.sqrt(q[:, None] / _t1t(t))
    neg = f32(-np.inf)
    v_plus_all = np.where(ok, u * c, neg)  # going round the +u side must clear every point
    v_minus_all = np.where(ok, -u * c, neg)
    rows = np.arange(len(idx))
    k_plus, k_minus = v_plus_all.argmax(axis=1), v_minus_all.argmax(axis=1)  # the points that set v+, v-
    v_plus, v_minus = v_plus_all[rows, k_plus], v_minus_all[rows, k_minus]

    # A ray beside the footprint: its roof edge is taken at the nearest point on the clear side
    # (continuous with the crossing case as the ray slides off a corner).
    near = np.where(v_minus <= v_plus, k_minus, k_plus)
    t_near = t[rows, near]
    v_roof_side = (top - (az + t_near * dz)) * np.sqrt(q / _t1t(t_near))
    v_roof = np.where(crossing, v_roof_cross, v_roof_side)

    p_plus, p_minus = _edge_power(v_plus), _edge_power(v_minus)
    # (P+ + P-) is symmetric, so the result is exactly invariant under the mirror reflections
    power = _edge_power(v_roof) + (p_plus + p_minus)
    loss = -10.0 * np.log10(np.minimum(power, f32(1)))
    out = np.where(relevant, loss, f32(0)), blocks & relevant
    if not points:
        return out
    # roof: the crossing end with the larger v (or the nearest point beside the footprint)
    t_cross = np.where(h_in * np.sqrt(q / _t1t(t_in)) >= h_out * np.sqrt(q / _t1t(t_out)), t_in, t_out)
    t_r = np.where(crossing, t_cross, t_near)
    roof = np.stack([ax + t_r * (bx - ax), ay + t_r * (by - ay), top], axis=1)
    # side: the clipped footprint point that sets v+ (v-), on the vertical edge at the ray's height
    k_side = np.where(v_plus <= v_minus, k_plus, k_minus)
    t_s, u_s = t[rows, k_side], u[rows, k_side]
    s_s = t_s * dh
    side = np.stack([ax + s_s * ex - u_s * ey, ay + s_s * ey + u_s * ex, az + t_s * dz], axis=1)
    use_roof = v_roof <= np.minimum(v_plus, v_minus)
    return (*out, np.where(use_roof[:, None], roof, side).astype(f32))


def _edge_power(v: np.ndarray) -> np.ndarray:
    """``10^(-J(v) / 10)``: the power fraction that one knife edge lets through. [-]"""
    a = np.maximum(v, np.float32(KNIFE_EDGE_V_MIN)) - np.float32(0.1)
    r = np.sqrt(a * a + 1) + a
    return np.where(v > KNIFE_EDGE_V_MIN, np.float32(_J_SCALE) / (r * r), np.float32(1))


# ---------------------------------------------------------------------------------------- evaluation
class _Model:
    """Everything one call needs besides the pairs: sorted and mirrored boxes, wavelength, table."""

    def __init__(self, scene: Scene, frequency_hz: float, params: ChannelParams, shadowing: bool):
        self.lam = wavelength_m(frequency_hz)
        self.params = params
        self.wall_eta = complex_permittivity(params.wall_material, frequency_hz)  # diffraction="utd"
        b = scene.buildings[np.argsort(-scene.buildings[:, 4], kind="stable")]
        pl = scene.plants[np.argsort(-scene.plants[:, 4], kind="stable")]
        self.heights_asc = b[::-1, 4].copy()
        # mirrored copies per octant (sx, sy): x -> sx x maps [x0, x1] to [sx x0, sx x1] sorted
        self.buildings, self.plants = [], []
        for octant in range(4):
            sx, sy = _signs(octant)
            self.buildings.append(_mirror(b, sx, sy))
            self.plants.append(_mirror(pl, sx, sy))
        self.table = _table_for(scene, params) if shadowing else None
        self._grid = None

    def footprint_grid(self):
        """``(numbers [5], start, items, top)``: the uniform grid of the unmirrored footprints that the
        compiled leg tests walk (:func:`ckmtool.channel._reflections.footprint_grid`), built once."""
        if self._grid is None:
            from ckmtool.channel import _reflections

            x0, y0, cell, nx, ny, start, items, top = _reflections.footprint_grid(
                self.buildings[0].astype(float)
            )
            self._grid = (np.array([x0, y0, cell, nx, ny], float), start, items, top)
        return self._grid


_MODELS: dict = {}  # (id(scene), frequency, params, shadowing) -> (weakref to scene, _Model)
_MODELS_LOCK = threading.Lock()


def _model_for(scene: Scene, frequency_hz: float, params: ChannelParams, shadowing: bool) -> _Model:
    """Cached :class:`_Model` per scene object (scenes are immutable; hashing one costs a SHA-256)."""
    key = (id(scene), frequency_hz, params, shadowing)
    hit = _MODELS.get(key)
    if hit is not None and hit[0]() is scene:
        return hit[1]
    model = _Model(scene, frequency_hz, params, shadowing)
    with _MODELS_LOCK:
        if len(_MODELS) >= 16:
            _MODELS.pop(next(iter(_MODELS)))
        _MODELS[key] = (weakref.ref(scene), model)
    return model


def _signs(octant: int):
    return (-1.0 if octant & 2 else 1.0), (-1.0 if octant & 1 else 1.0)


def _mirror(boxes: np.ndarray, sx: float, sy: float) -> np.ndarray:
    x = np.sort(sx * boxes[:, [0, 2]], axis=1)
    y = np.sort(sy * boxes[:, [1, 3]], axis=1)
    return np.ascontiguousarray(
        np.column_stack([x[:, 0], y[:, 0], x[:, 1], y[:, 1], boxes[:, 4]]), np.float32
    )


def _evaluate(
    model: _Model,
    uav,
    gu,
    out: dict,
    *,
    vegetation: bool,
    shadowing: bool,
    frequency_hz: float,
    deygout=False,
):
    """Fill the output arrays ``out`` (``[n]`` each, see :class:`ChannelTerms`; plus ``depth_m``).

    Pairs are processed in windows of ``8 chunk_pairs`` (threaded); inside a window they are grouped
    by mirror octant and by the number of buildings taller than their lower end, in blocks of at most
    ``chunk_pairs``, so that each block is tested only against the boxes that can touch it. Every
    temporary is window-sized.
    """
    n = len(uav)
    params = model.params
    nb = len(model.heights_asc)
    step = params.chunk_pairs
    window = 8 * step
    fspl_at_1m = float(free_space_path_loss_db(1.0, frequency_hz))

    def work(start):
        sl = slice(start, min(start + window, n))
        u64, g64 = uav[sl], gu[sl]
        u, g = u64.astype(np.float32), g64.astype(np.float32)
        m = len(u)
        up = (u64[:, 2] >= g64[:, 2])[:, None]
        hi = np.where(up, u, g)
        lo = np.where(up, g, u)
        delta = u64 - g64
        dist = np.sqrt(np.einsum("ij,ij->i", delta, delta))
        # buildings that can matter: taller than the lower end minus the largest Fresnel margin
        m_max = float(_margin_m(np.float32(max(float(dist.max()), 1e-3)), model.lam))
        n_rel = nb - np.searchsorted(model.heights_asc, lo[:, 2] - m_max, side="right")
        los = np.ones(m, bool)
        diff = np.zeros(m, np.float32)
        depth = np.zeros(m, np.float32)
        if m <= _SMALL_BLOCK:  # one block, directions mixed
            rows = np.argsort(n_rel, kind="stable")
            _block(model, -1, n_rel[rows], hi[rows], lo[rows], rows, los, diff, depth, vegetation, deygout)
        else:
            octant = (hi[:, 0] > lo[:, 0]).astype(np.int32) * 2 + (hi[:, 1] > lo[:, 1])
            key = octant * (nb + 1) + n_rel
            order = np.argsort(key, kind="stable")
            bounds = np.searchsorted(key[order], np.arange(5) * (nb + 1))
            for o in range(4):
                for b0 in range(bounds[o], bounds[o + 1], step):
                    rows = order[b0 : min(b0 + step, bounds[o + 1])]
                    _block(
                        model,
                        o,
                        n_rel[rows],
                        hi[rows],
                        lo[rows],
                        rows,
                        los,
                        diff,
                        depth,
                        vegetation,
                        deygout,
                    )
        # FSPL(max(d, 1 m)) = FSPL(1 m) + 20 log10(max(d, 1 m)) (ITU-R P.525)
        fspl = fspl_at_1m + 20.0 * np.log10(np.maximum(dist, _MIN_DISTANCE_M))
        diff_db = np.minimum(diff.astype(float), params.max_diffraction_db)
        gain = -(fspl + diff_db)
        out["los"][sl], out["fspl_db"][sl], out["diffraction_db"][sl] = los, fspl, diff_db
        if vegetation:
            veg = weissberger_loss_db(depth, frequency_hz, cap_db=params.max_vegetation_db)
            gain -= veg
            out["vegetation_db"][sl] = veg
            if "depth_m" in out:
                out["depth_m"][sl] = depth
        if shadowing:
            shadow = params.shadow_sigma_db(los) * _interp(*model.table, g64[:, 0], g64[:, 1])
            gain += shadow
            out["shadow_db"][sl] = shadow
        out["gain_db"][sl] = gain

    starts = range(0, n, window)
    workers = params.workers if params.workers is not None else _DEFAULT_WORKERS
    if workers > 1 and len(starts) > 1:
        with ThreadPoolExecutor(max_workers=min(workers, len(starts))) as pool:
            list(pool.map(work, starts))
    else:
        for start in starts:
            work(start)


def _outputs(n: int, *, vegetation: bool, shadowing: bool, depth: bool = False) -> dict:
    zeros = np.zeros  # terms that are switched off stay 0
    out = {
        "gain_db": np.empty(n),
        "los": np.empty(n, bool),
        "fspl_db": np.empty(n),
        "diffraction_db": np.empty(n),
        "vegetation_db": np.empty(n) if vegetation else zeros(n),
        "shadow_db": np.empty(n) if shadowing else zeros(n),
        "reflection_db": zeros(n),
    }
    if depth:
        out["depth_m"] = np.empty(n)
    return out


def _block(
    model: _Model,
    octant: int,
    n_rel: np.ndarray,
    hi,
    lo,
    rows,
    los,
    diff,
    depth,
    vegetation: bool,
    deygout=False,
):
    """One block of pairs, sorted by ``n_rel`` (relevant buildings, ascending).

    ``octant >= 0``: every pair of the block runs in that mirror octant (``dx, dy >= 0`` after the
    reflection). ``octant < 0``: a small block of mixed directions, tested unmirrored. The building
    slab test runs on sub-blocks, each against its own ``max n_rel`` tallest buildings; only pairs
    whose lower end is below the tallest plant are tested against the plants.
    """
    slab = _slab if octant >= 0 else _slab_any_direction
    octant = max(octant, 0)
    sx, sy = (np.float32(s) for s in _signs(octant))
    p = _Pairs(sx * hi[:, 0], sy * hi[:, 1], hi[:, 2], sx * lo[:, 0], sy * lo[:, 1], lo[:, 2], model.lam)
    m = len(rows)
    pis, bis = [], []
    r1 = 0
    while r1 < m:
        r0 = r1
        r1 = min(r0 + _rows_per_slab(int(n_rel[min(r0 + _SUB_BLOCK, m) - 1])), m)
        k = int(n_rel[r1 - 1])
        if k:
            t_in, t_out, _, mask = slab(p, model.buildings[octant][:k], p.margin, r0, r1)
            np.less(t_in, t_out, out=mask)
            pi, bi = np.divmod(np.flatnonzero(mask), k)  # 1-D nonzero: ~10x faster than 2-D
            pis.append(pi + r0)
            bis.append(bi)
    if pis:
        pi, bi = np.concatenate(pis), np.concatenate(bis)
        if len(pi):
            if deygout:
                bb = model.buildings[octant][bi]
                loss, blocks, point = _building_losses(p, pi, bb, points=True)
                diff[rows] = _deygout(p, pi, bb, loss, point, m, model.lam)
            else:
                loss, blocks = _building_losses(p, pi, model.buildings[octant][bi])
                diff[rows] = np.bincount(pi, weights=loss, minlength=m)
            los[rows[pi[blocks]]] = False
    plants = model.plants[octant]
    if vegetation and len(plants):
        low = np.flatnonzero(lo[:, 2] < plants[0, 4])
        if len(low):
            kp = int(np.count_nonzero(plants[:, 4] > lo[low, 2].min()))
            sub = (
                p
                if len(low) == m
                else _Pairs(
                    *(getattr(p, a)[low] for a in ("ax", "ay", "az", "bx", "by")), lo[low, 2], model.lam
                )
            )
            step = _rows_per_slab(kp)
            for r0 in range(0, len(low), step):
                r1 = min(r0 + step, len(low))
                t_in, t_out, scratch, _ = slab(sub, plants[:kp], None, r0, r1)
                np.subtract(t_out, t_in, out=scratch)
                np.maximum(scratch, 0, out=scratch)
                depth[rows[low[r0:r1]]] = scratch.sum(axis=1) * sub.dist[r0:r1]


def _deygout(p: _Pairs, pi, b, loss, point, m: int, lam: float) -> np.ndarray:
    """Deygout's multiple-edge loss of each pair of a block from its (pair, building) candidates. [dB, m]

    Deygout (1966): the building with the largest loss is the main obstacle; its dominant edge
    ``point`` splits the path into ``a -> P`` and ``P -> b``, and on each sub-path only the
    building with the largest loss (three knife edges referred to that sub-path) is added
    (one level of recursion): ``L = L_main + max_left L + max_right L``. A pair with one candidate
    keeps its single-building loss (the Epstein-Peterson sum of one term).
    """
    f32 = np.float32
    order = np.lexsort((-loss, pi))  # per pair, the largest loss first
    pi_s = pi[order]
    first = np.ones(len(pi_s), bool)
    first[1:] = pi_s[1:] != pi_s[:-1]
    total = np.zeros(m, np.float32)
    main = order[first]
    total[pi[main]] = loss[main]
    others = order[~first]
    others = others[loss[others] > 0]
    if not len(others):
        return total
    main_of = np.full(m, -1)
    main_of[pi[main]] = main
    mp = point[main_of[pi[others]]]
    k = pi[others]
    bz = p.az + p.dz  # the lower end's height
    for a_xyz, b_xyz in (
        ((p.ax[k], p.ay[k], p.az[k]), (mp[:, 0], mp[:, 1], mp[:, 2])),
        ((mp[:, 0], mp[:, 1], mp[:, 2]), (p.bx[k], p.by[k], bz[k])),
    ):
        hi_first = a_xyz[2] >= b_xyz[2]
        ends = [np.where(hi_first, x, y) for x, y in zip(a_xyz, b_xyz, strict=True)]
        ends += [np.where(hi_first, y, x) for x, y in zip(a_xyz, b_xyz, strict=True)]
        sub = _Pairs(*ends[:3], *ends[3:], lam)
        sub_loss, _ = _building_losses(sub, np.arange(len(k)), b[others])
        side = np.zeros(m, np.float32)
        np.maximum.at(side, k, sub_loss.astype(f32))
        total += side
    return total


def _rows_per_slab(n_boxes: int) -> int:
    """Pairs per slab test: ``_SUB_BLOCK``, fewer for many boxes (keeps the scratch arrays ~1 MB)."""
    return max(16, min(_SUB_BLOCK, _SLAB_ELEMENTS // max(n_boxes, 1)))


def evaluate(
    scene: Scene,
    uav: np.ndarray,
    gu: np.ndarray,
    *,
    frequency_hz: float,
    params: ChannelParams,
    shadowing: bool,
    vegetation: bool,
    ground_reflection: bool,
    wall_reflections: bool = False,
    diffraction: str = "epstein",
    depth: bool = False,
    cached: bool = True,
) -> dict:
    """Every term of the world model for checked pairs ``uav, gu [n, 3]`` (float64). [dict of ``[n]``]

    Returns the fields of :class:`~ckmtool.channel.params.ChannelTerms` as a dict, plus ``depth_m``
    (foliage depth) when ``depth``. ``cached=False`` builds a one-off model instead of using the
    per-scene cache (for throw-away scenes). ``diffraction`` is ``"epstein"`` (the sum over
    buildings), ``"deygout"`` (:func:`_deygout`) or ``"utd"`` (an NLoS pair's clear single-edge
    UTD rays, :func:`_utd_edge_power`, where it has any; Deygout's knife edges where not);
    ``wall_reflections`` adds the first-order specular reflections off building walls
    (:func:`_wall_power`) to ``reflection_db``.
    """
    n = len(uav)
    if cached:
        model = _model_for(scene, float(frequency_hz), params, bool(shadowing))
    else:
        model = _Model(scene, frequency_hz, params, shadowing=shadowing)
    out = _outputs(n, vegetation=vegetation, shadowing=shadowing, depth=depth)
    if n:
        deygout = diffraction in ("deygout", "utd")
        _evaluate(
            model,
            uav,
            gu,
            out,
            vegetation=vegetation,
            shadowing=shadowing,
            frequency_hz=frequency_hz,
            deygout=deygout,
        )
    if diffraction == "utd" and n and len(model.buildings[0]):
        # the clear single-edge UTD rays replace the knife edges where a pair has one
        rows = np.flatnonzero(~out["los"])
        power = np.minimum(_utd_edge_power(model, uav, gu, rows), 1.0)  # NLoS: at most free space
        has = power > 0
        rows, new_db = rows[has], -10.0 * np.log10(power[has])
        out["gain_db"][rows] -= new_db - out["diffraction_db"][rows]
        out["diffraction_db"][rows] = new_db
    if ground_reflection and n:
        refl = _reflection_db(model, uav, gu, out["los"], frequency_hz)
        out["reflection_db"] = refl
        out["gain_db"] += refl
    if wall_reflections and n and len(model.buildings[0]):
        # R = 10 log10((P_geo (1 + ground) + P_walls) / P_geo): every reflected ray added in power;
        # only the pairs that have a wall ray change
        wall = _wall_power(model, uav, gu, frequency_hz)
        hit = np.flatnonzero(wall)
        wall = wall[hit]
        geo_db = out["fspl_db"][hit] + out["diffraction_db"][hit] + out["vegetation_db"][hit]
        refl = 10.0 * np.log10(10.0 ** (out["reflection_db"][hit] / 10.0) + wall * 10.0 ** (geo_db / 10.0))
        out["gain_db"][hit] += refl - out["reflection_db"][hit]
        out["reflection_db"][hit] = refl
    return out


def _map_slices(fn, n: int, params: ChannelParams, min_rows: int) -> list:
    """``[fn(slice), ...]`` over contiguous slices of ``range(n)`` in order: one slice per thread
    (``params.workers``; ``None``: one per CPU, up to 8), each of at least ``min_rows`` rows. The
    compiled loops ``fn`` runs release the GIL."""
    workers = params.workers if params.workers is not None else _DEFAULT_WORKERS
    parts = min(workers, max(1, n // min_rows))
    cuts = np.linspace(0, n, parts + 1).astype(int)
    slices = [slice(int(a), int(z)) for a, z in zip(cuts[:-1], cuts[1:], strict=True)]
    if parts > 1:
        with ThreadPoolExecutor(max_workers=parts) as pool:
            return list(pool.map(fn, slices))
    return [fn(sl) for sl in slices]


def _wall_power(model: _Model, uav, gu, frequency_hz: float) -> np.ndarray:
    """Summed power gain of the first-order specular reflections off building walls. [-, n]

    Image method (e.g. Rappaport, *Wireless Communications*, 2nd ed., section 4.6): a wall in the
    plane ``x_a = c`` with outward sign ``s`` reflects a pair iff both ends lie outside it
    (``du = s (u_a - c) > 0``, ``dg = s (g_a - c) > 0``) and the line from the UAV to the user's
    image (``g_a -> 2c - g_a``) crosses the plane inside the wall: at ``t = du / (du + dg)`` the other
    horizontal coordinate lies within the wall and the height within ``[0, h]``. The reflected
    length is ``d_r = |u - g'|`` and the grazing angle ``psi = asin((du + dg) / d_r)``; the ray
    counts when both legs miss every building (geometric test, like the ground ray), with power
    ``|Gamma(psi)|^2 (lambda / (4 pi d_r))^2`` (polarisation-averaged Fresnel coefficient of
    ``ChannelParams.wall_material``, ITU-R P.2040-3). Foliage on the legs is not counted. The loops
    are compiled (:mod:`ckmtool.channel._reflections`).
    """
    from ckmtool.channel import _reflections

    b = np.ascontiguousarray(model.buildings[0], dtype=float)  # unmirrored, tallest first
    uav = np.ascontiguousarray(uav, dtype=float)
    gu = np.ascontiguousarray(gu, dtype=float)
    out = np.zeros(len(uav))
    grid = model.footprint_grid()

    def search(sl):
        pair, spec, d_r, sin_psi = _reflections.candidates(uav[sl], gu[sl], b)
        clear = _reflections.legs_clear(uav[sl], gu[sl], pair, spec, b, *grid)
        return pair + sl.start, d_r, sin_psi, clear

    found = _map_slices(search, len(uav), model.params, 8192)
    pair, d_r, sin_psi, clear = (np.concatenate(x) for x in zip(*found, strict=True))
    if not len(pair):
        return out
    gamma2 = ground_reflection_coefficient(
        np.arcsin(np.clip(sin_psi, 0.0, 1.0)), frequency_hz, model.params.wall_material
    )
    power = np.where(clear, gamma2 * (model.lam / (4.0 * np.pi * np.maximum(d_r, _MIN_DISTANCE_M))) ** 2, 0.0)
    np.add.at(out, pair, power)
    return out


EDGE_MIN_POWER = 1e-8
"""Single-edge rays weaker than this (80 dB below free space) are not traced (``diffraction: utd``). [-]"""


def _utd_edge_power(model: _Model, uav, gu, rows: np.ndarray) -> np.ndarray:
    """Summed power of the clear single-edge UTD rays of the pairs ``rows``, over free space at the
    direct length. [-, len(rows)]

    Every vertical corner and roof edge of every building (:mod:`ckmtool.channel._edges`): the
    diffraction point by Keller's law, the power of
    :func:`~ckmtool.channel.formulas.wedge_diffraction_power` (walls of ``ChannelParams.wall_material``),
    both legs free of buildings. The rays are added in power, as :func:`_wall_power`'s are.
    """
    from ckmtool.channel import _edges

    b = np.ascontiguousarray(model.buildings[0], dtype=float)  # unmirrored, tallest first
    uav = np.ascontiguousarray(uav, dtype=float)
    gu = np.ascontiguousarray(gu, dtype=float)
    grid = model.footprint_grid()
    k, eta = 2.0 * np.pi / model.lam, complex(model.wall_eta)

    def search(sl):
        return _edges.edge_power(uav, gu, rows[sl], b, *grid, k, eta, EDGE_MIN_POWER)

    return np.concatenate(_map_slices(search, len(rows), model.params, 256))


def _reflection_db(model: _Model, uav, gu, los, frequency_hz):
    """Ground-reflected ray on LoS links whose two legs are free of buildings. [dB, n]

    Image method over flat ground z = 0: the specular point lies at the horizontal fraction
    ``z_u / (z_u + z_g)`` from the UAV; reflected length ``d_r = sqrt(d_h^2 + (z_u + z_g)^2)``;
    grazing angle ``psi = atan((z_u + z_g) / d_h)``. Incoherent power sum with the direct ray:
    ``R = 10 log10(1 + |Gamma(psi)|^2 (d / d_r)^2)``. The search and the legs' blocking test are
    compiled (:func:`ckmtool.channel._reflections.ground_rays`).
    """
    from ckmtool.channel import _reflections

    out = np.zeros(len(uav))
    b = np.ascontiguousarray(model.buildings[0], dtype=float)
    uav, gu = np.ascontiguousarray(uav, dtype=float), np.ascontiguousarray(gu, dtype=float)
    pair, psi, ratio = _reflections.ground_rays(
        uav, gu, np.ascontiguousarray(los), b, _MIN_DISTANCE_M, *model.footprint_grid()
    )
    gamma2 = ground_reflection_coefficient(psi, frequency_hz, model.params.ground_material)
    out[pair] = 10.0 * np.log10(1.0 + gamma2 * ratio**2)
    return out
