"""City features of UAV-ground-user links, computed from the scene's boxes alone.

The link inputs of the ``field`` CKM (:mod:`ckmtool.ckm.field`). They are pure geometry of the
straight segment between the two terminals and the scene's building and plant boxes, plus the
textbook single knife-edge loss ``J(v)``. **Boundary:** this module never imports the world model
(``ckmtool.channel``: its loss formulas, its shadowing field, its composite gain), so that a map
built on these features makes sense whatever labelled the data (a ray tracer, measurements, the
embedded world model); ``tests/test_ckm_field.py`` guards that.

For a link, let ``a`` be the lower and ``b`` the higher terminal, ``d = |b - a|`` and
``t in [0, 1]`` the parameter of the segment ``a + t (b - a)``. Every building is a box
``[x0, x1] x [y0, y1] x [0, top]``, every plant a foliage box of the same form.

=====================  =========================================================================  =====
feature                definition                                                                 unit
=====================  =========================================================================  =====
``los``                1 when the segment crosses no building box, else 0                         1
``n_crossed``          number of building boxes the segment crosses (positive length inside)      1
``inside_m``           summed segment length inside building boxes                                m
``roof_clearance_m``   ``top - z`` of the dominant obstacle at its roof edge (> 0: obstructed)    m
``foliage_m``          summed segment length inside plant boxes                                   m
``v_roof``             Fresnel-Kirchhoff ``v`` of the dominant obstacle's roof edge               1
``j_roof_db``          ``J(v_roof)``                                                              dB
``v_side_near``        ``v`` of the dominant obstacle's less obstructing vertical side            1
``j_side_near_db``     ``J(v_side_near)``                                                         dB
``v_side_far``         ``v`` of its other vertical side                                           1
``j_side_far_db``      ``J(v_side_far)``                                                          dB
=====================  =========================================================================  =====

Knife edges (ITU-R P.526-15 section 4.1): an edge at parameter ``t`` with clearance ``h`` (signed,
> 0 when the straight segment runs on the shadow side of it) has
``v = h sqrt(2 d / (lambda d1 d2))`` with ``d1 = t d``, ``d2 = (1 - t) d``, i.e.
``v = h sqrt(2 / (lambda d t (1 - t)))``. Per building:

- **roof edge** -- if the segment's horizontal projection crosses the footprint, at its entry or
  exit (the one with the larger ``v``), ``h = top - z(t)`` measured vertically; otherwise at the
  footprint corner nearest to the segment on its clear side;
- **side edges** -- the footprint corners between the two terminals (``0 <= s <= d_h`` along the
  horizontal path) in path coordinates ``(s, u)``; a path round the ``+u`` side must clear the
  whole footprint, i.e. every such corner, so ``v_+ = max_c u_c c(t_c)`` and
  ``v_- = max_c (-u_c) c(t_c)`` with ``t_c = s_c / d_h`` (the horizontal offset ``u`` as the
  clearance; going over the roof is the roof edge's path). A crossed footprint with no corner
  between the terminals cannot be passed sideways (``v = V_MAX``).

A building obstructs the link by ``o = min(v_roof, v_+, v_-)`` (the easiest way round it); the
**dominant obstacle** is the building with the largest ``o``. When even that is below ``V_MIN``
(everything is far clear), the dominant-obstacle features take their "clear" values (``v = V_MIN``,
``J = 0``, ``roof_clearance_m = -CLEARANCE_CLIP_M``). ``v`` is clipped to ``[V_MIN, V_MAX]`` and the
clearance to ``+-CLEARANCE_CLIP_M`` (network conditioning); ``J`` is computed from the clipped ``v``.

**Polygons.** A building of a polygon scene is a prism of its footprint (any orientation,
concave allowed). The definitions above hold with the box's four corners replaced by the
footprint's vertices: the segment's inside intervals come from its line's crossings with the
footprint's edges (half-open rule: a line through a vertex crosses once), the roof edge is taken at
the first entry or the last exit within the segment, the side edges at the vertices between the
terminals. For an axis-aligned rectangle these are the box formulas (to float32 rounding). The
polygon columns are one compiled loop per row over the footprints' grid
(:mod:`ckmtool.ckm._city_polygons`, :mod:`ckmtool.footprint_index`).

Only buildings taller than the lower terminal minus ``-V_MIN sqrt(lambda d / 8)`` can reach
``v > V_MIN`` (``t (1 - t) <= 1/4``) or be crossed, so the others are skipped: the features do not
depend on which rows share a call. Vectorised over rows x boxes in float32, in blocks of rows
sorted by the number of relevant (tallest) buildings; no Python loop per row.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ckmtool.errors import UserError

FEATURES = (
    "los",
    "n_crossed",
    "inside_m",
    "roof_clearance_m",
    "foliage_m",
    "v_roof",
    "j_roof_db",
    "v_side_near",
    "j_side_near_db",
    "v_side_far",
    "j_side_far_db",
)
"""Column names of :func:`city_features`, in order."""
KNIFE_EDGE_V_MIN = -0.78
"""Below this ``v`` the knife-edge loss is zero (ITU-R P.526-15 eq. 31)."""
V_MIN = -3.0
"""Lower clip of the ``v`` features: an edge this far clear has ``J = 0`` with a wide margin."""
V_MAX = 30.0
"""Upper clip of the ``v`` features (``J(30) = 42.4 dB``)."""
CLEARANCE_CLIP_M = 100.0
"""Clip of ``roof_clearance_m``, and its value when no obstacle is near. [m]"""

_TINY = np.float32(1e-6)  # floor of |dx|, |dy|, dz in the slab tests [m]
_MIN_T1T = np.float32(1e-6)  # floor of t (1 - t): an edge at a terminal gets a large, finite v
_BLOCK_ELEMENTS = 1 << 15  # (rows x buildings) per block: the temporaries stay in cache
_MIN_BLOCK_ROWS = 64


def knife_edge_j_db(v):
    """Single knife-edge diffraction loss ``J(v)``. [dB]

    The map's own copy of the textbook formula (it must not depend on the world model, which has
    the same formula in ``ckmtool.channel.formulas``):

    .. math::

        J(v) = 6.9 + 20\\log_{10}\\left(\\sqrt{(v-0.1)^2+1}+v-0.1\\right) \\quad (v > -0.78),
        \\qquad J(v) = 0 \\text{ otherwise}.

    Reference points: ``J(0) = 6.03 dB``, ``J(1) = 13.93 dB``, ``J(2.4) = 20.54 dB``.

    Parameters
    ----------
    v : array_like
        Fresnel-Kirchhoff diffraction parameter. [1]

    Returns
    -------
    ndarray
        Loss ``>= 0``, same shape and float type as ``v`` (float64 for non-float input). [dB]

    References
    ----------
    .. [1] ITU-R P.526-15 (2019), *Propagation by diffraction*, section 4.1, eq. (31).
    """
    v = np.asarray(v)
    if v.dtype.kind != "f":
        v = v.astype(np.float64)
    a = np.maximum(v, v.dtype.type(KNIFE_EDGE_V_MIN)) - v.dtype.type(0.1)
    j = v.dtype.type(6.9) + v.dtype.type(20.0) * np.log10(np.sqrt(a * a + 1) + a)
    return np.where(v > KNIFE_EDGE_V_MIN, j, v.dtype.type(0))


@dataclass(frozen=True, eq=False)
class CityGeometry:
    """A scene's buildings and plants prepared for :func:`city_features` (float32, tallest first).

    Build it once per scene with :meth:`from_scene`; it holds no reference to the scene.
    """

    buildings: np.ndarray
    """``[B, 5]`` float32 ``(x0, y0, x1, y1, top)``, sorted by ``top``, tallest first: the boxes
    of a box scene, the footprints' bounding boxes otherwise. [m]"""
    plants: np.ndarray
    """``[P, 5]`` float32, same layout. [m]"""
    vertices: np.ndarray | None = None
    """``[V, 2]`` float32 footprint vertices of a polygon scene (None for a box scene), building
    ``j``'s at ``vertices[offsets[j]:offsets[j + 1]]``, counter-clockwise. [m]"""
    offsets: np.ndarray | None = None
    """``[B + 1]`` int64 (with :attr:`vertices`)."""
    index: tuple | None = None
    """The footprints' grid (:func:`ckmtool.footprint_index.polygon_grid`; with :attr:`vertices`)."""

    @classmethod
    def from_scene(cls, scene) -> CityGeometry:
        """Sorted float32 copies of the scene's buildings (boxes, or bounding boxes and footprints)
        and plants."""

        def prepared(boxes):
            boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
            order = np.argsort(-boxes[:, 4], kind="stable")
            return np.ascontiguousarray(boxes[order], dtype=np.float32), order

        plants, _ = prepared(scene.plants)
        if scene.is_boxes:
            return cls(prepared(scene.buildings)[0], plants)
        extents, order = prepared(scene.extents)
        polys = [np.asarray(scene.footprints[j], dtype=np.float32) for j in order]
        vertices = np.concatenate(polys) if polys else np.zeros((0, 2), np.float32)
        offsets = np.concatenate([[0], np.cumsum([len(p) for p in polys])]).astype(np.int64)
        from ckmtool.footprint_index import polygon_grid

        index = polygon_grid(extents[:, :4].astype(float))
        return cls(extents, plants, np.ascontiguousarray(vertices), offsets, index)


