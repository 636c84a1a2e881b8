"""Link feedback (``link_feedback=True``, project issue 10): the observation fields, the checkers,
the paper's layout untouched, and the greedy expert without livelock."""

from __future__ import annotations

import json
import warnings

import gymnasium as gym
import numpy as np
import pytest
from cli_args import ONE_SEED
from typer.testing import CliRunner

from ckmtool.channel.world import ChannelTerms
from ckmtool.config import ConfigError
from ckmtool.env import UavCommEnv
from ckmtool.env.core import MissionBatch, make_config
from ckmtool.env.observation import observation_transform, priority_order, sort_users
from ckmtool.env.spaces import (
    HOVER_ACTION,
    LINK_DELIVERED,
    LINK_FAILED,
    LINK_NOT_TRIED,
    ActionCodec,
    ObsLayout,
)
from ckmtool.evaluation import make_layouts, rollout
from ckmtool.planners import GreedyPolicy, OraclePlanner
from ckmtool.policy import TrainPolicyParams
from ckmtool.scene import Scene
from stages.cli import app

GOOD_DB, BAD_DB = -60.0, -120.0  # at P_max = 26 dBm: -34 dBm (delivers) and -94 dBm (below P_min)


class ConstantBelief:
    """The UAV believes every link is good (-60 dB)."""

    name = "constant"

    def predict_gain_db(self, uav_m, gu_m, *, ctx):
        return np.full(len(np.atleast_2d(gu_m)), GOOD_DB)


class PatchyWorld:
    """A true channel that is good only within 20 m (horizontally) of the user, and for the user at
    ``A`` also while the UAV is at 100 < x < 150 m: the UAV passing there delivers part of A's
    payload, brakes, and is out of A's reach again."""

    A = np.array([300.0, 0.0, 0.0])
    B = np.array([700.0, 0.0, 0.0])

    def gain_db(self, uav_m, gu_m):
        uav, gu = np.atleast_2d(uav_m), np.atleast_2d(gu_m)
        near = np.linalg.norm(uav[:, :2] - gu[:, :2], axis=1) < 20.0
        is_a = np.all(gu == self.A, axis=1)
        patch = is_a & (uav[:, 0] > 100.0) & (uav[:, 0] < 150.0)
        return np.where(near | patch, GOOD_DB, BAD_DB)

    def terms(self, uav_m, gu_m) -> ChannelTerms:  # pragma: no cover - not used by the env
        raise NotImplementedError


def _patchy_env(feedback: bool) -> UavCommEnv:
    return UavCommEnv(
        "oracle",
        scene=Scene(),
        n_users=2,
        world=PatchyWorld(),
        predictor=ConstantBelief(),
        link_feedback=feedback,
    )


def _fly_greedy(env: UavCommEnv):
    obs, info = env.reset(seed=0, options={"gu_true_position_m": [PatchyWorld.A, PatchyWorld.B]})
    policy = GreedyPolicy(env.config)
    for _ in range(env.kinematics.t_max_slots):
        action, _ = policy.predict(obs)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    return terminated, info


# ------------------------------------------------------------------------------------- layout
def test_layout_sizes_views_and_the_ambiguous_length():
    paper, fb = ObsLayout(15), ObsLayout(15, feedback=True)
    assert (paper.size, fb.size) == (96, 126) and (paper.user_block, fb.user_block) == (6, 8)
    assert make_config("oracle", scene=Scene(), link_feedback=True).obs_dim == 126
    assert make_config("oracle", scene=Scene()).obs_layout == paper
    obs = np.arange(2 * fb.size, dtype=float).reshape(2, -1)
    users = fb.users(obs)
    assert users.shape == (2, 15, 8) and users[0, 1, fb.LAST_BITS] == 6 + 8 + 6
    np.testing.assert_array_equal(fb.with_users(obs, users), obs)
    # 126 = 6 + 8 * 15 = 6 + 6 * 20: the length alone does not say which layout it is
    assert ObsLayout.of(obs, feedback=True) == fb and ObsLayout.of(obs) == ObsLayout(20)
    with pytest.raises(ValueError, match="6 \\+ 8"):
        ObsLayout.of(np.zeros(100), feedback=True)
    with pytest.raises(ValueError, match="6 \\+ 8"):
        fb.users(np.zeros(96))
    with pytest.raises(ValueError, match="link_feedback"):
        make_config("oracle", scene=Scene(), link_feedback="yes")


