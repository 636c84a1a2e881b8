"""The MDP (ckmtool.env): checkers, kinematics, delivery, reward, episode end, determinism, VecEnv."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest

import ckmtool.env
import ckmtool.env.core as core
from ckmtool.channel import World
from ckmtool.config import ChannelOptions, Kinematics, Radio
from ckmtool.env import ENV_ID, UavCommEnv
from ckmtool.knowledge import DEFAULT_CONTEXT, noise_flag
from ckmtool.scene import Scene
from ckmtool.units import SPEED_OF_LIGHT_MPS, dbm_to_watt

R1, R2, R3 = 1e-6, 0.0012, 0.005
T_MAX = 160
RADIO = Radio()
FREE = {
    "scene": Scene(),
    "channel_options": ChannelOptions(shadowing=False, vegetation=False, ground_reflection=False),
}
"""An empty city without shadowing and without the ground ray: the world gain is -FSPL(d), computable
by hand."""
FAR = [1000.0, 1000.0, 0.0]  # 1436 m from home: 26 dBm - 101.6 dB = -75.6 dBm < -70 dBm
NEAR = [0.0, 0.0, 0.0]  # 250 m below home: 26 dBm - 86.4 dB = -60.4 dBm


def fspl_db(d_m):
    return 20 * np.log10(4 * np.pi * np.asarray(d_m) * RADIO.frequency_hz / SPEED_OF_LIGHT_MPS)


def bits_per_slot(gain_db, power_w=RADIO.p_max_w):
    """B log2(1 + P_R / sigma^2) dt for one slot of 1 s, by hand."""
    return RADIO.bandwidth_hz * math.log2(1 + power_w * 10 ** (gain_db / 10) / dbm_to_watt(RADIO.noise_dbm))


class FakeCkm:
    """Same API as ckmtool.ckm.Ckm: free-space gain plus an offset, or a constant; records its calls."""

    def __init__(self, kind="robust", *, gain_db=None, offset_db=0.0):
        self.kind, self.gain_db, self.offset_db = kind, gain_db, offset_db
        self.calls: list[tuple[int, float]] = []

    def predict_gain_db(self, uav_m, gu_m, *, ctx=DEFAULT_CONTEXT):
        uav, gu = np.broadcast_arrays(np.atleast_2d(uav_m), np.atleast_2d(gu_m))
        self.calls.append((len(gu), noise_flag(self.kind, ctx.noisy)))  # the flag a Ckm would use
        if self.gain_db is not None:
            return np.full(len(gu), float(self.gain_db))
        return -fspl_db(np.maximum(np.linalg.norm(uav - gu, axis=1), 1.0)) + self.offset_db


def layout(true, reported=None):
    opts = {"gu_true_position_m": np.array(true, dtype=float)}
    if reported is not None:
        opts["gu_reported_position_m"] = np.array(reported, dtype=float)
    return opts


def start(true, knowledge="oracle", reported=None, **kwargs):
    """An env in the free city with ``len(true)`` users at imposed positions, after reset."""
    env = UavCommEnv(knowledge, n_users=len(true), **FREE, **kwargs)
    obs, info = env.reset(seed=0, options=layout(true, reported))
    return env, obs, info


def act(a=-1.0, theta=-1.0, phi=0.0, power=1.0):
    return np.array([a, theta, phi, power], dtype=np.float32)


HOLD = act(a=-1.0)  # stay at rest at home, full power


# ------------------------------------------------------------------------------------- checkers
@pytest.mark.parametrize("knowledge", ["oracle", "los", "pec", "os", "ckm"])
def test_env_checkers_pass_without_warnings(knowledge):
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    kw = {"cep_m": 5.0}
    if knowledge in ("pec", "os", "ckm"):
        kw["ckm"] = FakeCkm("plain" if knowledge == "ckm" else "robust")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(ENV_ID, knowledge=knowledge, **kw)
        assert isinstance(env.unwrapped, UavCommEnv)
        gym_check(env.unwrapped)
        sb3_check(env.unwrapped)
    assert env.observation_space.shape == (96,)
    assert env.action_space.shape == (4,)


def test_reset_observation_and_info():
    _, obs, info = start([NEAR, FAR])
    assert obs.shape == (6 + 2 * 6,) and obs.dtype == np.float32
    np.testing.assert_allclose(obs[:6], [0, 0, 0, 0, 0, 0.5])
    diag = math.sqrt(1000**2 + 1000**2 + 750**2)
    np.testing.assert_allclose(obs[6:12], [0, 0, 0, 0, 1, 250 / diag], rtol=1e-6)
    np.testing.assert_allclose(obs[12:18], [1, 1, 0, 0, 1, math.dist([0, 0, 250], FAR) / diag], rtol=1e-6)
    for key in (
        "uav_position_m",
        "speed_mps",
        "flight_time_s",
        "served",
        "energy_j",
        "transmitter_energy_j",
        "transmitter_power_w",
        "failed_attempts",
        "boundary_hits",
        "gu_true_position_m",
        "gu_reported_position_m",
        "transmit_power_w",
        "payload_left_bits",
        "is_success",
    ):
        assert key in info
    assert info["uav_position_m"].tolist() == [0, 0, 250]
    assert info["payload_left_bits"].tolist() == [26e6, 26e6]


# ------------------------------------------------------------------------------------- kinematics
def test_acceleration_from_rest_then_motion():
    env, *_ = start([FAR])
    *_, info = env.step(act(a=0.5))
    assert info["speed_mps"] == pytest.approx(10.0)  # V = 20 u
    np.testing.assert_allclose(
        info["uav_position_m"], [0, 0, 250]
    )  # moved with V[0] = 0 (eq. 1 before eq. 2)
    *_, info = env.step(act(a=1.0))
    assert info["speed_mps"] == pytest.approx(30.0)
    np.testing.assert_allclose(info["uav_position_m"], [10, 0, 250], atol=1e-9)
    *_, info = env.step(act(a=1.0))
    assert info["speed_mps"] == pytest.approx(50.0)  # 30 + 20 capped at v_max
    np.testing.assert_allclose(info["uav_position_m"], [40, 0, 250], atol=1e-9)
    *_, info = env.step(act(a=-0.25))
    assert info["speed_mps"] == pytest.approx(45.0)
    assert info["boundary_hits"] == 0


def test_speed_is_never_negative_and_actions_are_clipped():
    env, *_ = start([FAR])
    *_, info = env.step(np.array([7.0, -3.0, 0.0, 9.0], dtype=np.float32))  # clipped to [1, -1, 0, 1]
    assert info["speed_mps"] == pytest.approx(20.0)
    *_, info = env.step(act(a=-1.0))
    *_, info = env.step(act(a=-1.0))
    assert info["speed_mps"] == 0.0


@pytest.mark.parametrize(
    "theta_u, direction",
    [(-1.0, (1, 0)), (-0.5, (0, 1)), (0.0, (-1, 0)), (1.0, (1, 0))],  # theta = (u + 1) pi
)
def test_heading(theta_u, direction):
    env, *_ = start([FAR])
    env.step(act(a=1.0))  # V = 20
    env.step(act(a=0.0, theta=-0.75))  # 2 x 20 m along theta = pi/4: away from both walls
    *_, before = env.step(act(a=0.0, theta=-0.75))
    *_, info = env.step(act(a=0.0, theta=theta_u))
    step = info["uav_position_m"] - before["uav_position_m"]
    np.testing.assert_allclose(step, [20 * direction[0], 20 * direction[1], 0], atol=1e-9)
    assert info["boundary_hits"] == 0


def test_climbing_into_the_ceiling_is_clipped_and_counted():
    env, *_ = start([FAR])
    up = act(a=1.0, phi=1.0)  # phi = +pi/2: straight up
    heights = []
    for _ in range(12):
        _, reward, _, _, info = env.step(up)
        heights.append(info["uav_position_m"][2])
        if info["boundary_hits"]:
            break
    # 250, 270, 310, 360, ... 710, then 760 -> clipped to 750
    assert heights[:4] == pytest.approx([250, 270, 310, 360])
    assert heights[-1] == pytest.approx(750.0)
    assert heights[-2] == pytest.approx(710.0)
    np.testing.assert_allclose(info["uav_position_m"][:2], [0, 0], atol=1e-9)
    assert info["boundary_hits"] == 1
    assert info["reward_terms"]["boundary"] == pytest.approx(-R1)
    assert reward == pytest.approx(-R1)  # R1 alone: nobody served, not home
    *_, info = env.step(up)  # pushing on: one more hit per slot
    assert info["boundary_hits"] == 2


def test_walls_and_floor_count_one_hit_per_slot():
    env, *_ = start([FAR])
    env.step(act(a=1.0))
    # heading -x and down from the home corner: x and z both clipped, one hit
    *_, info = env.step(act(a=0.0, theta=0.0, phi=-0.5))
    np.testing.assert_allclose(info["uav_position_m"], [0, 0, 250], atol=1e-9)
    assert info["boundary_hits"] == 1
    *_, info = env.step(act(a=0.0, theta=-0.5))  # along the wall x = 0 towards +y
    assert info["uav_position_m"][1] == pytest.approx(20.0)
    # and back (theta = 3 pi / 2): cos(3 pi / 2) = -1.8e-16 pushes x below 0 by rounding only: no hit
    *_, info = env.step(act(a=0.0, theta=0.5))
    np.testing.assert_allclose(info["uav_position_m"], [0, 0, 250], atol=1e-9)
    assert info["boundary_hits"] == 1
    *_, info = env.step(act(a=0.0, theta=0.5))  # through the wall y = 0
    assert info["boundary_hits"] == 2


# ------------------------------------------------------------------------------------- communication
def test_bits_of_one_slot_by_hand():
    env, *_ = start([NEAR, FAR])
    _, reward, terminated, truncated, info = env.step(HOLD)
    expected = bits_per_slot(-fspl_db(250.0))  # 26 dBm - 86.42 dB = -60.42 dBm; SNR 43.6 dB
    assert expected == pytest.approx(14.477e6, rel=1e-3)
    np.testing.assert_allclose(info["payload_left_bits"], [26e6 - expected, 26e6], rtol=1e-12)
    np.testing.assert_allclose(info["bits_delivered"], [expected, 0.0], rtol=1e-12)
    assert info["association"].tolist() == [True, False]  # the oracle knows FAR is below -70 dBm
    np.testing.assert_allclose(info["transmit_power_w"], [RADIO.p_max_w, 0.0])
    assert info["energy_j"] == pytest.approx(RADIO.p_max_w * 1.0)  # one associated user, 1 s
    assert info["failed_attempts"] == 0 and info["served"] == 0
    assert reward == 0.0 and not terminated and not truncated


def test_truth_ckm_decides_delivery_at_the_true_position_with_flag_0():
    """truth='ckm' (paper Sec. III-D): the CKM at the TRUE position, flag 0, is the channel. A map that
    says -60 dB everywhere serves FAR (which the world model cannot: -75.6 dBm) at the hand-computed
    rate, and the oracle's belief is that same truth."""
    truth = FakeCkm("robust", gain_db=-60.0)
    env, *_ = start([NEAR, FAR], truth="ckm", truth_ckm=truth)
    assert env.config.truth == "ckm"
    *_, info = env.step(HOLD)
    np.testing.assert_allclose(info["bits_delivered"], [bits_per_slot(-60.0)] * 2, rtol=1e-12)
    assert info["association"].tolist() == [True, True]
    assert truth.calls == [(2, 0.0)]  # one call per step, both users, flag 0 (exact positions)
    # truth 'world' (the default) with the same map is unaffected by it
    env, *_ = start([NEAR, FAR])
    *_, info = env.step(HOLD)
    assert info["association"].tolist() == [True, False]


