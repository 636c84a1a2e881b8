"""The discrete kinematics of the UAV mission (ckmtool.kinematics) and the action it steers with."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ckmtool.config import Kinematics
from ckmtool.env import UavCommEnv
from ckmtool.env.spaces import ActionCodec
from ckmtool.kinematics import (
    braking_speed_mps,
    max_distance_m,
    min_slots,
    steer_action,
    stopping_distance_m,
)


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


def test_steer_action_flies_at_the_target_and_brakes_onto_it():
    kin = Kinematics()
    pos = np.array([100.0, 100.0, 300.0])
    # at rest, target 500 m along -y and 0 m up: full thrust, heading 3 pi / 2, level
    a = steer_action(pos, 0.0, pos + [0.0, -500.0, 0.0], kin, stop=True)
    assert a[ActionCodec.ACCEL] == 1.0 and a[ActionCodec.POWER] == 1.0
    assert a[ActionCodec.HEADING] == pytest.approx(0.5) and a[ActionCodec.ELEVATION] == 0.0
    # the decoded heading points at the target
    dec = ActionCodec.decode(a, 1, kin.a_max_mps2)
    assert dec.theta_rad[0] == pytest.approx(1.5 * math.pi)
    # at 50 m/s with 90 m left after this slot's move: brake only as hard as needed (next speed 50)
    a = steer_action(pos, 50.0, pos + [140.0, 0.0, 0.0], kin, stop=True)
    assert a[ActionCodec.ACCEL] == pytest.approx(0.0)
    # 20 m left at 20 m/s: this move lands on it, then stop (-1 = full braking)
    a = steer_action(pos, 20.0, pos + [20.0, 0.0, 0.0], kin, stop=True)
    assert a[ActionCodec.ACCEL] == -1.0
    # on the target: heading and elevation 0 (actions -1 and 0)
    np.testing.assert_array_equal(steer_action(pos, 0.0, pos, kin, stop=True), [0.0, -1.0, 0.0, 1.0])
