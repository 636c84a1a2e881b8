"""The near-optimal planner (ckmtool.tour_planner): its flight model, its plans and its place between bound and planner."""

from __future__ import annotations

import numpy as np
import pytest

from ckmtool.bounds import _gain_db, candidate_grid, tour_bound
from ckmtool.config import ChannelOptions
from ckmtool.env.core import default_scene, make_config
from ckmtool.errors import UserError
from ckmtool.evaluation import Layout, make_layouts, rollout
from ckmtool.planners import OraclePlanner
from ckmtool.scene import Scene
from ckmtool.tour_planner import (
    HOVER_UNTIL_SERVED,
    FlightPlan,
    TourPlanner,
    _ExactChannel,
    _GridChannel,
    simulate_flights,
)

FREE = ChannelOptions(shadowing=False, vegetation=False, ground_reflection=False, wall_reflections=False)


def _free(n_users: int):
    return make_config("oracle", scene=Scene(), n_users=n_users, channel_options=FREE)


def test_flight_model_is_the_envs_kinematics():
    """A waypoint at 400 m along +x flown through: moves of 0, 20, 40, 50, 50 ... m (speed from rest
    at a_max = 20 m/s^2, capped at 50 m/s), passed when closer than half a move, then home at full
    speed until within the home radius. Free space: the user at x = 1000 m is covered where the
    slant range is <= 752 m (P_max 26 dBm - FSPL >= -70 dBm at 2 GHz), i.e. from x = 291 m at 250 m."""
    cfg = _free(1)
    user = np.array([[1000.0, 0.0, 0.0]])
    wps = np.array([[[400.0, 0.0, 250.0]]])
    ok, flown, left, trace = simulate_flights(
        cfg, wps, [1], np.zeros((1, 1), dtype=int), _ExactChannel(cfg, user), record=True
    )
    pos, thrust, _ = trace[0]
    x = pos[:, 0]
    np.testing.assert_allclose(x[:6], [0.0, 20.0, 60.0, 110.0, 160.0, 210.0])
    np.testing.assert_array_equal(thrust[:3], [1.0, 1.0, 0.5])  # the last to the 50 m/s cap
    assert x.max() == pytest.approx(410.0)  # 360 m is 40 m short of the waypoint, 410 m passes it
    # served at 310 ... 410 ... 310 m; success on the first slot within the home radius (25 m)
    assert ok[0] == len(x) == 18 and x[-1] == pytest.approx(10.0) and left[0] == 0.0
    assert flown[0] == pytest.approx(410.0 + 400.0)


def test_hover_waypoint_brakes_to_rest_and_hovers_until_served():
    cfg = _free(1)
    user = np.array([[1000.0, 0.0, 0.0]])  # never covered near the waypoint: it hovers to the cap
    wps = np.array([[[90.0, 0.0, 250.0]]])
    grp = np.ones((1, 1, 1), dtype=bool)
    _, _, _, trace = simulate_flights(
        cfg,
        wps,
        [1],
        np.array([[HOVER_UNTIL_SERVED]]),
        _ExactChannel(cfg, user),
        groups=grp,
        max_hover=3,
        record=True,
    )
    pos, thrust, _ = trace[0]
    x = pos[:, 0]
    # 0, 20, 60 m (speeds 0, 20, 40), then braking lands exactly on 90 m: 20 + 40 + 30 = 90 ... at rest
    at = np.flatnonzero(np.isclose(x, 90.0))
    assert len(at) >= 4 and np.all(thrust[at[1:4]] == -1.0)  # 3 hover slots (the cap) at rest on it
    speeds = np.diff(np.concatenate([[0.0], x[: at[0] + 1]]))
    assert np.all(np.abs(np.diff(speeds)) <= 20.0 + 1e-9)  # never more than a_max dt of speed change
    assert x[at[-1] + 1] < 90.0  # then home