def _inv(x):
    """``1 / x`` with ``|x|`` floored at ``_TINY`` (sign kept): the slab tests stay finite."""
    return np.float32(1) / np.where(np.abs(x) < _TINY, np.where(x < 0, -_TINY, _TINY), x)


class _Links:
    """Per-row geometry ``[n]`` (float32) from the lower terminal ``a`` to the higher ``b``."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray, lam: float):
        f32 = np.float32
        delta = hi - lo
        dh = np.hypot(delta[:, 0], delta[:, 1])
        d = np.maximum(np.sqrt(dh * dh + delta[:, 2] ** 2), 1e-3)
        safe = dh > 1e-4
        self.ax, self.ay, self.az = (np.ascontiguousarray(lo[:, i], dtype=f32) for i in range(3))
        self.d, self.dh, self.dz = d.astype(f32), dh.astype(f32), delta[:, 2].astype(f32)
        self.ix, self.iy = _inv(delta[:, 0].astype(f32)), _inv(delta[:, 1].astype(f32))
        self.iz = f32(1) / np.maximum(self.dz, _TINY)  # dz >= 0: a is the lower end
        self.ex = np.where(safe, delta[:, 0] / np.where(safe, dh, 1.0), 1.0).astype(f32)
        self.ey = np.where(safe, delta[:, 1] / np.where(safe, dh, 1.0), 0.0).astype(f32)
        self.inv_dh = f32(1) / np.maximum(self.dh, f32(1e-4))
        self.q = f32(2.0 / lam) / self.d  # v = h sqrt(q / (t (1 - t)))
        # beyond this horizontal distance from the segment a box has v < V_MIN (t (1 - t) <= 1/4)
        self.margin = (f32(-V_MIN * 1.01) * np.sqrt(f32(lam / 8.0) * self.d) + f32(0.01)).astype(f32)

    def take(self, index) -> _Links:
        """The rows ``index`` (a slice or an index array)."""
        out = object.__new__(_Links)
        for name, value in vars(self).items():
            setattr(out, name, value[index])
        return out


def _crossing(p: _Links, x0, y0, x1, y1, grow=None):
    """``(t_in, t_out)`` of the horizontal projection inside each footprint (grown by ``grow``), in [0, 1].

    ``p``'s arrays and the box edges broadcast against each other; the footprint is met iff
    ``t_in <= t_out``.
    """
    ax, ay, ix, iy = p.ax, p.ay, p.ix, p.iy
    if grow is None:
        tx0, tx1 = (x0 - ax) * ix, (x1 - ax) * ix
        ty0, ty1 = (y0 - ay) * iy, (y1 - ay) * iy
    else:
        tx0, tx1 = (x0 - (ax + grow)) * ix, (x1 - (ax - grow)) * ix
        ty0, ty1 = (y0 - (ay + grow)) * iy, (y1 - (ay - grow)) * iy
    t_in = np.maximum(np.maximum(np.minimum(tx0, tx1), np.minimum(ty0, ty1)), np.float32(0))
    t_out = np.minimum(np.minimum(np.maximum(tx0, tx1), np.maximum(ty0, ty1)), np.float32(1))
    return t_in, t_out


def _c(p: _Links, t):
    """``sqrt(2 / (lambda d t (1 - t)))``: ``v`` per metre of clearance at parameter ``t``. [1/m]"""
    return np.sqrt(p.q / np.maximum(t * (np.float32(1) - t), _MIN_T1T))


def _candidates(links: _Links, lo: np.ndarray, hi: np.ndarray, boxes: np.ndarray, counts: np.ndarray):
    """``(row, box)`` index pairs whose footprint, grown by the row's margin, the horizontal segment meets.

    Any other pair is neither crossed nor within ``v > V_MIN`` (module docstring). Row ``i`` is
    tested against the ``counts[i]`` first (tallest) boxes: first their bounding boxes, in blocks
    of rows sorted by ``counts``, then the exact slab test on the few pairs left.
    """
    g = links.margin
    x_lo, x_hi = np.minimum(lo[:, 0], hi[:, 0]) - g, np.maximum(lo[:, 0], hi[:, 0]) + g
    y_lo, y_hi = np.minimum(lo[:, 1], hi[:, 1]) - g, np.maximum(lo[:, 1], hi[:, 1]) + g
    order = np.argsort(-counts, kind="stable")
    rows, cols = [], []
    for sl, k in _blocks(counts[order]):
        if k == 0:
            break
        r = order[sl]
        near = (boxes[None, :k, 0] < x_hi[r, None]) & (boxes[None, :k, 2] > x_lo[r, None])
        near &= (boxes[None, :k, 1] < y_hi[r, None]) & (boxes[None, :k, 3] > y_lo[r, None])
        i, j = np.divmod(np.flatnonzero(near), k)
        rows.append(r[i])
        cols.append(j)
    if not rows:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    pi, bi = np.concatenate(rows), np.concatenate(cols)
    p = object.__new__(_Links)  # only what the slab test needs
    p.ax, p.ay, p.ix, p.iy = links.ax[pi], links.ay[pi], links.ix[pi], links.iy[pi]
    t_in, t_out = _crossing(p, *(boxes[bi, i] for i in range(4)), grow=links.margin[pi])
    keep = t_in <= t_out
    return pi[keep], bi[keep]


def _buildings(links: _Links, pi: np.ndarray, bi: np.ndarray, boxes: np.ndarray, out: np.ndarray) -> None:
    """Building columns of :data:`FEATURES` for the candidate pairs ``(pi, bi)`` into ``out [n, 11]``."""
    f32 = np.float32
    n = len(out)
    out[:, 0] = 1.0
    out[:, 3] = -CLEARANCE_CLIP_M
    out[:, [5, 7, 9]] = V_MIN
    if len(pi) == 0:
        return
    p = links.take(pi)
    x0, y0, x1, y1, top = (boxes[bi, i] for i in range(5))

    t_in, t_out = _crossing(p, x0, y0, x1, y1)
    crossing = t_in <= t_out
    # inside the box in 3-D: also below the roof, z(t) = a_z + t dz <= top  <=>  t <= (top - a_z) / dz
    t3 = np.minimum(t_out, (top - p.az) * p.iz)
    inside = np.maximum(t3 - t_in, f32(0))
    n_crossed = np.bincount(pi, weights=inside > 0, minlength=n)
    out[:, 0] = n_crossed == 0
    out[:, 1] = n_crossed
    out[:, 2] = np.bincount(pi, weights=inside * p.d, minlength=n)

    # roof edge where the footprint is crossed: entry or exit, whichever is more obstructing
    h_in = top - (p.az + t_in * p.dz)
    h_out = top - (p.az + t_out * p.dz)
    v_in, v_out = h_in * _c(p, t_in), h_out * _c(p, t_out)
    entry = v_in >= v_out
    v_roof = np.where(entry, v_in, v_out)
    h_roof = np.where(entry, h_in, h_out)

    # side edges: corners between the terminals, in path coordinates (s along, u across)
    neg = f32(-np.inf)
    v_plus = np.full(len(pi), neg, f32)
    v_minus = np.full(len(pi), neg, f32)
    t_plus = np.zeros(len(pi), f32)  # parameter of the corner that sets v_plus / v_minus
    t_minus = np.zeros(len(pi), f32)
    for rx in (x0 - p.ax, x1 - p.ax):
        sx, ux = rx * p.ex, -rx * p.ey
        for ry in (y0 - p.ay, y1 - p.ay):
            t = (sx + ry * p.ey) * p.inv_dh
            ok = (t >= 0) & (t <= 1)  # between the terminals
            uc = (ux + ry * p.ex) * _c(p, t)
            better = ok & (uc > v_plus)
            v_plus = np.where(better, uc, v_plus)
            t_plus = np.where(better, t, t_plus)
            better = ok & (-uc > v_minus)
            v_minus = np.where(better, -uc, v_minus)
            t_minus = np.where(better, t, t_minus)
    has_corner = v_plus > neg
    v_near = np.minimum(v_plus, v_minus)
    v_far = np.maximum(v_plus, v_minus)
    # beside the footprint: the roof edge at the corner nearest to the segment (clear side)
    t_near = np.where(v_minus <= v_plus, t_minus, t_plus)
    h_side = top - (p.az + t_near * p.dz)
    v_roof = np.where(crossing, v_roof, h_side * _c(p, t_near))
    h_roof = np.where(crossing, h_roof, h_side)
    # a crossed footprint with no corner between the terminals cannot be passed sideways
    blocked = np.where(crossing, f32(V_MAX), neg)
    v_near = np.where(has_corner, v_near, blocked)
    v_far = np.where(has_corner, v_far, blocked)
    obstruction = np.where(crossing | has_corner, np.minimum(v_roof, v_near), neg)

    # dominant obstacle of each row: the last of its candidates sorted by obstruction
    last = strongest_per_row(pi, obstruction)
    last = last[obstruction[last] >= V_MIN]
    rows = pi[last]
    out[rows, 3] = np.clip(h_roof[last], -CLEARANCE_CLIP_M, CLEARANCE_CLIP_M)
    for column, v in ((5, v_roof), (7, v_near), (9, v_far)):
        v = np.clip(v[last], f32(V_MIN), f32(V_MAX))
        out[rows, column] = v
        out[rows, column + 1] = knife_edge_j_db(v)


def _polygon_columns(links: _Links, hi: np.ndarray, geometry: CityGeometry, out: np.ndarray) -> None:
    """Building columns of a polygon scene (module docstring, "Polygons"): the compiled loop
    :func:`ckmtool.ckm._city_polygons.polygon_columns`, then the J columns from the ``v`` columns."""
    from ckmtool.ckm._city_polygons import polygon_columns

    f32 = np.float32
    p = links
    polygon_columns(
        p.ax, p.ay, p.az, p.dz, p.dh, p.d, p.ex, p.ey, p.inv_dh, p.q, p.iz, p.ix, p.iy, p.margin,
        np.ascontiguousarray(hi[:, 0], dtype=f32), np.ascontiguousarray(hi[:, 1], dtype=f32),
        geometry.vertices, geometry.offsets, geometry.buildings, *geometry.index,
        f32(V_MIN), f32(V_MAX), f32(CLEARANCE_CLIP_M), out,
    )  # fmt: skip
    for column in (5, 7, 9):
        out[:, column + 1] = knife_edge_j_db(out[:, column])


def _foliage_m(p: _Links, boxes: np.ndarray) -> np.ndarray:
    """Summed segment length inside the plant boxes ``[k, 5]``. [m, n]"""
    col = lambda v: v[:, None]  # noqa: E731
    g = _Links.take(p, slice(None))
    for name in ("ax", "ay", "az", "ix", "iy", "iz"):
        setattr(g, name, col(getattr(p, name)))
    t_in, t_out = _crossing(g, *(boxes[None, :, i] for i in range(4)))
    t3 = np.minimum(t_out, (boxes[None, :, 4] - g.az) * g.iz)
    return np.maximum(t3 - t_in, np.float32(0)).sum(axis=1) * p.d


def lower_higher(a_m: np.ndarray, b_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two ends of each segment ``a -> b`` ``[n, 3]`` ordered by height: ``(lower, higher)``
    (``a`` is the lower one on a tie)."""
    up = (b_m[:, 2] >= a_m[:, 2])[:, None]
    return np.where(up, a_m, b_m), np.where(up, b_m, a_m)


