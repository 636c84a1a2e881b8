"""Compiled part of :mod:`ckmtool.ckm.rays`: the footprint vertices near each link.

A link's candidates are the vertices (and the sides that start at them) of the buildings listed in
the footprints' grid cells within ``band`` of its horizontal segment
(:func:`ckmtool.footprint_index.near_buildings`). Never imports the world model.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ckmtool.footprint_index import near_buildings


@njit(cache=True, nogil=True)
def near_vertices(ax, ay, bx, by, band, tops, grid, start, items, first):
    """``(rows, vertices)``: every (link, vertex) pair of the buildings within ``band[i]`` of link
    ``i``'s segment, links in order, buildings ascending, vertices in footprint order."""
    n, nb = len(ax), len(tops)
    stamp = np.full(nb, -1, np.int64)
    found = np.empty(nb, np.int64)
    counts = np.zeros(n, np.int64)
    for i in range(n):
        m = near_buildings(
            ax[i], ay[i], bx[i], by[i], band[i], -np.inf, tops, grid, start, items, stamp, i, found
        )
        c = 0
        for j in range(m):
            c += first[found[j] + 1] - first[found[j]]
        counts[i] = c
    rows = np.empty(counts.sum(), np.int64)
    verts = np.empty(counts.sum(), np.int64)
    stamp[:] = -1
    p = 0
    for i in range(n):
        m = near_buildings(
            ax[i], ay[i], bx[i], by[i], band[i], -np.inf, tops, grid, start, items, stamp, i, found
        )
        for j in range(m):
            for v in range(first[found[j]], first[found[j] + 1]):
                rows[p] = i
                verts[p] = v
                p += 1
    return rows, verts