def test_feedback_fields_delivered_failed_and_untried_by_hand():
    cfg = make_config("oracle", scene=Scene(), n_users=3, link_feedback=True)
    mb = MissionBatch(cfg, 2)
    gens = [np.random.default_rng(k) for k in range(2)]
    mb.reset_rows([0, 1], gens)
    lay = cfg.obs_layout
    users = lay.users(mb.observation())
    assert np.all(users[..., lay.LAST_BITS] == 0) and np.all(users[..., lay.LINK] == LINK_NOT_TRIED)
    # mission 0: user 0 received 2.6 Mbit, user 1 was associated but got nothing, user 2 untried
    mb.association[0] = [True, True, False]
    mb.bits_delivered[0] = [2.6e6, 0.0, 0.0]
    users = lay.users(mb.observation())
    np.testing.assert_allclose(users[0, :, lay.LAST_BITS], [0.1, 0.0, 0.0], rtol=1e-6)
    assert users[0, :, lay.LINK].tolist() == [LINK_DELIVERED, LINK_FAILED, LINK_NOT_TRIED] == [1.0, 0.5, 0.0]
    assert np.all(users[1, :, lay.LINK] == LINK_NOT_TRIED)
    # the paper's fields are the paper's encoding, bit for bit
    paper = ObsLayout(3).encode(mb)
    np.testing.assert_array_equal(users[..., : ObsLayout.USER_BLOCK], ObsLayout(3).users(paper))
    np.testing.assert_array_equal(lay.uav(mb.observation()), ObsLayout(3).uav(paper))


def test_feedback_from_a_real_slot_delivered_and_failed():
    env = _patchy_env(True)
    obs, _ = env.reset(seed=0, options={"gu_true_position_m": [[10.0, 0.0, 0.0], PatchyWorld.B]})
    obs, *_, info = env.step(np.array([-1.0, -1.0, 0.0, 1.0], dtype=np.float32))  # at home, full power
    users = env.config.obs_layout.users(obs)
    lay = env.config.obs_layout
    assert info["association"].tolist() == [True, True]  # believed good for both
    assert users[:, lay.LINK].tolist() == [LINK_DELIVERED, LINK_FAILED]
    expected = info["bits_delivered"][0] / env.radio.payload_bits
    assert users[0, lay.LAST_BITS] == pytest.approx(expected, rel=1e-6) and users[1, lay.LAST_BITS] == 0


def test_feedback_env_passes_both_checkers():
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    from ckmtool.env import ENV_ID, UavCommVecEnv

    for knowledge in ("oracle", "los"):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            env = gym.make(ENV_ID, knowledge=knowledge, cep_m=5.0, link_feedback=True)
            gym_check(env.unwrapped)
            sb3_check(env.unwrapped)
        assert env.observation_space.shape == (126,)
    vec = UavCommVecEnv(3, knowledge="oracle", link_feedback=True)
    vec.seed(0)
    assert vec.reset().shape == (3, 126) and vec.observation_space.shape == (126,)


def test_feedback_off_is_the_paper_observation():
    """Same seed, same actions: the default env and link_feedback=False give identical observations,
    and the feedback env's paper fields are the same values."""
    envs = [UavCommEnv("los", cep_m=5.0), UavCommEnv("los", cep_m=5.0, link_feedback=False)]
    fb = UavCommEnv("los", cep_m=5.0, link_feedback=True)
    obs = [e.reset(seed=3)[0] for e in (*envs, fb)]
    rng = np.random.default_rng(0)
    for _ in range(30):
        assert obs[0].shape == (96,)
        np.testing.assert_array_equal(obs[0], obs[1])
        np.testing.assert_array_equal(
            ObsLayout(15).users(obs[0]), fb.config.obs_layout.users(obs[2])[:, : ObsLayout.USER_BLOCK]
        )
        a = rng.uniform(-1, 1, 4).astype(np.float32)
        obs = [e.step(a)[0] for e in (*envs, fb)]


