"""The candidate grid and the completion-time lower bound (ckmtool.bounds)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ckmtool.bounds import candidate_grid, lower_bound, lower_bound_s
from ckmtool.config import ChannelOptions, Radio
from ckmtool.env.core import default_scene, make_config
from ckmtool.evaluation import make_layouts, rollout
from ckmtool.kinematics import min_slots
from ckmtool.planners import OraclePlanner
from ckmtool.scene import Scene
from ckmtool.units import free_space_path_loss_db

FREE = ChannelOptions(shadowing=False, vegetation=False)


def _free_config(n_users: int):
    return make_config("oracle", scene=Scene(), n_users=n_users, channel_options=FREE)


# ------------------------------------------------------------------------------------ grid
def test_candidate_grid_by_level_count_or_by_altitude_step():
    cfg = _free_config(1)  # x, y in [0, 1000], altitude in [250, 750]
    pts, cell = candidate_grid(cfg, 250.0, n_altitudes=3)
    assert pts.shape == (5 * 5 * 3, 3)
    np.testing.assert_array_equal(cell, [250.0, 250.0, 250.0])
    np.testing.assert_array_equal(np.unique(pts[:, 2]), [250.0, 500.0, 750.0])
    assert len(np.unique(candidate_grid(cfg, 250.0, n_altitudes=1)[0][:, 2])) == 2  # at least 2 levels
    pts, cell = candidate_grid(cfg, 500.0, altitude_step_m=100.0)
    assert pts.shape == (3 * 3 * 6, 3) and cell[2] == 100.0
    np.testing.assert_array_equal(pts.min(axis=0), cfg.low_m)
    np.testing.assert_array_equal(pts.max(axis=0), cfg.high_m)
    with pytest.raises(ValueError, match="exactly one"):
        candidate_grid(cfg, 250.0)
    with pytest.raises(ValueError, match="exactly one"):
        candidate_grid(cfg, 250.0, n_altitudes=3, altitude_step_m=100.0)


def test_radio_bits_per_slot_is_shannon():
    r = Radio()
    rx_w = np.array([1e-10, 1e-9])
    np.testing.assert_array_equal(
        r.bits_per_slot(rx_w, 2.0), r.bandwidth_hz * np.log2(1.0 + rx_w / r.noise_w) * 2.0
    )
    assert r.bits_per_slot(0.0, 1.0) == 0.0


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
