r"""Channel bounds of the UAV mission: candidate UAV grid, true-channel gains, and a completion-time lower bound.

They know the TRUE channel (:func:`ckmtool.channel.world_gain_db` at the true user positions) and
the env's discrete kinematics (:mod:`ckmtool.kinematics`).

* :func:`candidate_grid` -- a grid of UAV positions in the allowed volume;
* :func:`lower_bound_s` / :func:`lower_bound` -- a per-layout bound on the completion time that no
  policy can beat (see :func:`lower_bound` for the argument and where it is loose).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ckmtool.errors import UserError
from ckmtool.kinematics import min_slots
from ckmtool.units import dbm_to_watt

__all__ = ["LowerBound", "candidate_grid", "lower_bound", "lower_bound_s"]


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
    travelling-salesman tour), the bound only the farthest; (b) the UAV may keep full speed and turn
    instantly (the env allows instant turns, but a policy that hovers must brake); (c) service is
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
    kin, radio = config.kinematics, config.radio
    pts, cell = candidate_grid(config, spacing_m, altitude_step_m=altitude_step_m)
    rx = radio.p_max_dbm + _gain_db(config, pts, true)  # [P, U]
    covered = rx >= radio.p_min_dbm
    corner = np.maximum(pts - cell, config.low_m)
    corner_d = np.linalg.norm(corner - config.home_m, axis=1)  # [P]
    dist = np.where(covered, corner_d[:, None], np.inf).min(axis=0)  # [U]

    rx_max = _rx_upper_bound_dbm(config, true)
    bits_per_slot = radio.bits_per_slot(dbm_to_watt(rx_max), kin.slot_s)
    service = np.maximum(1, np.ceil(radio.payload_bits / bits_per_slot - 1e-9)).astype(int)

    slots = np.empty(len(true))
    for i, (d, n_s) in enumerate(zip(dist, service, strict=True)):
        if not np.isfinite(d):
            slots[i] = np.inf
            continue
        t1 = max(1, min_slots(d, kin))
        t2 = t1 + int(n_s) - 1
        back = min_slots(d - config.home_radius_m, kin, start_slot=t2) if d > config.home_radius_m else 0
        slots[i] = t2 + back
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