def test_dwell_zigzags_across_the_waypoint_at_full_speed():
    cfg = _free(1)
    user = np.array([[1000.0, 0.0, 0.0]])
    wps = np.array([[[410.0, 0.0, 250.0]]])
    _, _, _, trace = simulate_flights(cfg, wps, [1], np.array([[3]]), _ExactChannel(cfg, user), record=True)
    x = trace[0][0][:, 0]
    # 0, 20, 60, 110, ..., 360, 410 (reached), then 3 slots headed back at it at 50 m/s, toward home
    # when on it: 360, 410, 360; then home at full speed
    i = int(np.flatnonzero(np.isclose(x, 410.0))[0])
    np.testing.assert_allclose(x[i : i + 6], [410.0, 360.0, 410.0, 360.0, 310.0, 260.0])
    np.testing.assert_allclose(np.abs(np.diff(x[2:])), 50.0)  # full speed from the third move on
    assert x[-1] < 25.0  # and home


def test_compiled_flights_equal_the_slot_by_slot_flights():
    """The compiled batch (interpolated channel inside) and the slot-by-slot loop that the exact checks
    use give the same flights, with groups, fixed hovers and hovers until served."""
    cfg = _free(3)
    users = np.array([[800.0, 0.0, 0.0], [0.0, 800.0, 0.0], [600.0, 600.0, 100.0]])
    pts, _ = candidate_grid(cfg, 25.0, altitude_step_m=50.0)
    ch = _GridChannel(
        [np.unique(pts[:, d]) for d in range(3)], cfg.radio.p_max_dbm + _gain_db(cfg, pts, users)
    )
    rng = np.random.default_rng(1)
    wps = rng.uniform(cfg.low_m, cfg.high_m, (120, 4, 3))
    nwp, hov = rng.integers(0, 5, 120), rng.integers(-2, 3, (120, 4))
    groups = rng.random((120, 4, 3)) < 0.3
    a = simulate_flights(cfg, wps, nwp, hov, ch, groups=groups, margin_db=1.0)
    b = ch.fly(cfg, wps, nwp, hov, 1.0, groups=groups)
    assert np.isfinite(a[0]).any() and not np.isfinite(a[0]).all()  # both outcomes are exercised
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_allclose(a[1], b[1], rtol=0, atol=1e-9)
    np.testing.assert_allclose(a[2], b[2], rtol=0, atol=1e-12)


def test_hover_until_served_and_served_waypoints_are_skipped():
    cfg = _free(1)
    user = np.array([[1000.0, 0.0, 0.0]])  # covered from x = 291 m at 250 m altitude
    ex = _ExactChannel(cfg, user)
    grp = np.ones((1, 2, 1), dtype=bool)
    # hover until served at 400 m, then a second waypoint of the same group: skipped (served)
    wps = np.array([[[400.0, 0.0, 250.0], [400.0, 900.0, 250.0]]])
    codes = np.array([[HOVER_UNTIL_SERVED, HOVER_UNTIL_SERVED]])
    ok, _, left, trace = simulate_flights(cfg, wps, [2], codes, ex, groups=grp, record=True)
    pos = trace[0][0]
    assert np.isfinite(ok[0]) and left[0] == 0.0 and pos[:, 1].max() == 0.0  # never flew toward y = 900
    # through the first and dwelling at the second, without a group: it flies there (within a half move)
    ok2, _, _, trace2 = simulate_flights(cfg, wps, [2], np.array([[0, 1]]), ex, record=True)
    assert trace2[0][0][:, 1].max() >= 875.0 and ok2[0] > ok[0]


def test_grid_channel_is_exact_on_nodes_and_linear_between():
    axes = [np.array([0.0, 10.0]), np.array([0.0, 10.0]), np.array([0.0, 10.0])]
    vals = np.arange(8, dtype=float).reshape(2, 2, 2, 1)  # f = 4 i + 2 j + k on the unit cube's corners
    ch = _GridChannel(axes, vals.reshape(-1, 1))
    np.testing.assert_allclose(
        ch(np.array([[10.0, 0.0, 10.0], [5.0, 5.0, 5.0], [2.5, 0.0, 0.0]]))[:, 0], [5.0, 3.5, 1.0]
    )


def test_tour_planner_succeeds_between_the_bound_and_the_reference_planner():
    scene = default_scene()
    cfg = make_config("oracle", scene=scene)
    layouts = make_layouts(scene, 3, 11, n_users=15)
    planner = TourPlanner()
    eps, _ = rollout(planner, cfg, layouts, batch=3)
    ref, _ = rollout(OraclePlanner(), cfg, layouts, batch=3)
    assert eps.success.all() and planner.planning_s > 0
    for j, lay in enumerate(layouts):
        plan = planner.plans[j]
        assert plan is not None and eps.flight_time_s[j] == plan.success_slot  # flown as planned
        assert tour_bound(cfg, lay.true_m).time_s <= eps.flight_time_s[j]
    # the reference's own plan is among those checked exactly: never slower than it
    assert (eps.flight_time_s <= ref.flight_time_s).all() and (eps.flight_time_s < ref.flight_time_s).any()