def test_truth_ckm_bad_settings_are_refused():
    with pytest.raises(ValueError, match="truth_ckm"):
        UavCommEnv("oracle", truth="ckm", **FREE)
    with pytest.raises(ValueError, match="unknown truth"):
        UavCommEnv("oracle", truth="ray", **FREE)


def test_power_action_is_linear_fraction_of_p_max():
    env, *_ = start([NEAR])
    *_, info = env.step(act(power=0.0))  # (0 + 1) / 2 of P_max in watts
    half = RADIO.p_max_w / 2
    np.testing.assert_allclose(info["transmit_power_w"], [half])
    assert info["bits_delivered"][0] == pytest.approx(bits_per_slot(-fspl_db(250.0), half))
    *_, info = env.step(act(power=-1.0))  # P_T = 0: nobody associated, no bits, no energy spent
    assert info["association"].tolist() == [False]
    assert info["bits_delivered"][0] == 0.0
    assert info["energy_j"] == pytest.approx(half)


def test_transmitter_energy_counts_the_power_action_in_every_slot():
    """The paper's reading (Fig. 10 a): the transmitter radiates the action's P_T in every slot, whether
    or not any user is associated or has payload left; the link energy counts only served links."""
    env, *_ = start([NEAR, FAR])
    *_, info = env.step(act(power=0.0))  # NEAR associated at P_max / 2, FAR below the threshold
    half = RADIO.p_max_w / 2
    assert info["transmitter_power_w"] == pytest.approx(half)
    assert info["transmitter_energy_j"] == pytest.approx(half * 1.0)  # one 1 s slot, counted once
    assert info["energy_j"] == pytest.approx(half)  # one link
    env, *_ = start([FAR])  # nobody can be served: no link energy, the transmitter still radiates
    for k in range(1, 4):
        *_, info = env.step(act(power=1.0))
        assert info["association"].tolist() == [False]
        assert info["energy_j"] == 0.0
        assert info["transmitter_energy_j"] == pytest.approx(k * RADIO.p_max_w)


