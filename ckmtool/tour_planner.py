r"""A near-optimal mission planner with the TRUE channel: visit order, serve points and flight searched together.

:class:`TourPlanner` plans each mission's whole flight before it starts and flies it open-loop
through the env, like :class:`ckmtool.planners.OraclePlanner` (whose plan it starts from and whose
re-planning it falls back on). Its time on a layout is therefore an upper bound on the optimum, and
with :func:`ckmtool.bounds.tour_bound` it certifies how far from the optimum any policy can be.

The flight model is the env's, slot by slot (:mod:`ckmtool.kinematics`: move with the CURRENT speed,
turn instantly, speed change at most ``a_max dt``, clipped to the allowed volume), and bits flow in
every slot in which the true received power clears P_min (FDMA: every user its own band, at P_max),
so delivery on the move is the rule and a stop is a choice. A plan is a list of waypoints, each
flown THROUGH at full speed, or braked for and hovered at for a number of slots or until its users
are served; a waypoint whose users are all served is skipped; then home (:func:`_step`, compiled,
the one flight model of the search and of the exact checks). The search
(:meth:`TourPlanner.plan_flight`):

1. **Starts**: the reference planner's plan (its hover points and groups, hovered at until served
   as the reference flies them, and flown through), and the node nearest home of each region that
   home does not cover, in a short tour.
2. **Local search** from each start (best improvement, all neighbours of a plan flown in one
   compiled batch): drop a waypoint, move one by 1, 2, 4 or 8 cells horizontally or one level
   vertically, swap two neighbours, one hover slot more or less, hover until served <-> fly through.
   **Cross-entropy search** over 1-4 flown-through waypoints (continuous), from subsets of the
   starts. The objective is the flown success slot (a plan that leaves bits undelivered costs
   ``T_max`` plus a penalty), ties broken by the distance flown.
3. The search prices the channel by trilinear interpolation (in dB) of the true received power on
   the bound's grid (:func:`ckmtool.bounds.grid_received_dbm`, the bound's own world call), with a
   margin; it runs once per margin of ``margins_db`` (0 dB: the fastest plans of the interpolated
   channel; 1 dB: plans with a reserve at the regions' edges, which the exact channel serves more
   often). The best ``exact_checks`` plans of each run and the reference's own plan are then flown
   with the exact world in one batch, and the fastest that succeeds is the plan (so it is never
   slower than the reference's plan as this flight model flies it). If none succeeds, the reference
   planner flies.

Flying: each slot the action steers from the observed position at the point the plan's move of
that slot heads for (its aim, before the volume's walls clip it; so a clipped move is flown as
planned) with the plan's thrust (closed loop on the position, so float rounding does not
accumulate). If the
plan ends with users left (it should not: the exact flight succeeded), the reference planner
re-plans from there.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from ckmtool.bounds import _gain_db, grid_received_dbm
from ckmtool.errors import UserError
from ckmtool.kinematics import heading_action
from ckmtool.planners import _ARRIVE_M, _ARRIVE_MPS, OraclePlanner, planned_actions

__all__ = ["DWELL_UNTIL_SERVED", "HOVER_UNTIL_SERVED", "FlightPlan", "TourPlanner", "simulate_flights"]

_FAIL_PENALTY = 10.0  # objective: slots charged per undelivered payload fraction of a failed plan
_FLOWN_WEIGHT = 1e-4  # objective: slots charged per metre flown (the tie-break between equal slots)


@dataclass(frozen=True)
class FlightPlan:
    """One mission's planned flight, slot by slot (``T`` slots)."""

    positions_m: np.ndarray
    """``[T, 3]`` planned position after the move of each slot. [m]"""
    aims_m: np.ndarray
    """``[T, 3]`` where each slot's move heads before the volume clips it: the flight steers at it,
    so a move that the volume's walls clip is flown as planned. [m]"""
    thrust: np.ndarray
    """``[T]`` planned thrust (the action's first entry, ``a / a_max``). [-]"""
    waypoints_m: np.ndarray
    """``[K, 3]`` the plan's waypoints. [m]"""
    hover_slots: np.ndarray
    """``[K]`` each waypoint's code (:func:`_step`): 0 flown through, ``h > 0`` dwelt at ``h`` slots,
    :data:`DWELL_UNTIL_SERVED` or :data:`HOVER_UNTIL_SERVED`. [-]"""
    success_slot: int
    """Slot at which the exact flight succeeds (``T``). [slots]"""


