r"""Non-learned references for the UAV mission: an oracle waypoint planner and a completion-time lower bound.

Both know the TRUE channel (:func:`ckmtool.channel.world_gain_db` at the true user positions) and the
env's discrete kinematics (:class:`~ckmtool.env.UavCommEnv`, slot ``dt``)::

    q[t+1] = clip(q[t] + V[t] dt e[t])          e[t]: any unit vector, chosen by the action of slot t
    V[t+1] = clip(V[t] + a[t] dt, 0, v_max)     |a[t]| <= a_max

so the UAV moves with the CURRENT speed and can turn instantly: from rest (``V[0] = 0``) the largest
distance after ``t`` slots is ``sum_{s<t} min(v_max, a_max s dt) dt`` -- 0, 20, 60, 110, 160, ... m
for ``a_max = 20 m/s^2``, ``v_max = 50 m/s``, ``dt = 1 s``.

* :class:`OraclePlanner` -- greedy hover waypoints that cover every user, a short tour from home,
  full-speed flight with a braking profile, hover until the waypoint's users are served, then home.
  A policy for :func:`ckmtool.evaluation.rollout` (it learns the layouts through ``begin``).
* :class:`GreedyPolicy` -- from the observation alone: hover while an associated user is receiving,
  else fly at the nearest waiting one; home when done.
* :func:`lower_bound_s` / :func:`lower_bound` -- a per-layout bound on the completion time that no
  policy can beat (see :func:`lower_bound` for the argument and where it is loose).
* :func:`max_distance_m`, :func:`min_slots`, :func:`stopping_distance_m`, :func:`braking_speed_mps`
  -- the discrete kinematics both rest on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ckmtool.channel import ChannelParams, shadowing_field, world_gain_db
from ckmtool.config import Kinematics
from ckmtool.units import dbm_to_watt, free_space_path_loss_db

__all__ = [
    "OraclePlanner",
    "GreedyPolicy",
    "steer_action",
    "LowerBound",
    "lower_bound",
    "lower_bound_s",
    "max_distance_m",
    "min_slots",
    "stopping_distance_m",
    "braking_speed_mps",
    "candidate_grid",
]

# The env's world call (ckmtool.env.core._WORLD_PARAMS): default constants, one thread.
_WORLD_PARAMS = ChannelParams(workers=1)
_EPS_M = 1e-9  # distance comparisons: max_distance_m(t) >= d - _EPS_M
_ARRIVE_M = 0.5  # at a waypoint when closer than this ...
_ARRIVE_MPS = 0.5  # ... and slower than this
_MAX_REFLECTION_DB = 10.0 * math.log10(2.0)  # ground ray: 10 log10(1 + |Gamma|^2 (d/d_r)^2) <= 3.01 dB


# ---------------------------------------------------------------------------------------- kinematics
def _speed_cap_mps(slot, kin: Kinematics):
    """Largest possible speed at slot ``slot`` after starting at rest at slot 0: ``min(v_max, a_max slot dt)``. [m/s]"""
    return np.minimum(kin.v_max_mps, kin.a_max_mps2 * np.asarray(slot, dtype=float) * kin.slot_s)


def max_distance_m(n_slots: int, kinematics: Kinematics | None = None, start_slot: int = 0) -> float:
    """Largest distance the UAV can cover in slots ``start_slot .. start_slot + n_slots - 1``. [m]

    The UAV is at rest at slot 0, so its speed at slot ``s`` is at most ``min(v_max, a_max s dt)``
    and the move of slot ``s`` (made with that speed) at most ``min(v_max, a_max s dt) dt``.

    Parameters
    ----------
    n_slots : int
        Number of slots (moves). [slots]
    kinematics : Kinematics, optional
        ``v_max``, ``a_max``, ``dt`` (default: :class:`ckmtool.config.Kinematics`).
    start_slot : int
        Slot of the first move; 0 = from rest. [slots]

    Returns
    -------
    float
        The distance; from rest 0, 20, 60, 110 m after 1, 2, 3, 4 slots with the defaults. [m]
    """
    kin = kinematics or Kinematics()
    if n_slots <= 0:
        return 0.0
    s = np.arange(start_slot, start_slot + int(n_slots))
    return float(np.sum(_speed_cap_mps(s, kin)) * kin.slot_s)


def min_slots(distance_m: float, kinematics: Kinematics | None = None, start_slot: int = 0) -> int:
    """Fewest slots ``k >= 0`` with ``max_distance_m(k, kinematics, start_slot) >= distance_m``. [slots]

    The UAV need not stop at the end (a lower bound on reaching, not on hovering at, a point).

    Parameters
    ----------
    distance_m : float
        Distance to cover (<= 0 needs 0 slots). [m]
    kinematics : Kinematics, optional
        ``v_max``, ``a_max``, ``dt`` (default: :class:`ckmtool.config.Kinematics`).
    start_slot : int
        Slot of the first move (the speed bound grows with the slot index); 0 = from rest. [slots]

    Returns
    -------
    int
        Number of slots. [slots]
    """
    kin = kinematics or Kinematics()
    if not distance_m > _EPS_M:
        return 0
    dt, v_max, a = kin.slot_s, kin.v_max_mps, kin.a_max_mps2
    covered, k = 0.0, 0
    # acceleration phase: the cap a s dt grows until it reaches v_max (at most v_max / (a dt) + 1 slots)
    while covered < distance_m - _EPS_M:
        cap = min(v_max, a * (start_slot + k) * dt)
        if cap >= v_max:  # cruise: the rest at v_max dt per slot
            return k + max(0, math.ceil((distance_m - covered) / (v_max * dt) - 1e-12))
        covered += cap * dt
        k += 1
    return k


def stopping_distance_m(speed_mps: float, kinematics: Kinematics | None = None) -> float:
    """Shortest distance in which the UAV comes to rest from speed ``speed_mps``. [m]

    Braking at ``a_max`` the moves are ``V, V - a dt, V - 2 a dt, ...`` (positive terms, times
    ``dt``); after the last one the speed is 0. The UAV can stop at any distance at least as long.

    Parameters
    ----------
    speed_mps : float
        Current speed ``V[t]``. [m/s]
    kinematics : Kinematics, optional
        ``a_max``, ``dt`` (default: :class:`ckmtool.config.Kinematics`).

    Returns
    -------
    float
        The distance, ``sum_j max(V - j a dt, 0) dt``; 90 m from 50 m/s with the defaults. [m]
    """
    kin = kinematics or Kinematics()
    dv = kin.a_max_mps2 * kin.slot_s
    v = max(float(speed_mps), 0.0)
    n = math.ceil(v / dv - 1e-12) if v > 0 else 0
    j = np.arange(n)
    return float(np.sum(np.maximum(v - j * dv, 0.0)) * kin.slot_s)


def braking_speed_mps(distance_m: float, kinematics: Kinematics | None = None) -> float:
    """Largest speed from which the UAV can still come to rest within ``distance_m``. [m/s]

    The inverse of :func:`stopping_distance_m` (not capped at ``v_max``): on ``(k, k + 1] a dt`` the
    stopping distance is ``((k + 1) V - a dt k (k + 1) / 2) dt``.

    Parameters
    ----------
    distance_m : float
        Distance left. [m]
    kinematics : Kinematics, optional
        ``a_max``, ``dt`` (default: :class:`ckmtool.config.Kinematics`).

    Returns
    -------
    float
        The speed; 20 m/s for 20 m, 50 m/s for 90 m with the defaults. [m/s]
    """
    kin = kinematics or Kinematics()
    dv = kin.a_max_mps2 * kin.slot_s
    r = max(float(distance_m), 0.0) / kin.slot_s
    k = 0
    while True:
        v = (r + dv * k * (k + 1) / 2) / (k + 1)
        if v <= (k + 1) * dv:
            return v
        k += 1


# ---------------------------------------------------------------------------------------- channel
def candidate_grid(config, spacing_m: float, altitudes) -> tuple[np.ndarray, np.ndarray]:
    """Grid of UAV positions in the allowed volume, and its cell size.

    Parameters
    ----------
    config : MissionConfig
        The mission (allowed volume ``config.low_m .. config.high_m``).
    spacing_m : float
        Horizontal spacing (rounded so that the grid spans the area exactly). [m]
    altitudes : int or float
        Number of altitude levels (int, >= 2, evenly from H_min to H_max) or a vertical spacing in
        metres (float). [-] or [m]

    Returns
    -------
    points : ndarray [P, 3]
        Grid nodes (x, y, z). [m]
    cell : ndarray [3]
        Node spacing per axis. [m]
    """
    lo, hi = config.low_m, config.high_m
    axes, cell = [], []
    for d in range(3):
        span = hi[d] - lo[d]
        if d < 2:
            n = max(1, round(span / spacing_m)) + 1
        elif isinstance(altitudes, int | np.integer):
            n = max(2, int(altitudes))
        else:
            n = max(1, round(span / float(altitudes))) + 1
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
    opts = config.channel_options
    out = world_gain_db(
        config.scene,
        uav,
        g,
        frequency_hz=config.radio.frequency_hz,
        shadowing=opts.shadowing,
        vegetation=opts.vegetation,
        ground_reflection=opts.ground_reflection,
        params=_WORLD_PARAMS,
    )
    return out.reshape(*lead, p, u)


def _rx_upper_bound_dbm(config, true_m: np.ndarray) -> np.ndarray:
    """Upper bound of the received power of each user anywhere in the allowed volume, at P_max. [dBm, U]

    ``gain = -(FSPL + L_diff + L_veg) + X + R`` with ``L_diff, L_veg >= 0``, ``X = sigma z(GU)`` where
    sigma is ``sigma_LoS`` or ``sigma_NLoS`` and ``z`` depends on the user's position only, and the
    ground ray ``R <= 10 log10 2``. FSPL grows with distance, so ``gain <= -FSPL(d_min) +
    max(sigma_LoS z, sigma_NLoS z) + R_max`` with ``d_min`` the user's distance to the volume.
    """
    true = np.asarray(true_m, dtype=float)
    nearest = np.clip(true, config.low_m, config.high_m)
    d_min = np.maximum(np.linalg.norm(true - nearest, axis=-1), 1.0)
    fspl = free_space_path_loss_db(d_min, config.radio.frequency_hz)
    bound = config.radio.p_max_dbm - np.asarray(fspl, dtype=float)
    opts = config.channel_options
    if opts.shadowing:
        z = shadowing_field(config.scene, true[:, :2], _WORLD_PARAMS)
        bound = bound + np.maximum(_WORLD_PARAMS.sigma_los_db * z, _WORLD_PARAMS.sigma_nlos_db * z)
    if opts.ground_reflection:
        bound = bound + _MAX_REFLECTION_DB
    return bound


# ---------------------------------------------------------------------------------------- lower bound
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
    pts, cell = candidate_grid(config, spacing_m, float(altitude_step_m))
    rx = radio.p_max_dbm + _gain_db(config, pts, true)  # [P, U]
    covered = rx >= radio.p_min_dbm
    corner = np.maximum(pts - cell, config.low_m)
    corner_d = np.linalg.norm(corner - config.home_m, axis=1)  # [P]
    dist = np.where(covered, corner_d[:, None], np.inf).min(axis=0)  # [U]

    rx_max = _rx_upper_bound_dbm(config, true)
    snr = dbm_to_watt(rx_max) / radio.noise_w
    bits_per_slot = radio.bandwidth_hz * np.log2(1.0 + snr) * kin.slot_s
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


# ---------------------------------------------------------------------------------------- planner
def _tour_order(points: np.ndarray, home: np.ndarray) -> list[int]:
    """Nearest-neighbour tour from ``home`` through ``points`` and back, improved by 2-opt. [indices]"""
    n = len(points)
    if n <= 1:
        return list(range(n))
    nodes = np.vstack([home, points])
    dist = np.linalg.norm(nodes[:, None] - nodes[None], axis=2)
    order, left = [0], set(range(1, n + 1))
    while left:
        nxt = min(left, key=lambda j: (dist[order[-1], j], j))
        order.append(nxt)
        left.remove(nxt)
    order.append(0)
    improved = True
    while improved:  # 2-opt on the closed tour home -> ... -> home
        improved = False
        for i in range(1, len(order) - 2):
            for k in range(i + 1, len(order) - 1):
                a, b, c, d = order[i - 1], order[i], order[k], order[k + 1]
                if dist[a, c] + dist[b, d] < dist[a, b] + dist[c, d] - 1e-9:
                    order[i : k + 1] = order[i : k + 1][::-1]
                    improved = True
    return [j - 1 for j in order[1:-1]]


@dataclass
class _Mission:
    """Per-mission plan and progress of :class:`OraclePlanner`."""

    rx_dbm: np.ndarray  # [P, U] received power at P_max on the candidate points (true or believed) [dBm]
    covered: np.ndarray  # [P, U] bool: candidate covers user (with the margin)
    coverable: np.ndarray  # [U] bool: some candidate covers the user
    waypoints: list  # hover points [3] in tour order
    groups: list  # user indices served at each waypoint
    idx: list = field(default_factory=list)  # candidate index of each waypoint
    fallback: np.ndarray | None = None  # [U] belief mode: candidate tried when none is believed to cover
    tried: np.ndarray | None = None  # [P, U] belief mode: hovered here without any bits (timed out)
    payload_at_arrival: np.ndarray | None = None  # [U] remaining payload fraction when the hover began
    k: int = 0  # current waypoint
    hover: int = 0  # slots hovered at the current waypoint
    replans: int = 0
    home: bool = False  # flying home


class OraclePlanner:
    r"""Greedy hover-waypoint planner with the TRUE channel: a non-learned reference.

    Per mission (set up by :meth:`begin`, which :func:`ckmtool.evaluation.rollout` calls after each
    reset):

    1. **Cover.** Candidate hover points: a grid of ``spacing_m`` horizontally x ``n_altitudes``
       levels in the allowed volume. A point covers user ``i`` when ``P_max + G_i >= P_min +
       margin_db`` (world gain at the true position; the margin absorbs float rounding of the hover
       position). Greedy set cover: repeatedly take the point that covers the most not-yet-covered
       users, ties broken by the distance from the previously chosen point (home first). Users
       that no point covers with the margin are retried without it; users no point covers at all are
       left out (the mission then fails).
    2. **Tour.** Nearest neighbour from home, improved by 2-opt on the closed tour; each user is
       assigned to the first waypoint of the tour that covers it (waypoints left empty are dropped).
       Then, up to ``relocate_rounds`` times, each waypoint moves to the candidate that still covers
       its users at the least detour ``|prev - p| + |p - next|`` plus hover time (the slots its users
       need at ``p``, as metres at ``v_max``), and the tour is re-ordered and re-assigned.
    3. **Fly.** Straight at each waypoint: next speed ``V' = min(V + a_max dt, v_max,
       braking_speed(d - V dt))`` (``d``: distance left; the move of this slot is ``V dt``), so the UAV
       accelerates at full thrust, cruises at ``v_max`` and brakes at ``a_max`` to stop exactly on the
       waypoint. A waypoint whose users were all served on the way is skipped (also in mid-flight).
    4. **Hover** (speed 0) until the waypoint's users have their payload, at most ``max_hover_slots``.
       If users are left after the tour (hover timed out), re-plan from the current position for them
       (at most ``max_replans`` times).
    5. **Home** at full speed: home ``(0, 0, H_min)`` is the lower corner of the allowed volume, so
       the move that overshoots is clipped onto home and the UAV never needs to brake.

    Power action +1 (P_max) always. With ``knowledge="oracle"`` (belief = truth) every covered user
    is associated and served; with other knowledge the same trajectory is flown but the env decides
    association by its belief, so users may not be served (hover times out).

    **Belief mode** (``use_belief=True``): the planner knows only what the UAV knows. ``G_i`` in
    step 1 is the mission's knowledge predictor (``config.predictor.predict_gain_db``) at the
    REPORTED user positions -- the same belief the env associates with (``pec``: the median of its
    uncertainty samples, drawn with ``np.random.default_rng(belief_seed)`` per mission; the oracle
    predictor gets the world gain at the true positions, so ``knowledge="oracle"`` plans exactly as
    the default mode). Hover times in step 2 use the believed received power. A user that no point
    is believed to cover gets the candidate at the lowest altitude nearest (horizontally) to its
    reported position, so the mission still tries it. Delivery stays the env's (truth). When a hover
    times out, every user of the waypoint that received no bits there is marked as not covered by
    that point, so the re-plan (step 4) goes elsewhere; a user with no believed point left (and its
    fallback tried) is given up. After ``max_replans`` re-plans the UAV flies home (the episode then
    runs to ``T_max`` unless every user was served).

    ``predict(obs [n, D] or [D], deterministic=True)`` returns actions ``[n, 4]`` (or ``[4]``), row
    ``j`` for mission ``j`` of the last :meth:`begin`; it reads position, speed and remaining payload
    from the observation (the env's layout).

    Parameters
    ----------
    spacing_m : float
        Horizontal spacing of the candidate hover points. [m]
    n_altitudes : int
        Altitude levels of the candidate points (H_min .. H_max). [-]
    margin_db : float
        Coverage margin over P_min for choosing hover points. [dB]
    max_hover_slots : int
        Give up on a waypoint after hovering this long. [slots]
    max_replans : int
        Re-plans for users left after the tour. [-]
    relocate_rounds : int
        Rounds of waypoint relocation (0: the plain greedy cover). [-]
    use_belief : bool
        Plan from the knowledge predictor at the reported positions instead of the true channel. [-]
    belief_seed : int
        Seed of the generator handed to the predictor in belief mode (``pec`` samples). [-]
    """

    def __init__(
        self,
        spacing_m: float = 50.0,
        n_altitudes: int = 4,
        margin_db: float = 1.0,
        max_hover_slots: int = 20,
        max_replans: int = 2,
        relocate_rounds: int = 3,
        use_belief: bool = False,
        belief_seed: int = 0,
    ):
        self.spacing_m = float(spacing_m)
        self.n_altitudes = int(n_altitudes)
        self.margin_db = float(margin_db)
        self.max_hover_slots = int(max_hover_slots)
        self.max_replans = int(max_replans)
        self.relocate_rounds = int(relocate_rounds)
        self.use_belief = bool(use_belief)
        self.belief_seed = int(belief_seed)
        self.config = None
        self.points = np.zeros((0, 3))
        self.missions: list[_Mission] = []

    # ------------------------------------------------------------------ planning
    def begin(self, config, true_m, reported_m=None) -> None:
        """Plan the missions of a batch (called by ``rollout`` right after the reset).

        Parameters
        ----------
        config : MissionConfig
            The mission settings.
        true_m : array_like [n, U, 3] or [U, 3]
            True user positions of the ``n`` missions. [m]
        reported_m : array_like [n, U, 3] or [U, 3], optional
            Reported positions: unused by default (the oracle knows the truth); in belief mode the
            predictor's input (default: the true positions). [m]
        """
        true = np.asarray(true_m, dtype=float)
        if true.ndim == 2:
            true = true[None]
        reported = true if reported_m is None else np.asarray(reported_m, dtype=float).reshape(true.shape)
        self.config = config
        self.points, _ = candidate_grid(config, self.spacing_m, self.n_altitudes)
        world = _gain_db(config, self.points, true)  # [n, P, U] true gain
        self.missions = []
        for j, w in enumerate(world):
            gain = self._belief_db(config, w, reported[j]) if self.use_belief else w
            r = config.radio.p_max_dbm + gain
            covered = r >= config.radio.p_min_dbm + self.margin_db
            weak = ~covered.any(axis=0)  # retry without the margin
            covered[:, weak] = r[:, weak] >= config.radio.p_min_dbm
            m = _Mission(rx_dbm=r, covered=covered, coverable=covered.any(axis=0), waypoints=[], groups=[])
            if self.use_belief:
                m.fallback = self._fallback(config, reported[j])
                m.tried = np.zeros_like(covered)
                nowhere = np.flatnonzero(~m.coverable)
                covered[m.fallback[nowhere], nowhere] = True
                m.coverable[:] = True
            self._plan(m, config.home_m, m.coverable.copy())
            self.missions.append(m)

    def _belief_db(self, config, world_db: np.ndarray, reported_m: np.ndarray) -> np.ndarray:
        """Believed gain ``[P, U]`` of one mission: the knowledge predictor at the reported positions. [dB]"""
        p, u = world_db.shape
        uav = np.broadcast_to(self.points[:, None, :], (p, u, 3)).reshape(-1, 3)
        gu = np.broadcast_to(reported_m[None, :, :], (p, u, 3)).reshape(-1, 3)
        from ckmtool.knowledge import QueryContext

        rng = np.random.default_rng(self.belief_seed)
        ctx = QueryContext(cep_m=config.cep_m, rng=rng, truth_db=world_db.reshape(-1))
        out = config.predictor.predict_gain_db(uav, gu, ctx=ctx)
        return np.asarray(out, dtype=float).reshape(p, u)

    def _fallback(self, config, reported_m: np.ndarray) -> np.ndarray:
        """Per user, the lowest-altitude candidate nearest (horizontally) to its reported position. [U]"""
        low = np.flatnonzero(np.isclose(self.points[:, 2], self.points[:, 2].min()))
        d = np.linalg.norm(self.points[low, None, :2] - reported_m[None, :, :2], axis=2)  # [L, U]
        return low[np.argmin(d, axis=0)]

    def plan(self, config, true_m, reported_m=None) -> tuple[np.ndarray, list[np.ndarray]]:
        """The hover waypoints of one mission and the users each serves (no flying).

        Parameters
        ----------
        config : MissionConfig
            The mission settings.
        true_m : array_like [U, 3]
            True user positions. [m]
        reported_m : array_like [U, 3], optional
            Reported positions (belief mode only; default: the true ones). [m]

        Returns
        -------
        waypoints : ndarray [W, 3]
            Hover points in tour order. [m]
        groups : list of ndarray
            User indices assigned to each waypoint.
        """
        rep = None if reported_m is None else np.asarray(reported_m, dtype=float)[None]
        self.begin(config, np.asarray(true_m, dtype=float)[None], rep)
        m = self.missions[0]
        return np.array(m.waypoints).reshape(-1, 3), list(m.groups)

    def _plan(self, m: _Mission, start: np.ndarray, users: np.ndarray) -> None:
        """Greedy cover of ``users`` [U] bool from ``start``, tour-ordered, into ``m`` (resets progress)."""
        chosen, left, here = [], users.copy(), np.asarray(start, dtype=float)
        while left.any():
            gain = m.covered[:, left].sum(axis=1)
            best = gain.max()
            if best == 0:
                break
            ties = np.flatnonzero(gain == best)
            pick = ties[np.argmin(np.linalg.norm(self.points[ties] - here, axis=1))]
            chosen.append(pick)
            left &= ~m.covered[pick]
            here = self.points[pick]
        start = np.asarray(start, dtype=float)
        idx = [chosen[j] for j in _tour_order(self.points[chosen], start)]
        idx, groups = self._assign(m, idx, users)
        for _ in range(self.relocate_rounds):
            moved = False
            for k in range(len(idx)):  # move waypoint k to the cheapest point that still serves its group
                prev = start if k == 0 else self.points[idx[k - 1]]
                nxt = self.config.home_m if k == len(idx) - 1 else self.points[idx[k + 1]]
                ok = np.flatnonzero(m.covered[:, groups[k]].all(axis=1))
                cost = self._leg_cost(m, ok, groups[k], prev, nxt)
                best = int(np.argmin(cost))
                if (
                    ok[best] != idx[k]
                    and cost[best] < self._leg_cost(m, [idx[k]], groups[k], prev, nxt)[0] - 1e-6
                ):
                    idx[k], moved = int(ok[best]), True
            if not moved:
                break
            idx = [idx[j] for j in _tour_order(self.points[idx], start)]
            idx, groups = self._assign(m, idx, users)
        m.waypoints = [self.points[j] for j in idx]
        m.groups, m.idx, m.k, m.hover = groups, list(idx), 0, 0

    @staticmethod
    def _assign(m: _Mission, idx: list, users: np.ndarray) -> tuple[list, list]:
        """Each user to the first waypoint of the tour that covers it; waypoints left empty are dropped."""
        keep, groups, todo = [], [], users.copy()
        for j in idx:
            grp = np.flatnonzero(todo & m.covered[j])
            if len(grp):
                keep.append(j)
                groups.append(grp)
                todo[grp] = False
        return keep, groups

    def _leg_cost(self, m: _Mission, cand, group, prev, nxt) -> np.ndarray:
        """Detour ``|prev - p| + |p - next|`` plus the hover time at ``p`` as distance at ``v_max``. [m]"""
        kin, radio = self.config.kinematics, self.config.radio
        p = self.points[cand]
        detour = np.linalg.norm(p - prev, axis=1) + np.linalg.norm(p - nxt, axis=1)
        snr = dbm_to_watt(m.rx_dbm[np.ix_(cand, group)]) / radio.noise_w
        slots = np.ceil(radio.payload_bits / (radio.bandwidth_hz * np.log2(1.0 + snr) * kin.slot_s)).max(
            axis=1
        )
        return detour + slots * kin.v_max_mps * kin.slot_s

    # ------------------------------------------------------------------ acting
    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        """Actions for every mission of the batch (SB3-style signature).

        Parameters
        ----------
        obs : array_like [n, 6 + 6 U] or [6 + 6 U]
            Observations of the ``n`` missions of the last :meth:`begin`.
        state, episode_start
            Ignored (SB3 compatibility).
        deterministic : bool
            Ignored: the planner is deterministic.

        Returns
        -------
        actions : ndarray [n, 4] or [4]
            ``(a / a_max, theta / pi - 1, phi / (pi / 2), +1)`` in [-1, 1]. [-]
        state : None
        """
        if self.config is None:
            raise RuntimeError("OraclePlanner.predict before begin(config, true_m, reported_m)")
        obs = np.asarray(obs, dtype=float)
        single = obs.ndim == 1
        obs = obs.reshape(-1, obs.shape[-1])
        if len(obs) != len(self.missions):
            raise ValueError(f"got {len(obs)} observations for {len(self.missions)} planned missions")
        out = np.array([self._act(m, o) for m, o in zip(self.missions, obs, strict=True)], np.float32)
        return (out[0] if single else out), None

    def _act(self, m: _Mission, obs: np.ndarray) -> np.ndarray:
        c = self.config
        pos, speed = uav_state(obs, c)
        payload = obs[6 + 4 :: 6]  # remaining payload fraction per user
        left = payload > 0
        while not m.home:
            if m.k >= len(m.waypoints):
                rest = left & m.coverable
                if rest.any() and m.replans < self.max_replans:
                    m.replans += 1
                    self._plan(m, pos, rest)
                    if m.waypoints:
                        continue
                m.home = True
                break
            target = m.waypoints[m.k]
            if not left[m.groups[m.k]].any():  # served on the way: next waypoint
                m.k, m.hover = m.k + 1, 0
                continue
            if np.linalg.norm(target - pos) <= _ARRIVE_M and speed <= _ARRIVE_MPS:
                if m.hover == 0:
                    m.payload_at_arrival = payload.copy()
                if m.hover >= self.max_hover_slots:
                    if self.use_belief:
                        self._drop_failed(m, payload)
                    m.k, m.hover = m.k + 1, 0
                    continue
                m.hover += 1
                return HOVER_ACTION.copy()
            return self._steer(pos, speed, target, stop=True)
        return self._steer(pos, speed, c.home_m, stop=False)

    @staticmethod
    def _drop_failed(m: _Mission, payload: np.ndarray) -> None:
        """Belief mode, hover timed out: the waypoint no longer counts as covering its users that got no bits."""
        p = m.idx[m.k]
        grp = m.groups[m.k]
        failed = grp[(payload[grp] > 0) & (payload[grp] >= m.payload_at_arrival[grp])]
        m.tried[p, failed] = True
        m.covered[p, failed] = False
        for i in failed:
            if not m.covered[:, i].any():  # no believed point left: the fallback once, then give up
                fb = m.fallback[i]
                if m.tried[fb, i]:
                    m.coverable[i] = False
                else:
                    m.covered[fb, i] = True

    def _steer(self, pos, speed: float, target, *, stop: bool) -> np.ndarray:
        return steer_action(pos, speed, target, self.config.kinematics, stop=stop)


def steer_action(pos, speed: float, target, kin: Kinematics, *, stop: bool) -> np.ndarray:
    """Action ``[4]`` straight at ``target`` at full thrust; with ``stop``, the braking profile that ends
    at rest on it (next speed ``min(V + a_max dt, v_max, braking_speed(d - V dt))``). Power +1 (P_max)."""
    dv = kin.a_max_mps2 * kin.slot_s
    delta = np.asarray(target, dtype=float) - pos
    d = float(np.linalg.norm(delta))
    want = min(speed + dv, kin.v_max_mps)
    if stop:
        want = min(want, braking_speed_mps(max(d - speed * kin.slot_s, 0.0), kin))
    accel = np.clip((max(want, 0.0) - speed) / dv, -1.0, 1.0)
    if d < 1e-9:
        return np.array([accel, -1.0, 0.0, 1.0])
    theta = math.atan2(delta[1], delta[0]) % (2 * math.pi)
    phi = math.atan2(delta[2], math.hypot(delta[0], delta[1]))
    return np.array([accel, theta / math.pi - 1.0, phi / (math.pi / 2), 1.0])


def uav_state(obs: np.ndarray, config) -> tuple[np.ndarray, float]:
    """UAV position [m] and speed [m/s] decoded from an observation (the env's scaling)."""
    lx, ly, _ = config.scenario.size_m
    h_lo, h_hi = config.scenario.altitude_m
    pos = np.array([obs[0] * lx, obs[1] * ly, obs[2] * (h_hi - h_lo) + h_lo])
    return pos, float(obs[3]) * config.kinematics.v_max_mps


HOVER_ACTION = np.array([-1.0, -1.0, 0.0, 1.0])
"""Brake to rest (and stay), full power."""


class GreedyPolicy:
    r"""Nearest-user greedy policy from the observation alone: a second non-learned reference.

    Each slot, with the users in :func:`ckmtool.env.observation.priority_order`:

    * every payload delivered: fly home at full speed;
    * some waiting user is associated (``alpha_i = 1``) **and** has already received bits
      (``0 < eta_i < 1``): the link is real, hover (brake to rest) and transmit at P_max;
    * otherwise: fly at the reported horizontal position of the first user of the priority order
      (the nearest waiting user not associated, else the nearest associated one), at the current
      altitude, with the braking profile of :func:`steer_action`.

    The ``eta_i < 1`` test makes it robust to wrong beliefs without memory: the env associates and
    delivers in the same slot, so an associated user whose payload is still full was not reached
    (belief above, truth below P_min), and the UAV keeps flying towards it instead of hovering until
    ``T_max``. With the oracle, association implies delivery and the test changes nothing.

    It knows only what the observation shows (reported positions, the knowledge's association,
    payloads), so ``greedy-<knowledge>-cep<k>`` in ``ckmtool evaluate`` compares knowledge variants
    without PPO and without planning. Being a function of the observation, it is also the default
    expert of the imitation warm start (``ckmtool.imitation``): an MLP can copy it, unlike the
    :class:`OraclePlanner`, whose waypoints depend on the true channel the actor never sees.

    Parameters
    ----------
    config : MissionConfig, optional
        Mission settings for decoding the observation; :meth:`begin` (called by
        :func:`ckmtool.evaluation.rollout`) sets it too.
    """

    def __init__(self, config=None):
        self.config = config

    def begin(self, config, true_m=None, reported_m=None) -> None:
        """Store the mission settings (the layout itself is not used)."""
        self.config = config

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        """Actions ``[n, 4]`` (or ``[4]``) for observations ``[n, D]`` (or ``[D]``); SB3-style signature."""
        from ckmtool.env.observation import sort_users

        if self.config is None:
            raise RuntimeError("GreedyPolicy needs the mission config: GreedyPolicy(config) or begin(config)")
        obs = np.asarray(obs, dtype=float)
        single = obs.ndim == 1
        ordered = sort_users(obs.reshape(-1, obs.shape[-1]))
        out = np.array([self._act(o) for o in ordered], dtype=np.float32)
        return (out[0] if single else out), None

    def _act(self, obs: np.ndarray) -> np.ndarray:
        c = self.config
        pos, speed = uav_state(obs, c)
        users = obs[6:].reshape(-1, 6)
        waiting = users[:, 4] > 0
        if not waiting.any():
            return steer_action(pos, speed, c.home_m, c.kinematics, stop=False)
        if (waiting & (users[:, 3] > 0.5) & (users[:, 4] < 1.0)).any():
            return HOVER_ACTION.copy()  # an associated user is receiving: stay
        lx, ly, _ = c.scenario.size_m
        target = np.array([users[0, 0] * lx, users[0, 1] * ly, pos[2]])  # first of the priority order
        return steer_action(pos, speed, target, c.kinematics, stop=True)