def test_transmitter_energy_of_the_schedule_stops_when_every_link_is_given_up():
    """Scheduled power (pec, Fig. 10 b): P_max in the slots where the schedule keeps a link, 0 once
    every user is served or given up."""
    env, *_ = start([[0, 0, 249.0], FAR], knowledge="pec", ckm=FakeCkm("robust"))
    *_, info = env.step(act(power=-1.0))  # the near user is served in this slot, FAR given up
    assert info["transmitter_power_w"] == pytest.approx(RADIO.p_max_w)
    assert info["transmitter_energy_j"] == pytest.approx(RADIO.p_max_w)
    *_, info = env.step(act(power=1.0))  # nothing left that the schedule would transmit to
    assert info["transmitter_power_w"] == 0.0
    assert info["transmitter_energy_j"] == pytest.approx(RADIO.p_max_w)


def test_belief_yes_truth_no_is_a_failed_attempt():
    ckm = FakeCkm("plain", gain_db=-50.0)  # believes every link is fine
    env, *_ = start([FAR], knowledge="ckm", ckm=ckm)
    *_, info = env.step(HOLD)
    assert info["association"].tolist() == [True]
    assert info["bits_delivered"].tolist() == [0.0]
    assert info["payload_left_bits"].tolist() == [26e6]
    assert info["failed_attempts"] == 1
    assert info["energy_j"] == pytest.approx(RADIO.p_max_w)  # the power was spent anyway
    *_, info = env.step(HOLD)
    assert info["failed_attempts"] == 2
    assert ckm.calls[-1] == (1, 0.0)  # plain CKM: flag 0