HOVER_UNTIL_SERVED = -1
"""``hover`` code of a waypoint braked for and hovered at until its group is served."""
DWELL_UNTIL_SERVED = -2
"""``hover`` code of a waypoint dwelt at (zig-zag at full speed) until its group is served."""


@njit(cache=True)
def _step(pos, speed, k, hovered, left, wps, nwp, hov, grp, low, high, home, kin):
    """One slot of a plan's flight (compiled; the env's order: action, move with the current speed,
    speed update). Returns ``(position [3], aim [3], speed, k, hovered, thrust)``: ``aim`` is where
    the move heads before the volume clips it (``position`` is ``aim`` clipped to the volume).

    Waypoint ``k``: skipped once every user of its group ``grp[k]`` is served (a group may be empty);
    then by ``hov[k]``: ``0`` flown through (done when closer than half this slot's move); ``h > 0``
    a dwell at full speed: once reached, ``h`` more slots headed back at it (the UAV zig-zags across
    it, turning instantly, toward the next target when it is on it, and leaves at full speed); :data:`DWELL_UNTIL_SERVED` the same until its
    group is served; :data:`HOVER_UNTIL_SERVED` braked for and hovered at until its group is served
    (as :class:`~ckmtool.planners.OraclePlanner` does). Dwells and hovers last at most ``kin[4]``
    slots. After the last waypoint: home at full speed.
    ``kin = (dt, a_max, v_max, home_radius, max_hover)``.
    """
    dt, a_max, vmax, max_hover = kin[0], kin[1], kin[2], kin[4]
    dv = a_max * dt
    while k < nwp:
        served = False
        for u in range(grp.shape[1]):
            if grp[k, u]:
                served = True
                break
        if served:  # a group: skipped when all of it is served
            for u in range(grp.shape[1]):
                if grp[k, u] and left[u] > 0:
                    served = False
                    break
        if served:
            k += 1
            hovered = 0
            continue
        mode = hov[k]
        if mode == HOVER_UNTIL_SERVED:
            break
        near = np.sqrt(np.sum((wps[k] - pos) ** 2)) <= 0.5 * speed * dt + 1e-9
        if mode == 0:
            if near:
                k += 1
                continue
            break
        if hovered > 0 or near:  # a dwell: reached, then headed back at it slot after slot
            limit = mode if mode > 0 else max_hover
            if hovered >= min(limit, max_hover):
                k += 1
                hovered = 0
                continue
            hovered += 1
        break
    if k < nwp:
        target = wps[k]
        stop = hov[k] == HOVER_UNTIL_SERVED
    else:
        target = home
        stop = False
    delta = target - pos
    d = np.sqrt(np.sum(delta**2))
    want = min(speed + dv, vmax)
    if stop:  # kinematics.braking_speed_mps(d - V dt)
        r = max(d - speed * dt, 0.0) / dt
        kk = 0
        while True:
            v = (r + dv * kk * (kk + 1) / 2) / (kk + 1)
            if v <= (kk + 1) * dv:
                break
            kk += 1
        want = min(want, v)
    arrived = stop and d <= _ARRIVE_M and speed <= _ARRIVE_MPS
    thrust = -1.0 if arrived else min(max((max(want, 0.0) - speed) / dv, -1.0), 1.0)
    if d <= 1e-9 and not arrived:  # on the target (a dwell): head for the next one, else +x
        delta = (wps[k + 1] if k + 1 < nwp else home) - pos
        d = np.sqrt(np.sum(delta**2))
    new = np.empty(3)
    aim = np.empty(3)
    for a in range(3):
        e = delta[a] / d if (d > 1e-9 and not arrived) else (1.0 if a == 0 else 0.0)
        aim[a] = pos[a] + speed * dt * e
        new[a] = min(max(aim[a], low[a]), high[a])
    speed = min(max(speed + thrust * a_max * dt, 0.0), vmax)
    if arrived:
        hovered += 1
        if hovered >= max_hover:
            k += 1
            hovered = 0
    return new, aim, speed, k, hovered, thrust


@njit(cache=True)
def _deliver(left, rx_dbm, radio):
    """Bits of one slot at received powers ``rx_dbm [U]`` (at P_max) taken off ``left [U]`` in place;
    True when every user is served. ``radio = (payload, bandwidth, noise_w, p_min_dbm, margin_db, dt)``:
    bits flow at ``rx >= P_min + margin`` and count at ``rx - margin``."""
    bw, noise_w, p_min, margin, dt = radio[1], radio[2], radio[3], radio[4], radio[5]
    done = True
    for u in range(left.shape[0]):
        if left[u] > 0:
            if rx_dbm[u] >= p_min + margin:
                rx_w = 10.0 ** ((rx_dbm[u] - margin - 30.0) / 10.0)
                left[u] = max(left[u] - bw * np.log2(1.0 + rx_w / noise_w) * dt, 0.0)
            if left[u] > 0:
                done = False
    return done


