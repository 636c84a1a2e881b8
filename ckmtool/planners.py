r"""Non-learned references for the UAV mission: an oracle waypoint planner and a greedy policy.

The planner knows the TRUE channel (:func:`ckmtool.channel.world_gain_db` at the true user positions)
and both know the env's discrete kinematics (:mod:`ckmtool.kinematics`: the UAV moves with the
CURRENT speed and can turn instantly); both read the observation through
:class:`ckmtool.env.spaces.ObsLayout` and write actions through :class:`ckmtool.env.spaces.ActionCodec`.

* :class:`OraclePlanner` -- greedy hover waypoints that cover every user, a short tour from home,
  full-speed flight with a braking profile, hover until the waypoint's users are served, then home.
  A policy for :func:`ckmtool.evaluation.rollout` (it learns the layouts through ``begin``).
* :class:`GreedyPolicy` -- from the observation alone: hover while an associated user is receiving,
  else fly at the nearest waiting one; home when done. With link feedback in the observation it
  delivers on the move, flying on to the next user while bits flow (no livelock on a wrong belief).

Re-exported for existing imports: :func:`~ckmtool.bounds.lower_bound_s`,
:func:`~ckmtool.bounds.lower_bound`, :class:`~ckmtool.bounds.LowerBound`,
:func:`~ckmtool.bounds.candidate_grid` (the completion-time lower bound, :mod:`ckmtool.bounds`);
:func:`~ckmtool.kinematics.max_distance_m`, :func:`~ckmtool.kinematics.min_slots`,
:func:`~ckmtool.kinematics.stopping_distance_m`, :func:`~ckmtool.kinematics.braking_speed_mps`,
:func:`~ckmtool.kinematics.steer_action` (:mod:`ckmtool.kinematics`); ``HOVER_ACTION``
(:mod:`ckmtool.env.spaces`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ckmtool.bounds import LowerBound, _gain_db, candidate_grid, lower_bound, lower_bound_s
from ckmtool.env.spaces import HOVER_ACTION, ObsLayout
from ckmtool.errors import UserError
from ckmtool.kinematics import braking_speed_mps, max_distance_m, min_slots, steer_action, stopping_distance_m
from ckmtool.units import dbm_to_watt

# The lower bound (ckmtool.bounds) and the kinematics (ckmtool.kinematics) are re-exported here.
__all__ = [
    "OraclePlanner",
    "GreedyPolicy",
    "steer_action",
    "HOVER_ACTION",
    "LowerBound",
    "lower_bound",
    "lower_bound_s",
    "max_distance_m",
    "min_slots",
    "stopping_distance_m",
    "braking_speed_mps",
    "candidate_grid",
]
_ARRIVE_M = 0.5  # at a waypoint when closer than this ...
_ARRIVE_MPS = 0.5  # ... and slower than this


# ---------------------------------------------------------------------------------------- planner
def planned_actions(planner, obs, n_missions: int, act) -> tuple[np.ndarray, None]:
    """The ``predict`` of a planner that planned ``n_missions`` in ``begin``: ``act(j, obs_j) -> [4]``
    for each row of ``obs [n, D]`` (or ``[D]``); returns ``(actions [n, 4] or [4] float32, None)``."""
    if planner.config is None:
        raise RuntimeError(f"{type(planner).__name__}.predict before begin(config, true_m, reported_m)")
    obs = np.asarray(obs, dtype=float)
    single = obs.ndim == 1
    obs = obs.reshape(-1, obs.shape[-1])
    if len(obs) != n_missions:
        raise UserError(f"got {len(obs)} observations for {n_missions} planned missions")
    out = np.array([act(j, o) for j, o in enumerate(obs)], np.float32).reshape(len(obs), -1)
    return (out[0] if single else out), None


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
    idle: int = 0  # link feedback: hover slots in a row in which no user of the waypoint received bits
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

    It cannot livelock: every hover ends after ``max_hover_slots``, a tour has finitely many
    waypoints and there are at most ``max_replans`` re-plans, after which it flies home. With the
    link feedback in the observation (``link_feedback=True``) a hover also ends, as a time-out,
    after ``feedback_patience`` slots in a row in which none of the waypoint's waiting users
    received bits (instead of waiting out ``max_hover_slots``); without it the planner is unchanged.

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
    feedback_patience : int
        With link feedback: give up on a waypoint after this many hover slots in a row without
        bits for any of its users. [slots]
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
        feedback_patience: int = 3,
    ):
        self.spacing_m = float(spacing_m)
        self.n_altitudes = int(n_altitudes)
        self.margin_db = float(margin_db)
        self.max_hover_slots = int(max_hover_slots)
        self.max_replans = int(max_replans)
        self.relocate_rounds = int(relocate_rounds)
        self.use_belief = bool(use_belief)
        self.belief_seed = int(belief_seed)
        self.feedback_patience = int(feedback_patience)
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
        self.points, _ = candidate_grid(config, self.spacing_m, n_altitudes=self.n_altitudes)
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
        from ckmtool.predictor import QueryContext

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
        rx_w = dbm_to_watt(m.rx_dbm[np.ix_(cand, group)])
        slots = np.ceil(radio.payload_bits / radio.bits_per_slot(rx_w, kin.slot_s)).max(axis=1)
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
        return planned_actions(self, obs, len(self.missions), lambda j, o: self._act(self.missions[j], o))

    def _act(self, m: _Mission, obs: np.ndarray) -> np.ndarray:
        c = self.config
        layout = c.obs_layout
        pos, speed = layout.uav_state(obs, c)
        users = layout.users(obs)
        payload = users[:, layout.PAYLOAD]  # remaining payload fraction per user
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
                    m.idle = 0
                elif layout.feedback:  # did any waiting user of the waypoint receive bits last slot?
                    grp = m.groups[m.k]
                    flowing = (users[grp, layout.LINK] > 0.75) & left[grp]
                    m.idle = 0 if flowing.any() else m.idle + 1
                if m.hover >= self.max_hover_slots or (layout.feedback and m.idle >= self.feedback_patience):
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
    ``T_max``. With the oracle, association implies delivery and the test changes nothing. It is
    not enough, though: a user that received bits somewhere on the way and is believed reachable
    but truly is not at the hover point keeps ``alpha_i = 1`` and ``0 < eta_i < 1`` for ever (a
    livelock).

    **With link feedback** (``link_feedback=True``, :class:`~ckmtool.env.spaces.ObsLayout`), users in
    the feedback :func:`~ckmtool.env.observation.priority_order`, it **delivers on the move**:

    * every payload delivered: fly home at full speed;
    * otherwise: fly at the first user of the order -- the nearest waiting user whose link did not
      deliver in the last slot, whether the belief associated it (failed) or not -- with the braking
      profile; users right below the UAV whose link still does not deliver come after every other
      waiting user, so the UAV moves on instead of stopping over them. When every waiting user's
      link delivered in the last slot, it flies at the nearest of them (and comes to rest over it if
      the payloads last that long).

    It never hovers just because bits flow: delivery needs only the link, not rest, so the users in
    range are served while the UAV flies on to the next. Measured on 200 layouts of the default
    city (world truth): with the true channel 98.5 % success in 41.0 s, against 98.5 % in
    60.0 s for the earlier variant that hovered while bits flowed; with ``pec`` at CEP 5, 96 % in
    44.4 s against 96 % in 64.5 s (README, "Policy results", has the 500-layout table). The slot of memory this
    needs is the feedback in the observation, so the policy stays a function of the observation
    (and the warm start's MLP can copy it).

    A user the belief never associates, even from straight above, cannot be served by any policy
    (association is the belief's); the UAV then ends up circling near it.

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
        layout = self.config.obs_layout
        ordered = sort_users(obs.reshape(-1, obs.shape[-1]), feedback=layout.feedback)
        act = self._act_feedback if layout.feedback else self._act
        out = np.array([act(o) for o in ordered], dtype=np.float32)
        return (out[0] if single else out), None

    def _act(self, obs: np.ndarray) -> np.ndarray:
        c = self.config
        layout = ObsLayout(c.n_users)
        pos, speed = layout.uav_state(obs, c)
        users = layout.users(obs)
        payload = users[:, layout.PAYLOAD]
        waiting = payload > 0
        if not waiting.any():
            return steer_action(pos, speed, c.home_m, c.kinematics, stop=False)
        if (waiting & (users[:, layout.ALPHA] > 0.5) & (payload < 1.0)).any():
            return HOVER_ACTION.copy()  # an associated user is receiving: stay
        lx, ly, _ = c.scenario.size_m
        first = users[0]  # first of the priority order
        target = np.array([first[layout.GU_X] * lx, first[layout.GU_Y] * ly, pos[2]])
        return steer_action(pos, speed, target, c.kinematics, stop=True)

    def _act_feedback(self, obs: np.ndarray) -> np.ndarray:
        """One action from an observation with the link feedback (users in priority order)."""
        c = self.config
        layout = c.obs_layout
        pos, speed = layout.uav_state(obs, c)
        users = layout.users(obs)
        waiting = users[:, layout.PAYLOAD] > 0
        if not waiting.any():
            return steer_action(pos, speed, c.home_m, c.kinematics, stop=False)
        lx, ly, _ = c.scenario.size_m
        first = users[0]  # first of the priority order
        target = np.array([first[layout.GU_X] * lx, first[layout.GU_Y] * ly, pos[2]])
        return steer_action(pos, speed, target, c.kinematics, stop=True)
