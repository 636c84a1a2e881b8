"""The oracle planner, the completion-time lower bound and the discrete kinematics they rest on."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from ckmtool.config import ChannelOptions, Kinematics, Radio
from ckmtool.env import UavCommEnv
from ckmtool.env.core import default_scene, make_config
from ckmtool.evaluation import make_layouts, rollout
from ckmtool.knowledge import DEFAULT_CONTEXT
from ckmtool.planners import (
    OraclePlanner,
    braking_speed_mps,
    lower_bound,
    lower_bound_s,
    max_distance_m,
    min_slots,
    stopping_distance_m,
)
from ckmtool.scene import Scene
from ckmtool.units import free_space_path_loss_db

FREE = ChannelOptions(shadowing=False, vegetation=False)


def _free_config(n_users: int):
    return make_config("oracle", scene=Scene(), n_users=n_users, channel_options=FREE)


# ------------------------------------------------------------------------------------ kinematics
def test_max_distance_from_rest_matches_the_env_kinematics():
    # move with the current speed, then V += 20 (capped at 50): moves 0, 20, 40, 50, 50, ...
    assert [max_distance_m(t) for t in range(1, 7)] == [0.0, 20.0, 60.0, 110.0, 160.0, 210.0]
    assert max_distance_m(0) == 0.0
    # starting at slot 2 (speed <= 40 there): 40 + 50
    assert max_distance_m(2, start_slot=2) == 90.0
    env = UavCommEnv("oracle")
    env.reset(seed=0)
    dist = []
    for _ in range(6):
        *_, info = env.step(np.array([1.0, -1.0, 0.0, -1.0], np.float32))  # full thrust along +x
        dist.append(info["uav_position_m"][0])
    assert np.allclose(dist, [0, 20, 60, 110, 160, 210])


def test_min_slots_is_the_inverse_of_max_distance():
    assert [min_slots(d) for d in (0.0, 1e-12, 0.5, 20.0, 20.5, 60.0, 110.0, 110.1, 160.0)] == [
        0,
        0,
        2,
        2,
        3,
        3,
        4,
        5,
        5,
    ]
    assert min_slots(100.0, start_slot=10) == 2  # already at full speed: 50 m per slot
    assert min_slots(30.0, start_slot=1) == 2  # 20 + 40
    kin = Kinematics(v_max_mps=10.0, a_max_mps2=5.0, slot_s=2.0)  # moves 0, 20, 20, ...
    assert max_distance_m(3, kin) == 40.0
    assert min_slots(40.0, kin) == 3
    for d in np.linspace(0.1, 1500.0, 37):
        k = min_slots(d)
        assert max_distance_m(k) >= d > max_distance_m(k - 1)


def test_stopping_distance_and_braking_speed():
    assert stopping_distance_m(0.0) == 0.0
    assert stopping_distance_m(20.0) == 20.0
    assert stopping_distance_m(50.0) == 90.0  # 50 + 30 + 10
    assert braking_speed_mps(20.0) == pytest.approx(20.0)
    assert braking_speed_mps(90.0) == pytest.approx(50.0)
    for v in (3.0, 25.0, 41.0, 77.0):
        assert braking_speed_mps(stopping_distance_m(v)) == pytest.approx(v)


# ------------------------------------------------------------------------------------ lower bound
def _service_slots(distance_m: float) -> int:
    r = Radio()
    rx_dbm = r.p_max_dbm - float(free_space_path_loss_db(distance_m, r.frequency_hz))
    rate = r.bandwidth_hz * math.log2(1 + 10 ** ((rx_dbm - r.noise_dbm) / 10))
    return max(1, math.ceil(r.payload_bits / rate))


def test_bound_of_a_user_below_home_is_its_service_time():
    cfg = _free_config(1)
    b = lower_bound(cfg, [[0.0, 0.0, 0.0]])
    # free space, 250 m below home: -60.4 dBm at P_max -> 14.5 Mbit/s -> 2 slots, no flight at all
    assert b.distance_m[0] == 0.0
    assert b.service_slots[0] == _service_slots(250.0) == 2
    assert b.time_s == 2.0
    # a user the UAV can almost touch (within 4.6 m: one slot delivers 26 Mbit) still costs one slot
    assert lower_bound_s(cfg, [[0.0, 0.0, 248.0]]) == 1.0


def test_bound_of_a_far_user_adds_the_flight_out_and_back():
    cfg = _free_config(1)
    b = lower_bound(cfg, [[1000.0, 1000.0, 0.0]])
    d = b.distance_m[0]
    assert 0 < d < math.dist((0, 0, 250), (1000, 1000, 0))  # coverage reaches ~750 m from the user
    t1 = max(1, min_slots(d))
    t2 = t1 + int(b.service_slots[0]) - 1
    assert b.time_s == t2 + min_slots(d - cfg.home_radius_m, start_slot=t2)


def test_bound_never_above_the_oracle_planner():
    scene = default_scene()
    cfg = make_config("oracle", scene=scene)
    layouts = make_layouts(scene, 10, 77, n_users=15)
    eps, _ = rollout(OraclePlanner(), cfg, layouts, batch=10)
    bounds = np.array(
        [lower_bound_s(cfg, lay.true_m, spacing_m=50.0, altitude_step_m=100.0) for lay in layouts]
    )
    ok = eps.success.to_numpy()
    assert ok.sum() >= 9
    assert np.all(bounds[ok] <= eps.flight_time_s.to_numpy()[ok])
    assert np.all(bounds >= 2.0)  # at least one service time
    fine = np.array([lower_bound_s(cfg, lay.true_m) for lay in layouts[:2]])  # the default grid
    assert np.all(fine[ok[:2]] <= eps.flight_time_s.to_numpy()[:2][ok[:2]])


# ------------------------------------------------------------------------------------ planner
def test_planner_succeeds_in_free_space():
    cfg = _free_config(4)
    rng = np.random.default_rng(3)
    true = np.column_stack([rng.uniform(0, 1000, (4, 2)), np.full(4, 1.5)])
    waypoints, groups = OraclePlanner().plan(cfg, true)
    assert sorted(np.concatenate(groups).tolist()) == [0, 1, 2, 3]
    assert np.all((waypoints >= cfg.low_m) & (waypoints <= cfg.high_m))

    planner = OraclePlanner()
    env = UavCommEnv("oracle", scene=Scene(), n_users=4, channel_options=FREE)
    obs, info = env.reset(seed=0, options={"gu_true_position_m": true})
    planner.begin(env.config, true[None], true[None])
    for _ in range(cfg.kinematics.t_max_slots):
        action, _ = planner.predict(obs)
        assert action.shape == (4,) and np.all(np.abs(action) <= 1)
        obs, _, terminated, truncated, info = env.step(action)
        assert info["speed_mps"] <= 50
        if terminated or truncated:
            break
    assert info["is_success"] and info["served"] == 4
    assert info["t"] >= lower_bound_s(cfg, true)


def test_planner_stops_on_its_waypoint():
    """The braking profile ends at rest exactly on the hover point (the env's discrete kinematics)."""
    radio = Radio(payload_bits=2.6e8)  # ten times the payload: the UAV must hover to finish
    kw = dict(scene=Scene(), n_users=1, channel_options=FREE, radio=radio)
    true = np.array([[900.0, 700.0, 0.0]])
    planner = OraclePlanner()
    env = UavCommEnv("oracle", **kw)
    waypoints, _ = planner.plan(env.config, true)
    assert len(waypoints) == 1
    obs, info = env.reset(seed=0, options={"gu_true_position_m": true})
    planner.begin(env.config, true)
    hovered = 0
    for _ in range(160):
        obs, _, terminated, truncated, info = env.step(planner.predict(obs)[0])
        at = np.linalg.norm(info["uav_position_m"] - waypoints[0]) < 1e-2
        hovered += bool(at and info["speed_mps"] < 1e-3)
        if terminated or truncated:
            break
    assert hovered >= 1
    assert info["is_success"]


def test_planner_rollout_batch_matches_one_by_one():
    cfg = _free_config(3)
    layouts = make_layouts(Scene(), 4, 5, n_users=3)
    a, _ = rollout(OraclePlanner(), cfg, layouts, batch=4)
    b, _ = rollout(OraclePlanner(), cfg, layouts, batch=1)
    assert a.success.all()
    assert a.flight_time_s.tolist() == b.flight_time_s.tolist()


def test_predict_before_begin_raises():
    with pytest.raises(RuntimeError, match="begin"):
        OraclePlanner().predict(np.zeros((1, 12), np.float32))


# ------------------------------------------------------------------------------------ belief mode
def test_belief_planner_with_oracle_knowledge_plans_as_the_default():
    scene = default_scene()
    cfg = make_config("oracle", scene=scene)
    for lay in make_layouts(scene, 2, 11, n_users=6):
        rep = lay.reported_m(5.0, "paper", scene.size_m)  # ignored by the oracle predictor
        w0, g0 = OraclePlanner().plan(cfg, lay.true_m)
        w1, g1 = OraclePlanner(use_belief=True).plan(cfg, lay.true_m, rep)
        assert np.array_equal(w0, w1)
        assert [g.tolist() for g in g0] == [g.tolist() for g in g1]


def test_belief_planner_with_los_knowledge_in_free_space():
    cfg = make_config("los", scene=Scene(), n_users=3, channel_options=ChannelOptions(shadowing=False))
    layouts = make_layouts(Scene(), 3, 5, n_users=3)
    a, _ = rollout(OraclePlanner(use_belief=True), cfg, layouts, batch=3)
    b, _ = rollout(OraclePlanner(use_belief=True), cfg, layouts, batch=1)
    assert a.success.all()
    assert a.flight_time_s.tolist() == b.flight_time_s.tolist()  # deterministic, batch-independent


def test_belief_planner_gives_up_on_a_user_it_never_serves():
    """A belief that is wrong everywhere: hover timeouts drop the waypoints, then the UAV goes home."""

    class _Optimist:  # believes every pair is served; the truth (free space, 1.4 km away) disagrees
        name = "optimist"

        def predict_gain_db(self, uav_m, gu_m, *, ctx=DEFAULT_CONTEXT):
            return np.zeros(len(uav_m))

    cfg = replace(_free_config(1), predictor=_Optimist())
    lay = make_layouts(Scene(), 1, 0, n_users=1)[0]
    lay = replace(lay, true_m=np.array([[1000.0, 1000.0, 0.0]]))
    planner = OraclePlanner(use_belief=True, max_hover_slots=3, max_replans=2)
    eps, traj = rollout(planner, cfg, [lay], batch=1, record={lay.seed})
    m = planner.missions[0]
    assert not eps.success[0] and eps.served[0] == 0
    assert m.home and m.replans == 2 and m.tried.sum() == 3  # one hover point per plan, each dropped
    end = traj.iloc[-1][["x_m", "y_m", "z_m"]].to_numpy(float)
    assert np.linalg.norm(end - cfg.home_m) <= cfg.home_radius_m