def _kin(config, max_hover: int) -> np.ndarray:
    kin = config.kinematics
    return np.array([kin.slot_s, kin.a_max_mps2, kin.v_max_mps, config.home_radius_m, float(max_hover)])


def _radio(config, margin_db: float) -> np.ndarray:
    r = config.radio
    return np.array(
        [r.payload_bits, r.bandwidth_hz, r.noise_w, r.p_min_dbm, margin_db, config.kinematics.slot_s]
    )


def _plan_arrays(waypoints, n_waypoints, hover, groups, n_users):
    wps = np.ascontiguousarray(waypoints, dtype=float)
    c_n, k_n = wps.shape[:2]
    grp = (
        np.zeros((c_n, k_n, n_users), dtype=np.bool_)
        if groups is None
        else np.asarray(groups, dtype=np.bool_)
    )
    return (
        wps,
        np.asarray(n_waypoints, dtype=np.int64).reshape(c_n),
        np.ascontiguousarray(hover, dtype=np.int64).reshape(c_n, k_n),
        np.ascontiguousarray(grp),
    )


def _stack_plans(plans, n_users: int):
    """Plans ``[(waypoints [K, 3], hover [K], groups [K] of [U] bool)]`` of any lengths as the arrays of
    :func:`simulate_flights`: ``(waypoints [C, K_max, 3], n_waypoints [C], hover [C, K_max], groups
    [C, K_max, U])``, zero past each plan's end."""
    k_max = max(1, max(len(w) for w, _, _ in plans))
    wps = np.zeros((len(plans), k_max, 3))
    hov = np.zeros((len(plans), k_max), dtype=int)
    grp = np.zeros((len(plans), k_max, n_users), dtype=bool)
    nwp = np.array([len(w) for w, _, _ in plans], dtype=int)
    for i, (w, h, g) in enumerate(plans):
        if len(w):
            wps[i, : len(w)], hov[i, : len(w)] = w, h
            grp[i, : len(w)] = np.array(g, dtype=bool).reshape(len(w), n_users)
    return wps, nwp, hov, grp


