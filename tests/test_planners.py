"""The oracle planner (lower bound: tests/test_bounds.py; kinematics: tests/test_kinematics.py)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ckmtool.config import ChannelOptions, Radio
from ckmtool.env import UavCommEnv
from ckmtool.env.core import default_scene, make_config
from ckmtool.evaluation import make_layouts, rollout
from ckmtool.knowledge import DEFAULT_CONTEXT
from ckmtool.planners import OraclePlanner, lower_bound_s
from ckmtool.scene import Scene

FREE = ChannelOptions(shadowing=False, vegetation=False)


def _free_config(n_users: int):
    return make_config("oracle", scene=Scene(), n_users=n_users, channel_options=FREE)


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


def test_planners_re_exports_the_split_modules():
    import ckmtool.bounds
    import ckmtool.env.spaces
    import ckmtool.kinematics
    import ckmtool.planners

    for name in ckmtool.planners.__all__:
        obj = getattr(ckmtool.planners, name)
        homes = [
            m
            for m in (ckmtool.bounds, ckmtool.kinematics, ckmtool.env.spaces)
            if getattr(m, name, None) is obj
        ]
        assert homes or obj.__module__ == "ckmtool.planners", name