def test_belief_no_truth_yes_sends_nothing():
    env, *_ = start([NEAR], knowledge="ckm", ckm=FakeCkm("plain", gain_db=-200.0))
    *_, info = env.step(HOLD)
    assert info["association"].tolist() == [False]
    assert info["bits_delivered"].tolist() == [0.0]
    assert info["failed_attempts"] == 0 and info["energy_j"] == 0.0


def test_belief_uses_reported_positions():
    # truth: the user is right below (fine); reported far away; the CKM believes free space there
    ckm = FakeCkm("plain")
    env, *_ = start([NEAR], knowledge="ckm", reported=[FAR], ckm=ckm)
    *_, info = env.step(HOLD)
    assert info["association"].tolist() == [False]
    # oracle ignores the report and serves
    env, *_ = start([NEAR], reported=[FAR])
    *_, info = env.step(HOLD)
    assert info["association"].tolist() == [True]


def test_schedule_power_pec():
    ckm = FakeCkm("robust")  # free space: exact for the free scene
    env, *_ = start([[0, 0, 249.0], FAR], knowledge="pec", ckm=ckm)
    assert env.config.power == "schedule"
    *_, info = env.step(act(power=-1.0))  # the power action is ignored
    np.testing.assert_allclose(info["transmit_power_w"], [RADIO.p_max_w, 0.0])
    assert info["served"] == 1  # 1 m away: 30 Mbit in one slot
    *_, info = env.step(act(power=-1.0))
    np.testing.assert_allclose(info["transmit_power_w"], [0.0, 0.0])  # zero power once done
    assert ckm.calls[-2:] == [(2, 0.0), (1, 0.0)]  # CEP 0: one sample per user, flag 0; done users skipped