def simulate_flights(
    config,
    waypoints,
    n_waypoints,
    hover,
    rx_dbm_fn,
    *,
    groups=None,
    margin_db=0.0,
    max_hover=20,
    record=False,
):
    """Fly ``C`` plans through the env's kinematics and delivery rule, one slot at a time (:func:`_step`).

    Parameters
    ----------
    config : MissionConfig
        Mission (kinematics, radio, home, volume, ``t_max_slots``).
    waypoints : ndarray [C, K, 3]
        Waypoints of each plan (rows past ``n_waypoints`` are ignored). [m]
    n_waypoints : ndarray [C]
        Waypoints used per plan. [-]
    hover : ndarray [C, K]
        Per waypoint (:func:`_step`): 0 flown through, ``h > 0`` dwelt at ``h`` slots at full speed,
        :data:`DWELL_UNTIL_SERVED` dwelt at and :data:`HOVER_UNTIL_SERVED` hovered at until its
        group is served (at most ``max_hover``). [slots]
    rx_dbm_fn : callable
        ``position [1, 3] -> received power at P_max [1, U]`` (the true channel). [dBm]
    groups : ndarray [C, K, U] bool, optional
        Users of each waypoint: it is skipped once they are all served (default: none).
    margin_db : float
        Bits flow only at ``rx >= P_min + margin`` and are counted at ``rx - margin``. [dB]
    max_hover : int
        Cap of a hover until served. [slots]
    record : bool
        Also return each plan's positions and thrust per slot.

    Returns
    -------
    success : ndarray [C]
        Slot of success, ``inf`` where the plan does not succeed within ``t_max_slots``. [slots]
    flown_m : ndarray [C]
        Distance flown up to success (or the end). [m]
    left : ndarray [C]
        Undelivered payload at the end, summed over users as a fraction of one payload. [-]
    trace : list of (positions [T, 3], thrust [T], aims [T, 3]) per plan, or None
        ``aims``: where each slot's move heads before the volume clips it (:func:`_step`).
    """
    n_users = config.n_users
    wps, nwp, hov, grp = _plan_arrays(waypoints, n_waypoints, hover, groups, n_users)
    kin, radio = _kin(config, max_hover), _radio(config, margin_db)
    low, high = np.asarray(config.low_m, dtype=float), np.asarray(config.high_m, dtype=float)
    home = np.asarray(config.home_m, dtype=float)
    payload = float(config.radio.payload_bits)
    c_n = len(wps)
    success, flown, left_out = np.full(c_n, np.inf), np.zeros(c_n), np.zeros(c_n)
    pos = np.tile(home, (c_n, 1))
    speed, k, hovered = np.zeros(c_n), np.zeros(c_n, dtype=np.int64), np.zeros(c_n, dtype=np.int64)
    left = np.full((c_n, n_users), payload)
    trace_pos, trace_aim, trace_thrust = ([[] for _ in range(c_n)] for _ in range(3))
    active = np.ones(c_n, dtype=bool)
    for t in range(config.kinematics.t_max_slots):
        rows = np.flatnonzero(active)
        if not len(rows):
            break
        for c in rows:  # every active plan moves, then ONE channel call for all of them
            new, aim, speed[c], k[c], hovered[c], thrust = _step(
                pos[c],
                speed[c],
                k[c],
                hovered[c],
                left[c],
                wps[c],
                nwp[c],
                hov[c],
                grp[c],
                low,
                high,
                home,
                kin,
            )
            flown[c] += float(np.sqrt(np.sum((new - pos[c]) ** 2)))
            pos[c] = new
            trace_pos[c].append(new)
            trace_aim[c].append(aim)
            trace_thrust[c].append(thrust)
        rx = np.asarray(rx_dbm_fn(pos[rows]), dtype=float).reshape(len(rows), n_users)
        for i, c in enumerate(rows):
            done = _deliver(left[c], rx[i], radio)
            if done and np.sqrt(np.sum((pos[c] - home) ** 2)) <= config.home_radius_m:
                success[c] = t + 1
                active[c] = False
    left_out[:] = left.sum(axis=1) / payload
    traces = [
        (np.array(p).reshape(-1, 3), np.array(h), np.array(a).reshape(-1, 3))
        for p, h, a in zip(trace_pos, trace_thrust, trace_aim, strict=True)
    ]
    return success, flown, left_out, (traces if record else None)


@njit(cache=True)
def _grid_rx_all(grid, lo, step, n, pos, out):
    """Trilinear interpolation of ``grid [nx, ny, nz, U]`` at ``pos [3]`` for every user, into ``out [U]``."""
    i0 = np.empty(3, np.int64)
    w = np.empty(3)
    for a in range(3):
        f = (pos[a] - lo[a]) / step[a]
        i = min(max(int(np.floor(f)), 0), max(n[a] - 2, 0))
        i0[a] = i
        w[a] = min(max(f - i, 0.0), 1.0)
    out[:] = 0.0
    for corner in range(8):
        wt = 1.0
        for a in range(3):
            b = (corner >> a) & 1
            wt *= w[a] if b else 1.0 - w[a]
        ix = min(i0[0] + (corner & 1), n[0] - 1)
        iy = min(i0[1] + ((corner >> 1) & 1), n[1] - 1)
        iz = min(i0[2] + ((corner >> 2) & 1), n[2] - 1)
        for u in range(out.shape[0]):
            out[u] += wt * grid[ix, iy, iz, u]


@njit(cache=True)
def _fly_grid(wps, nwp, hov, grp, grid, lo, step, n, low, high, home, kin, radio, payload, t_max):
    """:func:`simulate_flights` of every plan on the interpolated channel, compiled: ``(success, flown, left)``."""
    c_n = wps.shape[0]
    n_users = grid.shape[3]
    success = np.full(c_n, np.inf)
    flown = np.zeros(c_n)
    left_out = np.zeros(c_n)
    left = np.empty(n_users)
    rx = np.empty(n_users)
    for c in range(c_n):
        pos = home.copy()
        speed, k, hovered = 0.0, 0, 0
        left[:] = payload
        for t in range(t_max):
            new, _, speed, k, hovered, _ = _step(
                pos, speed, k, hovered, left, wps[c], nwp[c], hov[c], grp[c], low, high, home, kin
            )
            flown[c] += np.sqrt(np.sum((new - pos) ** 2))
            pos = new
            _grid_rx_all(grid, lo, step, n, pos, rx)
            done = _deliver(left, rx, radio)
            if done and np.sqrt(np.sum((pos - home) ** 2)) <= kin[3]:
                success[c] = t + 1
                break
        left_out[c] = np.sum(left) / payload
    return success, flown, left_out


