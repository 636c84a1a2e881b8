r"""Channel bounds of the UAV mission: candidate UAV grid, true-channel gains, and a completion-time lower bound.

They know the TRUE channel (:func:`ckmtool.channel.world_gain_db` at the true user positions) and
the env's discrete kinematics (:mod:`ckmtool.kinematics`).

* :func:`candidate_grid` -- a grid of UAV positions in the allowed volume;
* :func:`lower_bound_s` / :func:`lower_bound` -- a per-layout bound on the completion time that no
  policy can beat (see :func:`lower_bound` for the argument and where it is loose);
* :func:`tour_bound_s` / :func:`tour_bound` -- the same made tour-aware: one flight passes through
  every user's coverage region (Held-Karp over the regions), never weaker than :func:`lower_bound`.
"""

from __future__ import annotations

import itertools
import math
import weakref
from dataclasses import dataclass

import numpy as np

from ckmtool.errors import UserError
from ckmtool.kinematics import min_slots
from ckmtool.units import dbm_to_watt

__all__ = [
    "LowerBound",
    "TourBound",
    "candidate_grid",
    "grid_received_dbm",
    "lower_bound",
    "lower_bound_s",
    "tour_bound",
    "tour_bound_s",
]


def candidate_grid(
    config, spacing_m: float, *, n_altitudes: int | None = None, altitude_step_m: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Grid of UAV positions in the allowed volume, and its cell size.

    Give exactly one of ``n_altitudes`` and ``altitude_step_m``.

    Parameters
    ----------
    config : MissionConfig
        The mission (allowed volume ``config.low_m .. config.high_m``).
    spacing_m : float
        Horizontal spacing (rounded so that the grid spans the area exactly). [m]
    n_altitudes : int, optional
        Number of altitude levels (at least 2 are used), evenly from H_min to H_max. [-]
    altitude_step_m : float, optional
        Vertical spacing (rounded so that the grid spans the altitudes exactly). [m]

    Returns
    -------
    points : ndarray [P, 3]
        Grid nodes (x, y, z). [m]
    cell : ndarray [3]
        Node spacing per axis. [m]
    """
    if (n_altitudes is None) == (altitude_step_m is None):
        raise UserError("candidate_grid needs exactly one of n_altitudes and altitude_step_m")
    lo, hi = config.low_m, config.high_m
    axes, cell = [], []
    for d in range(3):
        span = hi[d] - lo[d]
        if d < 2:
            n = max(1, round(span / spacing_m)) + 1
        elif n_altitudes is not None:
            n = max(2, int(n_altitudes))
        else:
            n = max(1, round(span / float(altitude_step_m))) + 1
        axes.append(np.linspace(lo[d], hi[d], n))
        cell.append(span / (n - 1))
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return pts, np.array(cell)


def _gain_db(config, uav_m: np.ndarray, gu_m: np.ndarray) -> np.ndarray:
    """World gain of every (UAV point, user) pair, ONE world call: ``[P, 3] x [..., U, 3] -> [..., P, U]``. [dB]"""
    gu = np.asarray(gu_m, dtype=float)
    lead, u = gu.shape[:-2], gu.shape[-2]
    gu = gu.reshape(-1, u, 3)
    m, p = len(gu), len(uav_m)
    uav = np.broadcast_to(uav_m[None, :, None, :], (m, p, u, 3)).reshape(-1, 3)
    g = np.broadcast_to(gu[:, None, :, :], (m, p, u, 3)).reshape(-1, 3)
    out = config.world.gain_db(uav, g)
    return out.reshape(*lead, p, u)


def _rx_upper_bound_dbm(config, true_m: np.ndarray) -> np.ndarray:
    """Upper bound of the received power of each user anywhere in the allowed volume, at P_max. [dBm, U]

    See :meth:`ckmtool.channel.World.rx_upper_bound_dbm`.
    """
    return config.world.rx_upper_bound_dbm(true_m, config.radio.p_max_dbm, config.low_m, config.high_m)


@dataclass(frozen=True)
class LowerBound:
    """Per-user terms of :func:`lower_bound` (arrays ``[U]``) and the bound itself."""

    distance_m: np.ndarray
    """Conservative distance from home to the user's coverage region (``inf``: no covered node). [m]"""
    service_slots: np.ndarray
    """Fewest slots in which the payload can be delivered, at the best received power anywhere. [slots]"""
    rx_max_dbm: np.ndarray
    """Upper bound of the received power anywhere (at P_max). [dBm]"""
    slots: np.ndarray
    """Bound per user: first covered slot + service - 1 + return. [slots]"""
    time_s: float
    """The bound: the largest user bound (at least one slot), times the slot length. [s]"""


def lower_bound(config, true_m, *, spacing_m: float = 25.0, altitude_step_m: float = 50.0) -> LowerBound:
    r"""Lower bound on the completion time of one layout that no policy can beat.

    For each user ``i`` (``C_i``: allowed UAV positions with ``P_max + G_i >= P_min``, G the world
    gain at the TRUE position; ``D_i``: distance from home to ``C_i``; ``R``: ``home_radius_m``):

    1. Bits reach user ``i`` in slot ``t`` only if the UAV is in ``C_i`` after the move of slot ``t``
       (delivery needs the TRUE received power >= P_min, whatever the knowledge or power mode; the
       transmit power is at most P_max). The UAV's distance from home after ``t`` slots is at most
       ``F(t) = sum_{s<t} min(v_max, a_max s dt) dt`` (speed at slot s <= a_max s dt; clipping to
       the volume only shortens moves), so the first such slot is ``t1 >= max(1, min{t: F(t) >= D_i})``.
    2. Each slot delivers at most ``B log2(1 + P_R,max / sigma^2) dt`` bits, ``P_R,max`` an upper bound
       of the received power anywhere (:func:`_rx_upper_bound_dbm`: free-space loss at the user's
       distance to the volume + the largest shadowing term + the ground ray; every other loss is
       >= 0), so at least ``n_i = ceil(payload / that)`` (>= 1) slots in ``C_i`` are needed; the last
       is ``t2 >= t1 + n_i - 1``.
    3. At the success slot ``T`` the UAV is within ``R`` of home and at slot ``t2`` at least ``D_i``
       from it, so ``sum_{s=t2}^{T-1} min(v_max, a_max s dt) dt >= D_i - R``: ``T >= t2 +
       min_slots(D_i - R, start_slot=t2)`` (``T >= t2`` when ``D_i <= R``). The smallest ``T`` over
       all admissible ``t2 >= t1 + n_i - 1`` is at ``t2 = t1 + n_i - 1`` (later ``t2`` never helps).

    The bound is ``max_i T_i`` slots (at least one), times ``dt``.

    ``D_i`` is computed on a grid (``spacing_m`` horizontally, ``altitude_step_m`` vertically; ONE
    world call for grid x users): for every covered node ``g`` the distance from home to the lower
    corner ``max(g - cell, low)`` of the cell below it -- since home ``(0, 0, H_min)`` is the lower
    corner of the volume, that corner is the point nearest home of all 8 cells that touch ``g``. This
    is exact under one assumption: **every grid cell that meets ``C_i`` has a covered corner**, i.e.
    the coverage region has no pocket that slips between the nodes. This is weaker (safer) than the
    usual "subtract the half-diagonal", which assumes that every covered point's nearest node -- a
    corner of its cell -- is covered. Checked on 12 default-city layouts x 15 users: the plain
    distance on a 10 m x 10 m grid was never below the corrected one of the default 25 m x 50 m
    grid. A user with no
    covered node gets ``D_i = inf`` (the bound is then ``inf``: no policy covers it, under the same
    assumption). Only this step is approximate; steps 1-3 hold exactly.

    Where it is loose: (a) each user is treated alone -- one trip must visit every ``C_i`` (a
    travelling-salesman tour), the bound only the farthest (:func:`tour_bound` adds the tour);
    (b) the UAV may keep full speed and turn instantly (the env allows instant turns, but a policy
    that hovers must brake); (c) service is
    counted at the best received power of the whole volume, reached at the nearest point of ``C_i``
    (in fact near the edge of ``C_i`` the rate is lowest); (d) the grid correction gives away up to a
    cell diagonal.

    Parameters
    ----------
    config : MissionConfig
        The mission (scene, radio, kinematics, channel options, ``home_radius_m``).
    true_m : array_like [U, 3]
        True user positions. [m]
    spacing_m : float
        Horizontal grid spacing. [m]
    altitude_step_m : float
        Vertical grid spacing. [m]

    Returns
    -------
    LowerBound
        The per-user terms and ``time_s``.
    """
    true = np.asarray(true_m, dtype=float).reshape(-1, 3)
    _, _, _, _, dist = _coverage(config, true, spacing_m, altitude_step_m)
    return _per_user_bound(config, true, dist)


_GRID_RX_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
"""Per world model: the last :data:`GRID_RX_CACHE_SIZE` results of :func:`grid_received_dbm`."""
GRID_RX_CACHE_SIZE = 4
"""Layouts whose grid received power :func:`grid_received_dbm` keeps per world model (the bound and the
tour planner of one layout share one world call)."""


def grid_received_dbm(
    config, true_m, spacing_m: float, *, altitude_step_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Received power at P_max of every user at every node of :func:`candidate_grid` (ONE world call).

    The bound (:func:`tour_bound`) and the tour planner (:class:`ckmtool.tour_planner.TourPlanner`)
    read the same grid of one layout; the result is kept for the last :data:`GRID_RX_CACHE_SIZE`
    layouts of each world model (keyed by the world object, the user positions, the grid, the
    volume and P_max), so the second reader does not call the world again. The arrays are read-only.

    Returns
    -------
    points : ndarray [P, 3]
        Grid nodes. [m]
    cell : ndarray [3]
        Node spacing per axis. [m]
    rx_dbm : ndarray [P, U]
        ``P_max + G`` at each node for each user. [dBm]
    """
    true = np.ascontiguousarray(true_m, dtype=float).reshape(-1, 3)
    key = (
        true.tobytes(),
        float(spacing_m),
        float(altitude_step_m),
        float(config.radio.p_max_dbm),
        np.asarray(config.low_m, dtype=float).tobytes(),
        np.asarray(config.high_m, dtype=float).tobytes(),
    )
    try:
        kept = _GRID_RX_CACHE.setdefault(config.world, {})
    except TypeError:  # a world model that cannot be weakly referenced: no cache
        kept = {}
    if key in kept:
        kept[key] = kept.pop(key)  # most recent last
        return kept[key]
    pts, cell = candidate_grid(config, spacing_m, altitude_step_m=altitude_step_m)
    rx = config.radio.p_max_dbm + _gain_db(config, pts, true)  # [P, U]
    for a in (pts, cell, rx):
        a.flags.writeable = False
    kept[key] = (pts, cell, rx)
    while len(kept) > GRID_RX_CACHE_SIZE:
        kept.pop(next(iter(kept)))
    return pts, cell, rx


def _coverage(config, true: np.ndarray, spacing_m: float, altitude_step_m: float):
    """The bound's grid, its coverage and the conservative distance from home to each region.

    Returns ``(points [P, 3], cell [3], rx_dbm [P, U], covered [P, U] bool, distance_m [U])``: ``rx_dbm``
    is the received power at P_max (:func:`grid_received_dbm`), ``covered`` is
    ``P_max + G >= P_min`` at each node (ONE world call), ``distance_m`` the distance from home to
    the nearest lower cell corner ``max(g - cell, low)`` of a covered node ``g`` (``inf``: none).
    """
    radio = config.radio
    pts, cell, rx = grid_received_dbm(config, true, spacing_m, altitude_step_m=altitude_step_m)
    covered = rx >= radio.p_min_dbm
    corner_d = _corner_distance_m(config, pts, cell)  # [P]
    dist = np.where(covered, corner_d[:, None], np.inf).min(axis=0)  # [U]
    return pts, cell, rx, covered, dist


def _out_and_back_slots(config, distance_m: float, service_slots: int) -> int:
    """Steps 1-3 of :func:`lower_bound` for one region at ``distance_m``: the first slot there
    ``t1 = max(1, min_slots(D))``, ``service_slots`` slots in it (the last ``t2 = t1 + n - 1``),
    then back to the home radius from ``t2``. [slots]"""
    kin, radius = config.kinematics, config.home_radius_m
    t2 = max(1, min_slots(distance_m, kin)) + service_slots - 1
    return t2 + (min_slots(distance_m - radius, kin, start_slot=t2) if distance_m > radius else 0)


def _per_user_bound(config, true: np.ndarray, dist: np.ndarray) -> LowerBound:
    """Steps 1-3 of :func:`lower_bound` for each user, from the distances ``dist`` [U] to its region."""
    kin, radio = config.kinematics, config.radio
    rx_max = _rx_upper_bound_dbm(config, true)
    bits_per_slot = radio.bits_per_slot(dbm_to_watt(rx_max), kin.slot_s)
    service = np.maximum(1, np.ceil(radio.payload_bits / bits_per_slot - 1e-9)).astype(int)

    slots = np.array(
        [
            _out_and_back_slots(config, d, int(n_s)) if np.isfinite(d) else np.inf
            for d, n_s in zip(dist, service, strict=True)
        ],
        dtype=float,
    )
    total = max(1.0, float(slots.max())) if len(slots) else 1.0
    return LowerBound(
        distance_m=dist,
        service_slots=service,
        rx_max_dbm=rx_max,
        slots=slots,
        time_s=total * kin.slot_s,
    )


def lower_bound_s(config, true_m, *, spacing_m: float = 25.0, altitude_step_m: float = 50.0) -> float:
    """Lower bound on one layout's completion time, :attr:`LowerBound.time_s` of :func:`lower_bound`. [s]

    Parameters
    ----------
    config : MissionConfig
        The mission.
    true_m : array_like [U, 3]
        True user positions. [m]
    spacing_m, altitude_step_m : float
        Grid spacing, horizontal and vertical. [m]

    Returns
    -------
    float
        The bound (``inf`` when some user has no covered grid node). [s]
    """
    return lower_bound(config, true_m, spacing_m=spacing_m, altitude_step_m=altitude_step_m).time_s


# ---------------------------------------------------------------------------------- tour bound
@dataclass(frozen=True)
class TourBound:
    """Terms of :func:`tour_bound` and the bound itself (``U`` users)."""

    per_user: LowerBound
    """The per-user bound of :func:`lower_bound` on the same grid (its ``time_s`` is never larger)."""
    set_distance_m: np.ndarray
    """``[U, U]`` lower bound of the distance between two users' coverage regions (diagonal 0). [m]"""
    path_m: np.ndarray
    """``[U]`` shortest chain home -> every region -> region ``j`` last, over all orders (Held-Karp). [m]"""
    slots_last: np.ndarray
    """``[U]`` bound on the success slot if user ``j`` is the last one served. [slots]"""
    tour_m: float
    """Shortest closed chain: ``min_j path_m[j] + max(distance_m[j] - R, 0)``. [m]"""
    distance_m: np.ndarray
    """``[U]`` distance from home to each region, refined for the users of ``refined`` (else ``per_user``'s). [m]"""
    level_distance_m: np.ndarray
    """``[U, M]`` distance from home to where one slot can carry ``payload / m`` bits (``m = 1 .. M``;
    column ``M - 1`` is the whole region). [m]"""
    level_slots: np.ndarray
    """``[U]`` per-user bound with the service levels: ``min_m max(A_i(m), B_i(m))``. [slots]"""
    refined: np.ndarray
    """``[U]`` bool: the user's distances were refined on the fine grid. [-]"""
    chain_m: float
    """Shortest closed chain through one point of each of the ``k`` farthest regions, between
    horizontal grid columns (:func:`_column_chains_m`), the longest over ``k = 2 .. chain_users``
    (0 with fewer than two regions away from home). [m]"""
    time_s: float
    """The bound: ``max(per-user bound, level bound, min_j slots_last[j], slots to fly chain_m) dt`` (at
    least one slot). [s]"""


def _region_distances_m(covered: np.ndarray, shape: tuple[int, int, int], cell: np.ndarray) -> np.ndarray:
    """Distance between the inflated regions of every pair of users on the grid. [m, U x U]

    Region ``i`` is inflated to ``U_i``, the union of the boxes ``g +- cell`` of its covered nodes
    ``g`` (the 8 cells that touch ``g``). Two such boxes are ``|| max(|g_i - g_j| - 2 cell, 0) ||``
    apart (per axis); this is the distance from ``g_i`` to the box ``g_j +- 2 cell``, whose point
    nearest a node is itself a node (the clamp of ``g_i`` onto it). So ``d(U_i, U_j)`` is the minimum
    over ``g_i`` of the Euclidean distance transform of region ``j`` dilated by 2 nodes per axis
    (``scipy.ndimage``, exact on the grid).
    """
    from scipy import ndimage

    n_users = covered.shape[1]
    grids = covered.T.reshape(n_users, *shape)
    cube = np.ones((5, 5, 5), dtype=bool)
    out = np.full((n_users, n_users), np.inf)
    for j in range(n_users):
        if not grids[j].any():
            continue
        grown = ndimage.binary_dilation(grids[j], structure=cube)
        edt = ndimage.distance_transform_edt(~grown, sampling=cell)
        for i in range(n_users):
            if grids[i].any():
                out[i, j] = float(edt[grids[i]].min())
    out = np.minimum(out, out.T)  # symmetric up to rounding of the transform
    np.fill_diagonal(out, 0.0)
    return out


def _held_karp_paths_m(start_m: np.ndarray, between_m: np.ndarray) -> np.ndarray:
    """Shortest chain from home through every region, ending in region ``j``, for each ``j``. [m, U]

    ``start_m[j]``: distance from home to region ``j``; ``between_m[i, j]``: between regions. The
    chain's value after region ``j`` is ``max(start_m[j], previous value + between_m[i, j])`` (a
    flight that reaches region ``j`` has flown at least its distance from home). Held-Karp over the
    subsets, one popcount layer at a time (numpy: ``2^U x U`` states, ``U^2`` work each).
    """
    n = len(start_m)
    if n == 0:
        return np.zeros(0)
    size = 1 << n
    dp = np.full((size, n), np.inf)
    for j in range(n):
        dp[1 << j, j] = start_m[j]
    masks = np.arange(size)
    pop = np.zeros(size, dtype=int)
    for j in range(n):
        pop += (masks >> j) & 1
    for k in range(1, n):
        layer = masks[pop == k]
        best = (dp[layer][:, :, None] + between_m[None]).min(axis=1)  # [M, n]: the last step into j
        for j in range(n):
            free = ((layer >> j) & 1) == 0
            new = layer[free] | (1 << j)
            dp[new, j] = np.minimum(dp[new, j], np.maximum(start_m[j], best[free, j]))
    return dp[size - 1]


def _level_thresholds_dbm(config) -> np.ndarray:
    """``rho_m`` for ``m = 1 .. M``: the received power at which ONE slot carries ``payload / m`` bits,
    floored at P_min; ``M`` is the first ``m`` with ``rho_m <= P_min`` (at P_min every slot of the
    region carries at least ``payload / M``). [dBm]"""
    radio, dt = config.radio, config.kinematics.slot_s
    at_min = float(radio.bits_per_slot(dbm_to_watt(radio.p_min_dbm), dt))
    m_max = max(1, math.ceil(radio.payload_bits / at_min - 1e-9))
    m = np.arange(1, m_max + 1, dtype=float)
    snr = np.expm1(radio.payload_bits / (m * radio.bandwidth_hz * dt) * np.log(2.0))
    rho = radio.noise_dbm + 10.0 * np.log10(snr)
    return np.maximum(rho, radio.p_min_dbm)


def _corner_distance_m(config, pts: np.ndarray, cell: np.ndarray) -> np.ndarray:
    """Distance from home to the lower corner ``max(g - cell, low)`` of each node's cells (home is the
    volume's lower corner: the point of the 8 cells around ``g`` nearest home). [m]"""
    corner = np.maximum(pts - cell, config.low_m)
    return np.linalg.norm(corner - config.home_m, axis=1)


def _cells_with_corner(grid: np.ndarray) -> np.ndarray:
    """``[nx - 1, ny - 1, nz - 1]`` bool: the grid cells with at least one corner in ``grid [nx, ny, nz]``."""
    nx, ny, nz = grid.shape
    cells = np.zeros((nx - 1, ny - 1, nz - 1), dtype=bool)
    for dx, dy, dz in itertools.product((0, 1), repeat=3):
        cells |= grid[dx : dx + nx - 1, dy : dy + ny - 1, dz : dz + nz - 1]
    return cells


def _refined_distances_m(config, user_m, pts, cell, shape, rx_dbm, thresholds, sub: int = 4) -> np.ndarray:
    """Distance from home to each super-level set ``{rx >= thr}`` of one user, refined on a grid ``sub``
    times finer in the coarse cells that may hold its nearest point. [m, len(thresholds)]

    ``U``: the distance of the nearest coarse node in the set (a point of it). A point of the set
    nearer than ``U`` lies (coarse assumption of :func:`lower_bound`) in a coarse cell with a corner
    in the set whose lower corner is nearer than ``U``: those cells are sampled ``sub + 1`` nodes per
    axis (ONE world call for all thresholds), and the distance is the fine nodes' corner distance
    (:func:`_corner_distance_m` with the fine cell) -- exact under the same assumption for the fine
    cells -- or ``U``. ``inf`` for an empty set.
    """
    home = np.asarray(config.home_m, dtype=float)
    node_d = np.linalg.norm(pts - home, axis=1)
    grid = rx_dbm.reshape(shape)
    lower = node_d.reshape(shape)[:-1, :-1, :-1] if min(shape) > 1 else None
    out = np.full(len(thresholds), np.inf)
    todo = []
    for k, thr in enumerate(thresholds):
        sel = rx_dbm >= thr
        if not sel.any():
            continue
        upper = float(node_d[sel].min())
        out[k] = upper
        if upper <= 0.0 or lower is None:
            out[k] = float(_corner_distance_m(config, pts[sel], cell).min())
            continue
        cells = np.argwhere(_cells_with_corner(grid >= thr) & (lower < upper))
        todo.append((k, thr, cells))
    if not todo:
        return out
    offs = np.array(list(itertools.product(range(sub + 1), repeat=3)))
    size = np.array(shape) * sub + 1  # fine nodes per axis
    per = [(k, thr, (cells[:, None, :] * sub + offs[None]).reshape(-1, 3)) for k, thr, cells in todo]
    keys = [np.ravel_multi_index(idx.T, size) for _, _, idx in per]
    union = np.unique(np.concatenate(keys))
    fine_idx = np.column_stack(np.unravel_index(union, size))
    fine_cell = cell / sub
    fine_pts = np.asarray(config.low_m, dtype=float) + fine_idx * fine_cell
    rx_fine = config.radio.p_max_dbm + _gain_db(config, fine_pts, np.asarray(user_m, dtype=float)[None])[:, 0]
    fine_d = _corner_distance_m(config, fine_pts, fine_cell)
    for (k, thr, _), key in zip(per, keys, strict=True):
        at = np.searchsorted(union, key)
        hit = rx_fine[at] >= thr
        if hit.any():
            out[k] = min(out[k], float(fine_d[at][hit].min()))
    return out


def _column_chains_m(config, covered: np.ndarray, shape, cell: np.ndarray, users, *, distance_m=None) -> list:
    """Shortest closed chain home -> one point of each region of ``users[:k]`` (any order) -> home
    radius, measured between the horizontal grid columns that may hold those points, for each prefix
    ``k = 2 .. len(users)`` (``k = 1`` when there is one user); the columns and their leg lengths are
    computed once for all of them. [m, list]

    A flight's position at user ``i``'s last served slot lies in ``C_i``, so (coarse assumption of
    :func:`lower_bound`) in a grid cell with a covered corner, so in that cell's column (its
    horizontal footprint ``[x_a, x_a+1] x [y_b, y_b+1]``) between the floor of the column's lowest
    such cell and the top of its highest. Ordered by those slots, the flight passes the points in
    turn and ends within ``R`` of home; its length is at least the chain's, each leg no shorter than
    the distance between the two columns' boxes (horizontally ``||max(|da| - 1, 0) cx, max(|db| - 1,
    0) cy||`` in cell units, vertically the gap between their altitude ranges), the first no shorter
    than home's distance to its column's box (and than ``distance_m`` of its user, when given), the
    last than that less ``R``. The minimum over orders and columns is exact
    dynamic programming over the subsets of ``users`` (``2^m m^2`` column-to-column min-plus steps).
    """
    nx, ny, nz = shape
    if nz < 2:
        raise UserError("the chain bound needs at least 2 altitude levels")
    grids = covered.T.reshape(-1, nx, ny, nz)
    cols, z_lo, z_hi = [], [], []
    for i in users:
        cells = _cells_with_corner(grids[i])  # cells with a covered corner
        idx = np.argwhere(cells.any(axis=2))
        layer = cells[idx[:, 0], idx[:, 1]]  # [n, nz - 1]: which cells of the column
        cols.append(idx)
        z_lo.append(config.low_m[2] + layer.argmax(axis=1) * cell[2])  # the lowest cell's floor
        z_hi.append(config.low_m[2] + (nz - 1 - layer[:, ::-1].argmax(axis=1)) * cell[2])  # the highest's top
    n_users = len(users)
    sizes = list(range(min(2, n_users), n_users + 1))
    if any(len(c) == 0 for c in cols):
        return [np.inf] * len(sizes)
    h0 = config.home_m[2]
    home = [  # home is the grid's lower corner; a column's points are between its z_lo and z_hi
        np.hypot(np.hypot(c[:, 0] * cell[0], c[:, 1] * cell[1]), np.maximum(lo - h0, 0.0))
        for c, lo in zip(cols, z_lo, strict=True)
    ]
    if distance_m is not None:  # no point of region i is nearer home than its (refined) distance
        home = [np.maximum(h, distance_m[i]) for h, i in zip(home, users, strict=True)]

    def legs(a, b):
        d = np.abs(cols[a][:, None, :] - cols[b][None, :, :]) - 1
        d = np.maximum(d, 0) * cell[:2]
        up = np.maximum(
            np.maximum(z_lo[b][None, :] - z_hi[a][:, None], z_lo[a][:, None] - z_hi[b][None, :]), 0.0
        )
        return np.hypot(np.hypot(d[..., 0], d[..., 1]), up)

    pair = {(a, b): legs(a, b) for a in range(n_users) for b in range(n_users) if a != b}
    radius = config.home_radius_m
    out = []
    for m in sizes:
        dp = {(1 << a, a): home[a] for a in range(m)}
        for size in range(1, m):
            for (mask, a), cost in list(dp.items()):
                if bin(mask).count("1") != size:
                    continue
                for b in range(m):
                    if mask >> b & 1:
                        continue
                    step = (cost[:, None] + pair[(a, b)]).min(axis=0)
                    key = (mask | 1 << b, b)
                    dp[key] = np.minimum(dp[key], step) if key in dp else step
        full = (1 << m) - 1
        out.append(float(min((dp[(full, b)] + np.maximum(home[b] - radius, 0.0)).min() for b in range(m))))
    return out


def _level_bound_slots(config, dist: np.ndarray, level_dist: np.ndarray, service: np.ndarray) -> np.ndarray:
    """Per-user bound with service levels, ``min_m max(A(m), B(m))`` over ``m = n_i .. M``. [slots, U]

    ``A(m)``: the per-user bound of :func:`lower_bound` with ``m`` service slots at ``dist``;
    ``B(m)``: out to ``level_dist[:, m - 1]`` and back (one slot there).
    """
    res = np.full(len(dist), np.inf)
    for i, d in enumerate(dist):
        if not np.isfinite(d):
            continue
        m_max = level_dist.shape[1]
        best = np.inf
        for m in range(int(service[i]), max(int(service[i]), m_max) + 1):
            b = level_dist[i, m - 1] if m <= m_max else d
            if not np.isfinite(b):
                continue
            best = min(best, max(_out_and_back_slots(config, d, m), _out_and_back_slots(config, b, 1)))
        res[i] = best
    return res


def tour_bound(
    config,
    true_m,
    *,
    spacing_m: float = 25.0,
    altitude_step_m: float = 50.0,
    refine_users: int = 4,
    chain_users: int = 4,
) -> TourBound:
    r"""Tour-aware lower bound on the completion time of one layout that no policy can beat.

    :func:`lower_bound` treats each user alone. Here ONE flight must pass through every coverage
    region ``C_i`` (notation and steps 1-3 of :func:`lower_bound`; ``q[t]``: the UAV after the move
    of slot ``t``, ``q[0]`` home; ``R``: ``home_radius_m``; ``T``: the success slot):

    1. User ``i`` receives bits in slot ``t`` only if ``q[t]`` is in ``C_i``, and it must receive
       some (payload > 0); let ``l_i`` be its LAST such slot. Then ``l_i >= t1_i + n_i - 1`` (steps
       1-2 of :func:`lower_bound`) and ``T >= l_i``.
    2. Order the users by ``l_i`` (ties in any order): ``sigma``. The flight's length up to slot
       ``l_sigma(k)`` is at least ``L_k``, with ``L_1 = D_sigma(1)`` and ``L_k = max(D_sigma(k),
       L_{k-1} + d(C_sigma(k-1), C_sigma(k)))`` (``d``: set-to-set distance; the points ``q[l_i]``
       lie in ``C_i`` and the path between two of them is no shorter than the straight line, 0 for
       a tie; the max because ``q[l_j]`` is at least ``D_j`` from home). The exact minimum over all
       orders that end with user ``j`` is ``P_j`` (Held-Karp, :func:`_held_karp_paths_m`; ``2^U x U``
       states).
    3. In ``t`` slots from rest the UAV flies at most ``F(t) = sum_{s<t} min(v_max, a_max s dt) dt``
       (clipping to the box only shortens a move: projection onto a convex set), so ``l_j >=
       min_slots(P_j)``; with 1, ``l_j >= t_j = max(1, min_slots(P_j), t1_j + n_j - 1)``.
    4. From ``q[l_j]`` (at least ``D_j`` from home) back to the home radius: ``T >= t_j +
       min_slots(D_j - R, start_slot=t_j)`` (``t + min_slots(x, start_slot=t)`` grows with ``t``, so
       ``t_j`` may stand for ``l_j``). The last user is one of them: ``T >= min_j`` of that.

    5. **Service levels** (:func:`_level_thresholds_dbm`, :func:`_level_bound_slots`): one slot
       carries ``payload / m`` bits only where ``P_R >= rho_m``; a user served in ``m`` slots is
       once in ``S_i^m = {P_R >= rho_m}`` (distance ``D_i^m``) and ``m`` slots in ``C_i``:
       ``T >= min_m max(A_i(m), B_i(m))`` (``A``: :func:`lower_bound`'s steps with ``m`` service
       slots; ``B``: out to ``D_i^m`` and back).
    6. **Refined distances** (:func:`_refined_distances_m`) for the ``refine_users`` users with the
       largest bound of 5: sampled 4 x finer in the coarse cells that may hold the nearest point.
    7. **Chains** (:func:`_column_chains_m`): the last served positions of the ``k`` farthest users,
       in the order of their slots, lie in the horizontal columns of cells with a covered corner;
       the flight is no shorter than the shortest closed chain through one such column per user
       (``k = 2 .. chain_users``, the longest kept): ``T >= min_slots(chain)``.

    The bound is the largest of 4, 5, 7 and :func:`lower_bound` (so never weaker), times ``dt``.

    Regions on the grid: ``C_i`` is inflated to the union of the boxes ``g +- cell`` of its covered
    nodes ``g`` -- it contains ``C_i`` under the assumption of :func:`lower_bound` (every grid cell
    that meets ``C_i`` has a covered corner), so the inflated distances are never larger than the
    true ones (:func:`_region_distances_m`, exact box-to-box distances); ``D_j`` is
    :attr:`LowerBound.distance_m`. A user with no covered node makes the bound ``inf``.

    Where it is loose: (a) in 2-4, set-to-set distances let each leg use a different point of a region to
    arrive and to leave (the flight must go through ONE point per visit), which gives away up to a
    region's diameter per user -- large with coverage radii of several hundred metres: a region that
    touches two others bridges them for free, and on the default city's layouts measured the bound
    equalled :func:`lower_bound` (``docs/mission.md``); (b) regions that overlap cost
    nothing to visit together (right: FDMA serves them at once) but the service times only enter
    through the last user's ``n_j`` -- the bits of the other users are assumed to flow during the
    flight; (c) full speed, instant turns and the best received power of the volume, as in
    :func:`lower_bound` (c); (d) the grid inflation gives away up to two cells per axis per leg
    (the boxes are not clipped to the volume: that only shortens the distances).

    Parameters
    ----------
    config : MissionConfig
        The mission (scene, radio, kinematics, channel options, ``home_radius_m``).
    true_m : array_like [U, 3]
        True user positions. [m]
    spacing_m : float
        Horizontal grid spacing. [m]
    altitude_step_m : float
        Vertical grid spacing. [m]
    refine_users : int
        Users whose distances are refined on the finer grid (those with the largest bound of 5). [-]
    chain_users : int
        Largest number of farthest users in a chain of 7. [-]

    Returns
    -------
    TourBound
        The terms and ``time_s``.
    """
    true = np.asarray(true_m, dtype=float).reshape(-1, 3)
    kin, radius = config.kinematics, config.home_radius_m
    pts, cell, rx, covered, coarse = _coverage(config, true, spacing_m, altitude_step_m)
    per_user = _per_user_bound(config, true, coarse)
    n = len(true)
    thresholds = _level_thresholds_dbm(config)
    if n == 0 or not np.all(np.isfinite(coarse)):
        empty = np.full(n, np.inf)
        tour = np.inf if n else 0.0
        return TourBound(
            per_user,
            np.full((n, n), np.inf),
            empty,
            empty,
            tour,
            coarse,
            np.full((n, len(thresholds)), np.inf),
            empty,
            np.zeros(n, dtype=bool),
            np.inf if n else 0.0,
            per_user.time_s,
        )
    shape = tuple(len(np.unique(pts[:, d])) for d in range(3))
    corner_d = _corner_distance_m(config, pts, cell)
    level = np.array(
        [[corner_d[rx[:, i] >= thr].min(initial=np.inf) for thr in thresholds] for i in range(n)]
    )
    level[:, -1] = coarse  # the last level is the coverage region itself
    first = _level_bound_slots(config, coarse, level, per_user.service_slots)
    refined = np.zeros(n, dtype=bool)
    for i in np.argsort(-first, kind="stable")[:refine_users]:
        if coarse[i] > 0:
            level[i] = np.maximum(
                level[i], _refined_distances_m(config, true[i], pts, cell, shape, rx[:, i], thresholds)
            )
            refined[i] = True
    dist = level[:, -1].copy()
    level_slots = _level_bound_slots(config, dist, level, per_user.service_slots)
    between = _region_distances_m(covered, shape, cell)
    paths = _held_karp_paths_m(dist, between)
    back_m = np.maximum(dist - radius, 0.0)
    last = np.empty(n)
    for j in range(n):
        served = max(1, min_slots(dist[j], kin)) + int(per_user.service_slots[j]) - 1  # t1_j + n_j - 1
        t_j = max(1, min_slots(paths[j], kin), served)
        last[j] = t_j + min_slots(back_m[j], kin, start_slot=t_j)
    far = [int(i) for i in np.argsort(-dist, kind="stable")[:chain_users] if dist[i] > 0]
    # every prefix of the farthest users gives a valid chain; a longer one is not always longer (each
    # leg gives away up to a cell per axis), so the bound takes the longest
    chain_m = (
        max(_column_chains_m(config, covered, shape, cell, far, distance_m=dist)) if len(far) >= 2 else 0.0
    )
    total = max(
        per_user.time_s / kin.slot_s,
        float(level_slots.max()),
        float(last.min()),
        min_slots(chain_m, kin),
        1.0,
    )
    return TourBound(
        per_user=per_user,
        set_distance_m=between,
        path_m=paths,
        slots_last=last,
        tour_m=float((paths + back_m).min()),
        distance_m=dist,
        level_distance_m=level,
        level_slots=level_slots,
        refined=refined,
        chain_m=chain_m,
        time_s=total * kin.slot_s,
    )


def tour_bound_s(config, true_m, *, spacing_m: float = 25.0, altitude_step_m: float = 50.0) -> float:
    """Tour-aware lower bound on one layout's completion time: :attr:`TourBound.time_s`. [s]

    Parameters
    ----------
    config : MissionConfig
        The mission.
    true_m : array_like [U, 3]
        True user positions. [m]
    spacing_m, altitude_step_m : float
        Grid spacing, horizontal and vertical. [m]

    Returns
    -------
    float
        The bound (``inf`` when some user has no covered grid node), never below
        :func:`lower_bound_s` on the same grid. [s]
    """
    return tour_bound(config, true_m, spacing_m=spacing_m, altitude_step_m=altitude_step_m).time_s