def test_pec_batches_users_and_samples_in_one_call():
    ckm = FakeCkm("robust")
    env = UavCommEnv("pec", ckm=ckm, cep_m=5.0, uncertainty_k=16, **FREE)
    env.reset(seed=0)
    ckm.calls.clear()
    env.step(HOLD)
    assert ckm.calls == [(15 * 16, 1.0)]  # flag 1 with CEP > 0


def test_os_uses_the_robust_map_with_power_from_the_action():
    ckm = FakeCkm("robust")
    env, *_ = start([NEAR], knowledge="os", ckm=ckm, cep_m=2.0)
    assert env.config.power == "action"
    *_, info = env.step(act(power=0.0))
    np.testing.assert_allclose(info["transmit_power_w"], [RADIO.p_max_w / 2])
    assert ckm.calls[-1] == (1, 1.0)


# ------------------------------------------------------------------------------------- reward, episode end
def test_r2_when_a_user_completes():
    env, *_ = start([[0, 0, 249.0], FAR])  # 1 m: done in one slot; FAR never
    _, reward, terminated, _, info = env.step(HOLD)
    assert info["served"] == 1
    assert reward == pytest.approx(R2 * 1 * (T_MAX - 1))  # t = 1 after the first step
    assert info["reward_terms"] == pytest.approx({"boundary": 0.0, "served": R2 * (T_MAX - 1), "home": 0.0})
    assert not terminated
    _, reward, *_ = env.step(HOLD)
    assert reward == 0.0  # only users that *just* completed count


def test_r2_counts_users_completing_together():
    env, *_ = start([NEAR, NEAR, FAR])  # two users, 14.5 Mbit per slot each
    _, reward, *_ = env.step(HOLD)
    assert reward == 0.0
    _, reward, _, _, info = env.step(HOLD)
    assert info["served"] == 2
    assert reward == pytest.approx(R2 * 2 * (T_MAX - 2))


def test_success_gives_r3_and_terminates():
    env, *_ = start([NEAR])
    _, reward, terminated, truncated, info = env.step(HOLD)
    assert not terminated and not info["is_success"]
    _, reward, terminated, truncated, info = env.step(HOLD)  # 2 x 14.5 Mbit > 26 Mbit, at home
    assert terminated and not truncated and info["is_success"]
    assert reward == pytest.approx((R2 + R3) * (T_MAX - 2))
    assert info["reward_terms"]["home"] == pytest.approx(R3 * (T_MAX - 2))
    assert info["flight_time_s"] == 2.0


def test_no_success_away_from_home():
    env, *_ = start([[0, 0, 0]], home_radius_m=25.0)
    env.step(act(a=1.0, phi=1.0))  # V = 20, still home
    _, _, terminated, _, info = env.step(act(a=-1.0, phi=1.0))  # climbs 20 m (inside 25 m), stops
    assert terminated  # delivered 2 slots at ~250-270 m, within the home radius
    env.reset(seed=0, options=layout([[0, 0, 297.0]]))
    env.step(act(a=1.0, phi=1.0, power=-1.0))  # silent while climbing
    env.step(act(a=0.5, phi=1.0, power=-1.0))  # V = 30 at z = 270
    _, reward, terminated, _, info = env.step(act(a=0.0, phi=1.0))  # z = 300, 3 m from the user
    assert info["served"] == 1 and not terminated and info["reward_terms"]["home"] == 0.0
    assert reward == pytest.approx(R2 * (T_MAX - 3))  # 50 m from home: no R3