class _GridChannel:
    """Received power at P_max of every user, trilinear in dB between the nodes of a regular grid."""

    def __init__(self, axes: list[np.ndarray], rx_dbm: np.ndarray):
        self.lo = np.array([a[0] for a in axes])
        self.step = np.array([a[1] - a[0] if len(a) > 1 else 1.0 for a in axes])
        self.n = np.array([len(a) for a in axes])
        self.grid = np.ascontiguousarray(rx_dbm.reshape(*self.n, -1))  # [nx, ny, nz, U]

    def fly(self, config, wps, nwp, hov, margin_db: float, groups=None, max_hover: int = 20, t_limit=None):
        """:func:`simulate_flights` of ``C`` plans on this channel, compiled: ``(success, flown, left)``.

        ``t_limit``: slots flown at most (default ``T_max``); a plan not done by then counts as failed,
        with the payload left at that slot."""
        wps, nwp, hov, grp = _plan_arrays(wps, nwp, hov, groups, self.grid.shape[3])
        return _fly_grid(
            wps,
            nwp,
            hov,
            grp,
            self.grid,
            self.lo,
            self.step,
            self.n.astype(np.int64),
            np.asarray(config.low_m, dtype=float),
            np.asarray(config.high_m, dtype=float),
            np.asarray(config.home_m, dtype=float),
            _kin(config, max_hover),
            _radio(config, margin_db),
            float(config.radio.payload_bits),
            int(
                config.kinematics.t_max_slots
                if t_limit is None
                else min(t_limit, config.kinematics.t_max_slots)
            ),
        )

    def __call__(self, pos: np.ndarray) -> np.ndarray:
        """Received power ``[C, U]`` at positions ``[C, 3]`` (the compiled interpolation). [dBm]"""
        pos = np.asarray(pos, dtype=float).reshape(-1, 3)
        out = np.empty((len(pos), self.grid.shape[3]))
        n = self.n.astype(np.int64)
        for i, p in enumerate(pos):
            _grid_rx_all(self.grid, self.lo, self.step, n, p, out[i])
        return out