def test_tour_planner_in_free_space_flies_out_and_back_through_one_region():
    cfg = _free(1)
    lay = Layout(0, np.array([[900.0, 900.0, 0.0]]), np.zeros((1, 3)))
    planner = TourPlanner()
    eps, _ = rollout(planner, cfg, [lay], batch=1)
    plan = planner.plans[0]
    assert eps.success[0] and np.all(plan.hover_slots != HOVER_UNTIL_SERVED)  # delivered on the move, no stop
    ref, _ = rollout(OraclePlanner(), cfg, [lay], batch=1)
    assert tour_bound(cfg, lay.true_m).time_s <= eps.flight_time_s[0] < ref.flight_time_s[0]


def _fixed_plan(cfg, user, wps, hover, *, aims: bool = True) -> FlightPlan:
    t, _, _, trace = simulate_flights(
        cfg, wps[None], [len(wps)], np.array([hover]), _ExactChannel(cfg, user), record=True
    )
    n = int(t[0])
    pos, thrust, aim = trace[0]
    return FlightPlan(pos[:n], (aim if aims else pos)[:n], thrust[:n], wps, np.array(hover), n)


class _Fixed(TourPlanner):
    """Flies one given plan (no search)."""

    def __init__(self, plan):
        super().__init__()
        self.fixed = plan

    def plan_flight(self, config, true_m, reference_mission=None):
        return self.fixed


def test_a_move_clipped_by_the_volume_is_flown_as_planned():
    """A dwell at a waypoint on the wall x = 0, reached obliquely: the move after it heads back at
    it across the wall and the volume clips it to x = 0 (50 m along -x and 6 m along y, clipped to 6 m).
    Steering at the clipped position would turn the move into 50 m along the wall; steering at the
    move's aim flies the plan slot for slot, and the mission ends on the planned slot."""
    cfg = _free(1)
    user = np.array([[100.0, 700.0, 0.0]])
    wps = np.array([[60.0, 560.0, 250.0], [0.0, 640.0, 250.0]])
    plan = _fixed_plan(cfg, user, wps, [0, 1])
    clipped = np.abs(plan.aims_m - plan.positions_m).max(axis=1) > 1.0
    assert clipped.any()  # the plan has a clipped move
    for fixed, flown_as_planned in ((plan, True), (_fixed_plan(cfg, user, wps, [0, 1], aims=False), False)):
        planner = _Fixed(fixed)
        eps, traj = rollout(planner, cfg, [Layout(0, user, np.zeros((1, 3)))], batch=1, record={0})
        flown = traj[["x_m", "y_m", "z_m"]].to_numpy()
        n = min(len(flown), len(fixed.positions_m))
        same = (
            np.abs(flown[:n] - fixed.positions_m[:n]).max() < 1e-3
            and eps.flight_time_s[0] == fixed.success_slot
        )
        assert same == flown_as_planned


def test_margins_of_the_search_are_checked():
    for bad in ((), (-1.0,), (0.0, -0.5)):
        with pytest.raises(UserError, match="margins_db"):
            TourPlanner(margins_db=bad)


def test_predict_before_begin_or_with_the_wrong_batch_is_refused():
    planner = TourPlanner()
    with pytest.raises(RuntimeError, match="before begin"):
        planner.predict(np.zeros(96))
    cfg = _free(1)
    planner.begin(cfg, np.array([[0.0, 0.0, 0.0]]))
    with pytest.raises(UserError, match="2 observations for 1"):
        planner.predict(np.zeros((2, cfg.obs_layout.dim if hasattr(cfg.obs_layout, "dim") else 12)))


def test_evaluate_flies_the_tour_reference():
    from ckmtool.pipeline.evaluate import reference_policy
    from ckmtool.runs import RunName

    assert isinstance(reference_policy(RunName.parse("tour")), TourPlanner)
    assert isinstance(reference_policy(RunName.parse("planner")), OraclePlanner)