def test_truncated_after_t_max_slots():
    env, *_ = start([FAR])
    for t in range(1, T_MAX + 1):
        _, _, terminated, truncated, info = env.step(HOLD)
        assert not terminated
        assert truncated == (t == T_MAX)
    assert info["flight_time_s"] == 160.0 and not info["is_success"]


# ------------------------------------------------------------------------------------- determinism
def _rollout(env, seed, steps=40):
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(99)
    out = [obs]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        out += [obs, np.array([reward]), info["gu_reported_position_m"], info["payload_left_bits"]]
        if terminated or truncated:
            obs, info = env.reset()
    return out


@pytest.mark.parametrize("knowledge", ["los", "pec"])
def test_same_seed_same_rollout(knowledge):
    kw = {"cep_m": 5.0, "report_every_step": True}
    if knowledge == "pec":
        kw["ckm"] = FakeCkm("robust")
    a = _rollout(UavCommEnv(knowledge, **kw), seed=3)
    b = _rollout(UavCommEnv(knowledge, **kw), seed=3)
    c = _rollout(UavCommEnv(knowledge, **kw), seed=4)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], c[0])


def test_reported_positions_once_per_episode_by_default():
    env = UavCommEnv("los", cep_m=5.0)
    _, info0 = env.reset(seed=1)
    assert not np.allclose(info0["gu_reported_position_m"], info0["gu_true_position_m"])
    *_, info = env.step(HOLD)
    np.testing.assert_array_equal(info["gu_reported_position_m"], info0["gu_reported_position_m"])
    assert env.scene.inside_building(info0["gu_true_position_m"]).sum() == 0


# ------------------------------------------------------------------------------------- VecEnv
def test_vecenv_equals_single_envs():
    n, seed = 3, 11
    ckm = FakeCkm("robust", offset_db=-8.0)
    kw = {
        "knowledge": "pec",
        "ckm": ckm,
        "cep_m": 10.0,
        "report_every_step": True,
        "kinematics": Kinematics(t_max_slots=12),
    }
    world_calls = []
    real_world = World.from_config(core.default_scene(), Radio(), ChannelOptions())

    class CountingWorld:  # a ChannelModel that records the size of each call
        def terms(self, uav_m, gu_m):
            return real_world.terms(uav_m, gu_m)

        def gain_db(self, uav_m, gu_m):
            world_calls.append(len(uav_m))
            return real_world.gain_db(uav_m, gu_m)

    kw["world"] = CountingWorld()
    # mission 0 has a user right below home: done at once, so the missions have unequal row counts
    true = core.default_scene().sample_ground_users(15, np.random.default_rng(5))
    true[0] = [0, 0, 249]
    options = [layout(true), {}, {}]
    vec = ckmtool.env.UavCommVecEnv(n, **kw)
    vec.seed(seed)
    vec.set_options(options)
    vec_obs = vec.reset()
    singles = [UavCommEnv(**kw) for _ in range(n)]
    obs = np.stack([e.reset(seed=seed + i, options=options[i])[0] for i, e in enumerate(singles)])
    np.testing.assert_allclose(vec_obs, obs, atol=1e-6)
    rng = np.random.default_rng(0)
    n_done, unequal = 0, False
    for _ in range(30):
        actions = rng.uniform(-1, 1, (n, 4)).astype(np.float32)
        world_calls.clear()
        ckm.calls.clear()
        per_mission = np.count_nonzero(vec._batch.payload_bits > 0, axis=1)  # users still to serve
        pairs = int(per_mission.sum())
        unequal |= len(set(per_mission)) > 1
        vec_obs, vec_rew, vec_done, vec_info = vec.step(actions)
        assert world_calls == [pairs] and ckm.calls == [(pairs * 16, 1.0)]  # one call each per step
        for i, env in enumerate(singles):
            o, r, terminated, truncated, info = env.step(actions[i])
            assert vec_rew[i] == pytest.approx(r, abs=1e-7)
            assert vec_done[i] == (terminated or truncated)
            assert vec_info[i]["TimeLimit.truncated"] == (truncated and not terminated)
            np.testing.assert_allclose(vec_info[i]["payload_left_bits"], info["payload_left_bits"])
            if terminated or truncated:
                n_done += 1
                np.testing.assert_allclose(vec_info[i]["terminal_observation"], o, atol=1e-6)
                o, _ = env.reset()
            np.testing.assert_allclose(vec_obs[i], o, atol=1e-6)
    assert n_done >= n  # auto-reset was exercised (t_max = 12 slots)
    assert unequal  # the uncertainty samples were split over missions with different numbers of users