class TourPlanner:
    r"""Near-optimal planner with the TRUE channel: the flight searched as a whole (module docstring).

    A policy for :func:`ckmtool.evaluation.rollout` (it learns the layouts through ``begin``); its
    flight time is an upper bound on the layout's optimum.

    Parameters
    ----------
    spacing_m : float
        Horizontal spacing of the grid of waypoints and of the interpolated channel. [m]
    altitude_step_m : float
        Vertical spacing of that grid. [m]
    margins_db : tuple of float
        The search's margins on the interpolated received power (delivery at ``P_min + margin``,
        bits at ``rx - margin``): the whole search runs once per margin and the best plans of every
        run are flown exactly. A margin of 0 finds the fastest plans of the interpolated channel,
        some of which the exact channel does not serve; a margin of 1 dB finds plans that keep a
        reserve at the regions' edges. [dB]
    max_rounds : int
        Rounds of best-improvement local search per start. [-]
    population, cem_rounds : int
        Plans per round and rounds of the cross-entropy search per start. [-]
    exact_checks : int
        Plans per margin (best by the search's score) flown with the exact world, in one batch; the
        fastest that succeeds is the plan (the reference's own plan is always flown too). [-]
    reference : OraclePlanner, optional
        The planner whose plan starts the search and that is flown when no plan succeeds
        (default: ``OraclePlanner()``).
    """

    def __init__(
        self,
        spacing_m: float = 25.0,
        altitude_step_m: float = 50.0,
        margins_db: tuple[float, ...] = (0.0, 1.0),
        max_rounds: int = 40,
        population: int = 64,
        cem_rounds: int = 6,
        exact_checks: int = 6,
        reference: OraclePlanner | None = None,
    ):
        self.spacing_m = float(spacing_m)
        self.altitude_step_m = float(altitude_step_m)
        self.margins_db = tuple(float(m) for m in margins_db)
        if not self.margins_db or min(self.margins_db) < 0:
            raise UserError(f"margins_db must be one or more margins >= 0 dB, got {margins_db!r}")
        self.max_rounds = int(max_rounds)
        self.population = int(population)
        self.cem_rounds = int(cem_rounds)
        self.exact_checks = int(exact_checks)
        self.reference = reference or OraclePlanner()
        self.config = None
        self.plans: list[FlightPlan | None] = []
        self._t = 0
        self._fallback: list[bool] = []
        self.planning_s = 0.0
        """Wall time of the last :meth:`begin` (the reference's plan and the search of every mission). [s]"""

    # ------------------------------------------------------------------ planning
    def begin(self, config, true_m, reported_m=None) -> None:
        """Plan the missions of a batch (called by ``rollout`` right after the reset).

        Parameters
        ----------
        config : MissionConfig
            The mission settings (the planner knows the true channel).
        true_m : array_like [n, U, 3] or [U, 3]
            True user positions. [m]
        reported_m : array_like, optional
            Unused (the planner knows the truth).
        """
        true = np.asarray(true_m, dtype=float)
        if true.ndim == 2:
            true = true[None]
        self.config = config
        start = time.perf_counter()
        self.reference.begin(config, true)
        self.plans = [self.plan_flight(config, lay, self.reference.missions[j]) for j, lay in enumerate(true)]
        self.planning_s = time.perf_counter() - start
        self._fallback = [p is None for p in self.plans]
        self._t = 0

    def plan_flight(self, config, true_m, reference_mission=None) -> FlightPlan | None:
        """Search one mission's flight (module docstring); ``None`` when no plan succeeds exactly.

        Parameters
        ----------
        config : MissionConfig
            The mission settings.
        true_m : ndarray [U, 3]
            True user positions. [m]
        reference_mission : optional
            The reference planner's plan of this mission (default: planned here).

        Returns
        -------
        FlightPlan or None
        """
        true = np.asarray(true_m, dtype=float).reshape(-1, 3)
        if reference_mission is None:
            self.reference.begin(config, true[None])
            reference_mission = self.reference.missions[0]
        pts, _, rx = grid_received_dbm(config, true, self.spacing_m, altitude_step_m=self.altitude_step_m)
        axes = [np.unique(pts[:, d]) for d in range(3)]
        channel = _GridChannel(axes, rx)
        shape = np.array([len(a) for a in axes])

        def snap(p):
            return np.clip(np.rint((np.asarray(p) - channel.lo) / channel.step).astype(int), 0, shape - 1)

        n_users = len(true)
        ref_nodes = [tuple(snap(w)) for w in reference_mission.waypoints]
        ref_groups = [np.isin(np.arange(n_users), g) for g in reference_mission.groups]
        until_served = [HOVER_UNTIL_SERVED] * len(ref_nodes)
        # the reference's own plan, exactly (hover until served, as the reference flies it)
        reference_plan = (
            np.array(reference_mission.waypoints, dtype=float).reshape(-1, 3),
            until_served,
            ref_groups,
        )
        candidates = {}  # (waypoints, hover) -> (waypoints, hover, groups): the plans flown exactly
        for margin in self.margins_db:
            starts = [(ref_nodes, until_served, ref_groups), (ref_nodes, [0] * len(ref_nodes), ref_groups)]
            far = self._far_start(config, pts, rx, snap, margin)
            if far:
                none = [np.zeros(n_users, dtype=bool)] * len(far)
                starts.append((far, [0] * len(far), none))
                starts.append((far, [2] * len(far), none))  # two dwell slots at each: ~3 slots in reach
            found = []
            for nodes, hov, grps in starts:
                for score, n, h, g in self._search(
                    config, channel, axes, shape, list(nodes), list(hov), list(grps), margin
                ):
                    found.append((score, self._positions(axes, n), h, g))
            for score, wps, hov in self._cem(
                config, channel, [self._positions(axes, n) for n, _, _ in starts], margin
            ):
                found.append((score, wps, list(hov), [np.zeros(n_users, dtype=bool)] * len(wps)))
            found.sort(key=lambda f: f[0])
            kept = 0
            for _score, wps, hov, grps in found:  # the best few of this margin's search
                key = (wps.round(6).tobytes(), tuple(hov))
                if key not in candidates:
                    candidates[key] = (wps, hov, grps)
                    kept += 1
                if kept >= self.exact_checks:
                    break
        key = (reference_plan[0].round(6).tobytes(), tuple(until_served))
        candidates.setdefault(key, reference_plan)
        plans = list(candidates.values())
        wps, nwp, hov, grp = _stack_plans(plans, n_users)
        t, _flown, _left, trace = simulate_flights(
            config,
            wps,
            nwp,
            hov,
            _ExactChannel(config, true),
            groups=grp,
            max_hover=self.reference.max_hover_slots,
            record=True,
        )
        if not np.isfinite(t).any():
            return None
        i = int(np.argmin(t))  # the fastest that succeeds (the first of equals: the search's order)
        n = int(t[i])
        w, h, _ = plans[i]
        return FlightPlan(
            positions_m=trace[i][0][:n],
            aims_m=trace[i][2][:n],
            thrust=trace[i][1][:n],
            waypoints_m=w,
            hover_slots=np.array(h, dtype=int),
            success_slot=n,
        )

    def _cem(self, config, channel, starts_m, margin_db: float, rng_seed: int = 0):
        """Cross-entropy search over flown-through waypoints (continuous), K = 1 .. 4 and each start's K.

        Returns ``[(score, waypoints [K, 3], hover [K])]`` of each run's best plan.
        """
        rng = np.random.default_rng(rng_seed)
        lo, hi = np.asarray(config.low_m, float), np.asarray(config.high_m, float)
        pop, elite = self.population, max(2, self.population // 8)
        out = []
        inits = []
        for st in starts_m:
            if len(st):
                inits.append(st)
                for kk in range(1, min(4, len(st)) + 1):  # evenly spaced subsets of the start's tour
                    idx = np.unique(np.linspace(0, len(st) - 1, kk).round().astype(int))
                    inits.append(st[idx])
        seen = set()
        for init in inits:
            key = init.round(3).tobytes()
            if key in seen:
                continue
            seen.add(key)
            kk = len(init)
            mean, std = init.astype(float).copy(), np.broadcast_to([120.0, 120.0, 100.0], init.shape).copy()
            best = (np.inf, init, np.zeros(kk, dtype=int))
            for _ in range(self.cem_rounds):
                cand = np.clip(mean[None] + std[None] * rng.standard_normal((pop, kk, 3)), lo, hi)
                cand[0] = mean
                score = self._score_m(config, channel, cand, margin_db)
                top = np.argsort(score)[:elite]
                if score[top[0]] < best[0]:
                    best = (float(score[top[0]]), cand[top[0]].copy(), np.zeros(kk, dtype=int))
                mean = cand[top].mean(axis=0)
                std = np.maximum(cand[top].std(axis=0), 5.0)
            out.append(best)
        return out

    def _score_m(self, config, channel, wps, margin_db: float):
        """Objective of flown-through plans ``[C, K, 3]`` (see :meth:`_fly_score`)."""
        c_n, kk = wps.shape[:2]
        return self._fly_score(
            config, channel, wps, np.full(c_n, kk), np.zeros((c_n, kk), dtype=int), margin_db
        )

    def _fly_score(
        self, config, channel, wps, nwp, hov, margin_db: float, groups=None, t_limit=None
    ) -> np.ndarray:
        """The search's objective of ``C`` plans flown on ``channel``: the success slot (a plan that
        leaves bits undelivered: ``T_max`` plus a penalty per payload left), ties broken by the
        distance flown (:data:`_FLOWN_WEIGHT` per metre: less than a slot while ``v_max dt T_max < 10 km``). With
        ``t_limit`` a plan not done by that slot scores as a failure (its payload left at that slot):
        the local search passes its best plan's slot, so only the candidates that can replace it are
        flown to the end. [slots, C]"""
        t, flown, left = channel.fly(
            config,
            wps,
            nwp,
            hov,
            margin_db,
            groups=groups,
            max_hover=self.reference.max_hover_slots,
            t_limit=t_limit,
        )
        base = np.where(np.isfinite(t), t, config.kinematics.t_max_slots + _FAIL_PENALTY * left)
        return base + _FLOWN_WEIGHT * flown

    def _far_start(self, config, pts, rx, snap, margin_db: float) -> list:
        """Flown-through start: the node nearest home of each user's region that home does not cover,
        in a short tour (nearest neighbour + 2-opt)."""
        from ckmtool.planners import _tour_order

        covered = rx >= config.radio.p_min_dbm + margin_db
        d_home = np.linalg.norm(pts - config.home_m, axis=1)
        near_home = d_home <= 2 * config.kinematics.v_max_mps * config.kinematics.slot_s
        far = [i for i in range(rx.shape[1]) if covered[:, i].any() and not (covered[:, i] & near_home).any()]
        if not far:
            return []
        picks = np.array([pts[np.argmin(np.where(covered[:, i], d_home, np.inf))] for i in far])
        order = _tour_order(picks, np.asarray(config.home_m, dtype=float))
        return [tuple(snap(picks[j])) for j in order]

    @staticmethod
    def _positions(axes, nodes) -> np.ndarray:
        return np.array([[axes[d][n[d]] for d in range(3)] for n in nodes], dtype=float).reshape(-1, 3)

    def _score(self, config, channel, axes, cands, margin_db: float, t_limit=None):
        """Objective of candidate plans ``[(nodes, hover, groups)]`` (see :meth:`_fly_score`)."""
        plans = [(self._positions(axes, nodes), h, g) for nodes, h, g in cands]
        wps, nwp, hov, grp = _stack_plans(plans, channel.grid.shape[3])
        return self._fly_score(config, channel, wps, nwp, hov, margin_db, grp, t_limit)

    def _search(self, config, channel, axes, shape, nodes, hov, grps, margin_db: float):
        """Best-improvement local search from one start; ``[(score, nodes, hover, groups)]`` of the path taken.

        Moves: drop a waypoint; move one by 1, 2, 4 or 8 cells horizontally or 1 vertically; swap two
        neighbours; one dwell slot more or less; fly through <-> dwell or hover until served.
        """
        best = self._score(config, channel, axes, [(nodes, hov, grps)], margin_db)[0]
        # a candidate replaces the best only if it succeeds by the best's slot when the distance
        # flown adds less than a slot to any flight, so then flights stop there once the best succeeds
        kin = config.kinematics
        can_cut = _FLOWN_WEIGHT * kin.v_max_mps * kin.slot_s * kin.t_max_slots < 1.0
        visited = [(best, list(nodes), list(hov), list(grps))]
        moves = [(a, s) for a in (0, 1) for s in (1, -1, 2, -2, 4, -4, 8, -8)] + [(2, 1), (2, -1)]
        for _ in range(self.max_rounds):
            cands = []
            for i in range(len(nodes)):
                cands.append((nodes[:i] + nodes[i + 1 :], hov[:i] + hov[i + 1 :], grps[:i] + grps[i + 1 :]))
                for axis, step in moves:
                    n = list(nodes[i])
                    n[axis] += step
                    if 0 <= n[axis] < shape[axis]:
                        cands.append((nodes[:i] + [tuple(n)] + nodes[i + 1 :], list(hov), list(grps)))
                if i + 1 < len(nodes):
                    order = list(range(len(nodes)))
                    order[i], order[i + 1] = order[i + 1], order[i]
                    cands.append(
                        ([nodes[j] for j in order], [hov[j] for j in order], [grps[j] for j in order])
                    )
                for h in {hov[i] + 1, hov[i] - 1, 0, HOVER_UNTIL_SERVED, DWELL_UNTIL_SERVED} - {hov[i]}:
                    if (h >= 0 and hov[i] >= 0) or (
                        h in (0, HOVER_UNTIL_SERVED, DWELL_UNTIL_SERVED) and grps[i].any()
                    ):
                        h2 = list(hov)
                        h2[i] = h
                        cands.append((list(nodes), h2, list(grps)))
            if not cands:
                break
            cut = can_cut and best < kin.t_max_slots
            scores = self._score(config, channel, axes, cands, margin_db, int(best) if cut else None)
            j = int(np.argmin(scores))
            if scores[j] >= best - 1e-9:
                break
            best = float(scores[j])
            nodes, hov, grps = [tuple(x) for x in cands[j][0]], list(cands[j][1]), list(cands[j][2])
            visited.append((best, list(nodes), list(hov), list(grps)))
        return visited

    # ------------------------------------------------------------------ acting
    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        """Actions for every mission of the batch (SB3-style signature; see :class:`OraclePlanner`)."""
        t, self._t = self._t, self._t + 1
        return planned_actions(self, obs, len(self.plans), lambda j, o: self._act(j, o, t))

    def _act(self, j: int, obs: np.ndarray, t: int) -> np.ndarray:
        """Mission ``j``'s action at slot ``t``: steer at the plan's next position with its thrust."""
        plan = self.plans[j]
        if not self._fallback[j] and t >= len(plan.thrust):
            self._fallback[j] = True  # the plan ran out: the reference re-plans from here
            m = self.reference.missions[j]
            m.waypoints, m.groups, m.idx, m.k, m.replans = [], [], [], 0, 0
        if self._fallback[j]:
            return self.reference._act(self.reference.missions[j], obs)
        pos, _ = self.config.obs_layout.uav_state(obs, self.config)
        return heading_action(plan.aims_m[t] - pos, float(plan.thrust[t]), min_norm_m=1e-6)


class _ExactChannel:
    """Received power at P_max from the world model at the true positions (one world call per slot)."""

    def __init__(self, config, true_m):
        self.config, self.true = config, np.asarray(true_m, dtype=float)

    def __call__(self, pos: np.ndarray) -> np.ndarray:
        return self.config.radio.p_max_dbm + _gain_db(self.config, np.asarray(pos, dtype=float), self.true)