def strongest_per_row(rows: np.ndarray, value: np.ndarray) -> np.ndarray:
    """Index (into ``rows``) of the largest ``value`` of each distinct row (the last on a tie), rows
    ascending."""
    order = np.lexsort((value, rows))
    return order[np.r_[rows[order][1:] != rows[order][:-1], True]]


def _blocks(counts: np.ndarray):
    """``(slice, k)`` blocks of rows whose box ``counts`` are sorted descending: ~``_BLOCK_ELEMENTS`` each."""
    start, n = 0, len(counts)
    while start < n:
        k = int(counts[start])
        step = max(_MIN_BLOCK_ROWS, _BLOCK_ELEMENTS // max(k, 1))
        stop = min(start + step, n)
        yield slice(start, stop), k
        start = stop


def city_features(geometry: CityGeometry, uav_m, gu_m, *, wavelength_m: float) -> np.ndarray:
    """City features of every link (module docstring). [n, 11] float32

    Parameters
    ----------
    geometry : CityGeometry
        The scene's boxes (:meth:`CityGeometry.from_scene`).
    uav_m, gu_m : array_like [n, 3]
        UAV and ground-user positions (the GU as the map is told it). [m]
    wavelength_m : float
        Carrier wavelength ``c / f`` (sets the Fresnel scale of ``v``). [m]

    Returns
    -------
    ndarray [n, 11] float32
        Columns :data:`FEATURES`.
    """
    uav = np.asarray(uav_m, dtype=np.float64).reshape(-1, 3)
    gu = np.asarray(gu_m, dtype=np.float64).reshape(-1, 3)
    if len(uav) != len(gu):
        raise UserError(f"city_features needs as many UAV as GU positions, got {len(uav)} and {len(gu)}")
    if not wavelength_m > 0:
        raise UserError(f"wavelength_m must be > 0, got {wavelength_m}")
    n = len(uav)
    out = np.zeros((n, len(FEATURES)), dtype=np.float32)
    if n == 0:
        return out
    lo, hi = lower_higher(gu, uav)
    links = _Links(lo, hi, wavelength_m)

    b = geometry.buildings
    if geometry.vertices is None:
        # only buildings taller than z_low - margin can be crossed or reach v > V_MIN (module docstring)
        counts = len(b) - np.searchsorted(b[::-1, 4], links.az - links.margin, side="right")
        pi, bi = _candidates(links, lo, hi, b, counts)
        _buildings(links, pi, bi, b, out)
    else:
        _polygon_columns(links, hi, geometry, out)

    plants = geometry.plants
    if len(plants):
        low = np.flatnonzero(lo[:, 2] < plants[0, 4])
        if len(low):
            pc = np.count_nonzero(plants[None, :, 4] > lo[low, 2:3], axis=1)
            porder = low[np.argsort(-pc, kind="stable")]
            plinks = links.take(porder)
            pc_sorted = np.sort(pc)[::-1]
            depth = np.empty(len(porder), dtype=np.float32)
            for sl, k in _blocks(pc_sorted):
                depth[sl] = _foliage_m(plinks.take(sl), plants[:k]) if k else 0.0
            out[porder, 4] = depth
    return out


def segments_clear(geometry: CityGeometry, p_m, q_m) -> np.ndarray:
    """Whether each segment ``p -> q`` misses every building: the ``los`` column of
    :func:`city_features` alone (a box scene skips the edge geometry). [bool, n]"""
    p = np.asarray(p_m, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(q_m, dtype=np.float64).reshape(-1, 3)
    if geometry.vertices is not None or len(p) == 0:
        return city_features(geometry, p, q, wavelength_m=1.0)[:, 0] > 0.5
    lo, hi = lower_higher(p, q)
    links = _Links(lo, hi, 1e-12)  # a vanishing Fresnel margin: only what the segment touches
    b = geometry.buildings
    counts = len(b) - np.searchsorted(b[::-1, 4], links.az - links.margin, side="right")
    pi, bi = _candidates(links, lo, hi, b, counts)
    clear = np.ones(len(p), dtype=bool)
    if len(pi):
        sub = links.take(pi)
        t_in, t_out = _crossing(sub, *(b[bi, i] for i in range(4)))
        t3 = np.minimum(t_out, (b[bi, 4] - sub.az) * sub.iz)
        clear[pi[t3 - t_in > 0]] = False
    return clear