# ------------------------------------------------------------------------------------- user order
def test_priority_order_with_feedback_follows_the_link():
    lay = ObsLayout(4, feedback=True)
    obs = np.zeros(lay.size)
    users = lay.users(obs)  # a view: fill it in place
    obs[lay.X], obs[lay.Y] = 0.5, 0.5
    users[:, lay.GU_X] = [0.5, 0.9, 0.2, 0.6]
    users[:, lay.GU_Y] = 0.5
    users[:, lay.PAYLOAD] = [0.5, 1.0, 1.0, 0.0]
    users[:, lay.ALPHA] = [1.0, 0.0, 1.0, 0.0]
    users[:, lay.LINK] = [LINK_FAILED, LINK_NOT_TRIED, LINK_DELIVERED, LINK_NOT_TRIED]
    users[:, lay.DISTANCE] = [0.1, 0.3, 0.2, 0.05]
    # user 0 is right below and failing (given up from here), 2 is delivering, 3 is served
    assert list(priority_order(obs, feedback=True)) == [1, 2, 0, 3]
    out = sort_users(obs, feedback=True)
    np.testing.assert_array_equal(lay.users(out), lay.users(obs)[[1, 2, 0, 3]])
    np.testing.assert_array_equal(observation_transform("priority", feedback=True)(obs), out)
    assert observation_transform("index", feedback=True) is None
    # the paper's layout keeps the paper's order
    paper = ObsLayout(4)
    pobs = paper.with_users(obs[None, :6], users[None, :, :6])[0]
    assert list(priority_order(pobs)) == [1, 0, 2, 3]


# ------------------------------------------------------------------------------------- experts
def test_greedy_livelocks_without_feedback_and_finishes_with_it():
    """Belief says both links are good; A is truly good only right above it and on a patch on the
    way, where it receives part of its payload. Without feedback the greedy expert hovers where it
    braked (alpha = 1, 0 < eta < 1) until T_max; with feedback it flies on and finishes."""
    done, info = _fly_greedy(_patchy_env(False))
    left = info["payload_left_bits"] / 26e6
    assert not done and info["t"] == 160
    assert 0 < left[0] < 1 and left[1] == 1 and info["speed_mps"] == 0.0  # hovering, A partly served
    assert 100 < info["uav_position_m"][0] < 300 and info["failed_attempts"] > 100

    done, info = _fly_greedy(_patchy_env(True))
    assert done and info["is_success"] and info["t"] < 100


class NearGoodWorld:
    """True links are good within 300 m (horizontally) of the user, bad beyond."""

    def gain_db(self, uav_m, gu_m):
        uav, gu = np.atleast_2d(uav_m), np.atleast_2d(gu_m)
        return np.where(np.linalg.norm(uav[:, :2] - gu[:, :2], axis=1) < 300.0, GOOD_DB, BAD_DB)

    def terms(self, uav_m, gu_m) -> ChannelTerms:  # pragma: no cover - not used by the env
        raise NotImplementedError


