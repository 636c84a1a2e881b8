"""Building footprints: simple polygons in the ground plane, checked and queried with Shapely.

A footprint is an ``[k, 2]`` float64 array of ``k >= 3`` distinct vertices ``(x, y)`` in metres,
counter-clockwise, the ring closed implicitly (the first vertex is not repeated). It is *simple*:
no edge crosses or touches another except its two neighbours at their shared vertices, so it has
one interior and no holes; concave shapes are allowed. An axis-aligned box
``(x_min, y_min, x_max, y_max)`` is the special case of four vertices
``(x_min, y_min), (x_max, y_min), (x_max, y_max), (x_min, y_max)``.

The checks and the queries use Shapely (GEOS) rather than hand-written geometry: validity
(``is_valid`` and its reason), orientation, the pairwise overlap test over an STR tree and the
point-in-polygon test.
"""

from __future__ import annotations

import numpy as np

from ckmtool.errors import UserError

MIN_CORNER_RAD = 1e-4
"""Footprint corners sharper than this (a needle-thin spike, whose two walls are one) are refused:
a wedge of zero angle has no defined diffraction or wall normal. [rad]"""
OVERLAP_TOLERANCE_M2 = 1e-6
"""Two footprints *overlap* when they share more than this area; footprints that only touch
(a shared wall, a shared corner) do not. [m^2]"""


def box_polygon(box) -> np.ndarray:
    """The footprint ``[4, 2]`` of a box row ``(x_min, y_min, x_max, y_max, ...)`` (counter-clockwise)."""
    x0, y0, x1, y1 = (float(v) for v in box[:4])
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def is_axis_box(polygon: np.ndarray) -> bool:
    """Whether a (checked) footprint is an axis-aligned rectangle: four vertices, edges parallel to x/y."""
    if len(polygon) != 4:
        return False
    nxt = np.roll(polygon, -1, axis=0)
    return bool(np.all((polygon[:, 0] == nxt[:, 0]) | (polygon[:, 1] == nxt[:, 1])))


def as_polygon(points, *, where: str, size_m=None) -> np.ndarray:
    """Checked footprint (module docstring) from ``points`` ``[k, 2]``; one :class:`UserError` otherwise.

    A repeated closing vertex and repeated consecutive vertices are dropped, the ring is turned
    counter-clockwise. Refused: fewer than three distinct vertices, values that are not finite
    numbers, a ring that crosses or touches itself, zero area, a spike (a corner sharper than
    :data:`MIN_CORNER_RAD`), and (with ``size_m``) a vertex outside ``[0, Lx] x [0, Ly]``.
    """
    import shapely

    try:
        p = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        raise UserError(f"{where}: footprint must be a list of [x, y] points in metres") from None
    if p.ndim != 2 or p.shape[1] != 2:
        raise UserError(f"{where}: footprint must be a list of [x, y] points, got shape {p.shape}")
    if not np.isfinite(p).all():
        raise UserError(f"{where}: footprint contains NaN or infinite values")
    if len(p) > 1 and np.array_equal(p[0], p[-1]):
        p = p[:-1]
    if len(p):
        keep = np.r_[True, np.any(p[1:] != p[:-1], axis=1)]
        p = p[keep]
    if len(p) < 3:
        raise UserError(f"{where}: footprint needs at least 3 distinct vertices, got {len(p)}")
    poly = shapely.Polygon(p)
    if not poly.is_valid:
        reason = shapely.is_valid_reason(poly)
        raise UserError(f"{where}: footprint is not a simple polygon ({reason})")
    if not poly.area > 0:
        raise UserError(f"{where}: footprint has no area")
    if not bool(shapely.is_ccw(poly.exterior)):
        p = p[::-1].copy()
    e_in, e_out = p - np.roll(p, 1, axis=0), np.roll(p, -1, axis=0) - p
    turn = np.arctan2(e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0], (e_in * e_out).sum(axis=1))
    sharp = np.flatnonzero(turn > np.pi - MIN_CORNER_RAD)
    if len(sharp):
        k = int(sharp[0])
        raise UserError(
            f"{where}: footprint has a spike at vertex {k} {p[k].tolist()} (its corner is sharper than "
            f"{MIN_CORNER_RAD:g} rad)"
        )
    if size_m is not None:
        lx, ly = float(size_m[0]), float(size_m[1])
        if p[:, 0].min() < 0 or p[:, 1].min() < 0 or p[:, 0].max() > lx or p[:, 1].max() > ly:
            raise UserError(f"{where}: footprint lies outside the scene [0, {lx:g}] x [0, {ly:g}] m")
    return p


def shapes(polygons):
    """Shapely polygons of footprints (a list of ``[k, 2]`` arrays)."""
    import shapely

    out = np.empty(len(polygons), dtype=object)
    out[:] = [shapely.Polygon(np.asarray(p)) for p in polygons]
    return out


def first_overlap(a, b=None) -> tuple[int, int] | None:
    """The first pair ``(i, j)`` of footprints that overlap (:data:`OVERLAP_TOLERANCE_M2`), or None.

    ``a`` and ``b`` are lists of footprints; without ``b``, pairs ``i < j`` within ``a``. The
    candidates come from an STR tree over the bounding boxes, so the cost grows as ``n log n``.
    """
    import shapely

    sa = shapes(a)
    sb = sa if b is None else shapes(b)
    if len(sa) == 0 or len(sb) == 0:
        return None
    tree = shapely.STRtree(sb)
    i, j = tree.query(sa, predicate="intersects")
    if b is None:
        keep = i < j
        i, j = i[keep], j[keep]
    if len(i) == 0:
        return None
    shared = shapely.area(shapely.intersection(sa[i], sb[j]))
    hit = np.flatnonzero(shared > OVERLAP_TOLERANCE_M2)
    if len(hit) == 0:
        return None
    order = np.lexsort((j[hit], i[hit]))
    k = hit[order[0]]
    return int(i[k]), int(j[k])


def inside_any(polygons, tops_m: np.ndarray, points_m: np.ndarray, tree=None) -> np.ndarray:
    """Whether each point ``[n, 3]`` lies inside or on the boundary of a prism (footprint x
    ``[0, top]``). [bool, n]

    ``tree`` is the footprints' :func:`footprint_tree` when the caller keeps one (a scene asked many
    times); otherwise it is built here."""
    import shapely

    p = np.asarray(points_m, dtype=float).reshape(-1, 3)
    out = np.zeros(len(p), dtype=bool)
    if len(polygons) == 0 or len(p) == 0:
        return out
    tree = footprint_tree(polygons) if tree is None else tree
    pi, bi = tree.query(shapely.points(p[:, :2]), predicate="intersects")
    below = p[pi, 2] <= np.asarray(tops_m, dtype=float)[bi]
    out[pi[below]] = True
    return out


def footprint_tree(polygons):
    """A shapely STR tree over the footprints' polygons (the index of :func:`inside_any`)."""
    import shapely

    return shapely.STRtree(shapes(polygons))