def test_vecenv_reset_options_and_ppo_smoke():
    from stable_baselines3 import PPO

    vec = ckmtool.env.UavCommVecEnv(2, knowledge="oracle", n_users=1, **FREE)
    vec.set_options(layout([NEAR]))
    vec.reset()
    assert vec.reset_infos[1]["gu_true_position_m"].tolist() == [NEAR]
    assert vec.env_is_wrapped(gym.Wrapper) == [False, False]
    assert vec.get_attr("knowledge") == ["oracle", "oracle"]
    model = PPO("MlpPolicy", vec, n_steps=8, batch_size=16, n_epochs=1, seed=0, device="cpu")
    model.learn(16)


# ------------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"knowledge": "magic"}, "unknown knowledge 'magic'"),
        ({"knowledge": "ckm"}, "needs a plain CKM: pass ckm_path"),
        ({"knowledge": "pec"}, "needs a robust CKM: pass ckm_path"),
        ({"knowledge": "los", "cep_m": -1.0}, "cep_m .* must be >= 0"),
        ({"knowledge": "los", "cep_m": float("nan")}, "cep_m .* finite"),
        ({"knowledge": "los", "power": "turbo"}, "unknown power mode"),
        ({"knowledge": "los", "convention": "wrong"}, "unknown CEP convention"),
        ({"knowledge": "oracle", "n_users": 0}, "n_users must be"),
        ({"knowledge": "oracle", "home_radius_m": 0.0}, "home_radius_m must be > 0"),
        ({"knowledge": "pec", "ckm": FakeCkm("plain")}, "needs a robust CKM, got kind='plain'"),
        ({"knowledge": "ckm", "ckm": FakeCkm("plain"), "ckm_path": "x"}, "not both"),
        ({"knowledge": "oracle", "scene": Scene(size_m=(500, 500, 750))}, "differs from scenario.size_m"),
    ],
)
def test_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        UavCommEnv(**kwargs)


def test_bad_reset_options():
    env = UavCommEnv("oracle", n_users=2, **FREE)
    with pytest.raises(ValueError, match=r"must have shape \(2, 3\)"):
        env.reset(seed=0, options=layout([NEAR]))
    with pytest.raises(ValueError, match="needs gu_true_position_m"):
        env.reset(seed=0, options={"gu_reported_position_m": np.zeros((2, 3))})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(seed=0, options={"layout": 1})
    with pytest.raises(ValueError, match="outside the scene"):
        env.reset(seed=0, options=layout([NEAR, [2000, 0, 0]]))


def test_ckm_path_loads_a_saved_map(tmp_path):
    from ckmtool.ckm.model import Ckm, CkmArchitecture

    Ckm(CkmArchitecture(width=8, n_blocks=1, scene_dim=4), kind="plain", label_mean_db=-90.0).save(
        tmp_path / "m"
    )
    env = UavCommEnv("ckm", ckm_path=tmp_path / "m")
    env.reset(seed=0)
    obs, *_ = env.step(HOLD)
    assert obs.shape == (96,)
    with pytest.raises(ValueError, match="not a ckmtool CKM"):
        UavCommEnv("ckm", ckm_path=tmp_path / "missing")