def test_greedy_delivers_on_the_move_with_feedback():
    """Slot 1 (hovering at home): A, 100 m away, receives bits; B, 700 m away, fails. The feedback
    greedy does not stay for A: it flies at B at full thrust (heading +x: action -1; thrust from
    rest +1), while A's link keeps delivering on the way."""
    env = UavCommEnv(
        "oracle",
        scene=Scene(),
        n_users=2,
        world=NearGoodWorld(),
        predictor=ConstantBelief(),
        link_feedback=True,
    )
    home = env.config.home_m
    a, b = home + [100.0, 0.0, 0.0], home + [700.0, 0.0, 0.0]
    a[2] = b[2] = 0.0
    obs, _ = env.reset(seed=0, options={"gu_true_position_m": [a, b]})
    obs, *_ = env.step(HOVER_ACTION)
    users = env.config.obs_layout.users(obs)
    assert users[0, env.config.obs_layout.LINK] == 1.0 and users[1, env.config.obs_layout.LINK] == 0.5
    action, _ = GreedyPolicy(env.config).predict(obs)
    assert action[ActionCodec.ACCEL] == pytest.approx(1.0)
    assert action[ActionCodec.HEADING] == pytest.approx(-1.0, abs=1e-6)  # theta = 0: towards +x
    obs, *_ = env.step(action)
    assert env.config.obs_layout.users(obs)[0, env.config.obs_layout.LAST_BITS] > 0  # A served on the move


def test_greedy_without_feedback_is_unchanged_by_the_option_plumbing():
    """The paper's greedy: same roll-outs whether link_feedback is left out or False."""
    cfgs = [make_config("los", cep_m=5.0), make_config("los", cep_m=5.0, link_feedback=False)]
    layouts = make_layouts(cfgs[0].scene, 6, 11, n_users=15)
    a, b = (rollout(GreedyPolicy(c), c, layouts, batch=3)[0] for c in cfgs)
    assert a.equals(b)


def test_planner_cuts_a_silent_hover_short_with_feedback():
    """OraclePlanner (belief mode) cannot livelock -- every hover is bounded -- and with feedback it
    leaves a waypoint whose users receive nothing after ``feedback_patience`` slots instead of
    ``max_hover_slots``. The belief (good everywhere) puts one waypoint next to home, where the
    truth serves nobody."""
    left_home_at = {}
    for feedback in (False, True):
        env = _patchy_env(feedback)
        obs, _ = env.reset(seed=0, options={"gu_true_position_m": [PatchyWorld.A, PatchyWorld.B]})
        planner = OraclePlanner(use_belief=True)
        planner.begin(
            env.config, env.unwrapped._batch.gu_true_m.copy(), env.unwrapped._batch.gu_reported_m.copy()
        )
        for t in range(env.kinematics.t_max_slots):
            action, _ = planner.predict(obs)
            obs, _, terminated, truncated, info = env.step(action)
            if info["speed_mps"] > 0:
                left_home_at[feedback] = t
                break
    assert left_home_at[False] >= planner.max_hover_slots
    assert left_home_at[True] <= planner.feedback_patience + 2


# ------------------------------------------------------------------------------------- pipeline
def test_params_validation():
    assert TrainPolicyParams().link_feedback is False  # the paper
    with pytest.raises(ConfigError, match="link_feedback"):
        TrainPolicyParams(link_feedback="yes")


def test_train_policy_records_feedback_and_evaluate_flies_with_it(tmp_path, params_file):
    """train-policy with link feedback (and a warm start on the priority order) records it in
    policy.json; evaluate builds the feedback env for that run (else the observation sizes clash)."""
    out = tmp_path / "art"
    common = ["--params", str(params_file), "--profile", "small", "--out", str(out)]
    runner = CliRunner()
    train = ["train-policy", *common, "--knowledge", "oracle", "--cep", "0", "--episodes", "2"]
    train += ["--n-envs", "2", "--user-order", "priority", "--imitation-missions", "3"]
    r = runner.invoke(app, [*train, "--set", "train_policy.link_feedback=true"])
    assert r.exit_code == 0, r.output
    info = json.loads((out / "policy" / "oracle-cep0" / "policy.json").read_text())
    assert info["link_feedback"] is True and info["observation_size"] == 6 + 8 * info["n_users"]
    assert info["params"]["train_policy"]["link_feedback"] is True
    r = runner.invoke(
        app,
        ["evaluate", *common, *ONE_SEED, "--policies", "oracle-cep0", "--n-episodes", "2", "--no-dynamic"],
    )
    assert r.exit_code == 0, r.output
