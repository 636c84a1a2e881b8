"""User ordering of the observation, the behaviour-cloning / DAgger warm start, the critic warm-up."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
import torch
from cli_args import ONE_SEED, TINY_ORACLE_POLICY, small
from typer.testing import CliRunner

from ckmtool.config import ConfigError, Radio, Scenario
from ckmtool.env.observation import observation_transform, priority_order, sort_users
from ckmtool.evaluation import make_layouts, rollout
from ckmtool.imitation import Demonstrations, collect, fit_actor, imitation_loss
from ckmtool.policy import TrainPolicyParams
from ckmtool.scene import Scene
from stages.cli import app


def _obs(users):
    """An observation with UAV block 0.1..0.6 and user blocks (x, y, z, alpha, eta, distance)."""
    return np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6] + [v for u in users for v in u], dtype=np.float32)


def test_priority_order_hand_case():
    obs = _obs(
        [
            (0.0, 0.0, 0.0, 1.0, 0.5, 0.10),  # 0: waiting, associated, near
            (0.1, 0.1, 0.1, 0.0, 0.0, 0.05),  # 1: served
            (0.2, 0.2, 0.2, 0.0, 1.0, 0.40),  # 2: waiting, not associated, far
            (0.3, 0.3, 0.3, 0.0, 0.7, 0.30),  # 3: waiting, not associated, nearer
            (0.4, 0.4, 0.4, 1.0, 0.2, 0.90),  # 4: waiting, associated, far
        ]
    )
    # not associated (nearest first): 3, 2; associated: 0, 4; served: 1
    assert list(priority_order(obs)) == [3, 2, 0, 4, 1]
    out = sort_users(obs)
    assert out.shape == obs.shape and out.dtype == obs.dtype
    np.testing.assert_array_equal(out[:6], obs[:6])  # UAV block untouched
    np.testing.assert_array_equal(out[6:12], obs[6 + 3 * 6 : 6 + 4 * 6])  # user 3 first


def test_sort_users_ignores_the_index_order_and_batches():
    rng = np.random.default_rng(3)
    obs = rng.random((4, 6 + 6 * 15)).astype(np.float32)
    obs[:, 6 + 3 :: 6] = rng.random((4, 15)) > 0.5  # alpha is 0 or 1
    perm = rng.permutation(15)
    permuted = np.concatenate([obs[:, :6], obs[:, 6:].reshape(4, 15, 6)[:, perm].reshape(4, -1)], axis=1)
    np.testing.assert_array_equal(sort_users(obs), sort_users(permuted))
    np.testing.assert_array_equal(sort_users(obs)[1], sort_users(obs[1]))
    assert observation_transform("index") is None
    with pytest.raises(ValueError, match="user_order"):
        observation_transform("random")


def test_imitation_loss_hand_values():
    target = torch.tensor([[0.5, 1.0, 0.0, 1.0], [0.0, 0.5, 0.0, 1.0]])
    mu = torch.tensor([[0.0, -1.0, 0.5, 1.0], [0.0, 0.0, 0.0, 1.0]])
    loss = imitation_loss(mu, target)
    # row 0: 0.25 (accel) + 0 (heading -1 and +1 are both +x) + 0.25 (phi)
    # row 1: heading off by a quarter turn: (2 / pi^2)(1 - cos(pi / 2)) = 0.2026
    assert loss[0].item() == pytest.approx(0.5, abs=1e-6)
    assert loss[1].item() == pytest.approx(2 / math.pi**2, abs=1e-6)
    # small heading errors cost about their square, like the other components
    small = imitation_loss(torch.tensor([[0.0, 0.01, 0.0, 0.0]]), torch.zeros(1, 4))
    assert small.item() == pytest.approx(1e-4, rel=1e-3)


def _one_user_kw():
    size = (1000.0, 200.0, 750.0)
    return dict(
        knowledge="oracle",
        scene=Scene(size_m=size),
        scenario=Scenario(size_m=size, n_users=1, user_height_m=(200.0, 250.0)),
        radio=Radio(p_min_dbm=-60.0),
        n_users=1,
    )


def _model(kw, **params):
    from stable_baselines3 import PPO

    from ckmtool.env import UavCommVecEnv

    p = TrainPolicyParams(knowledge="oracle", cep_m=0, n_steps=32, batch_size=32, **params)
    return PPO("MlpPolicy", UavCommVecEnv(2, **kw), seed=0, device="cpu", **p.ppo_kwargs())


def test_fit_actor_learns_the_planner_and_beats_the_untrained_actor():
    """One user in a corridor, reachable only within ~240 m: cloning 30 planner missions (the planner
    succeeds on all) must make the actor succeed where the untrained actor does not. Measured
    when written: untrained 0 %, cloned 100 % of 20 fresh layouts."""
    from ckmtool.env.core import make_config

    kw = _one_user_kw()
    cfg = make_config(**kw)
    train = make_layouts(kw["scene"], 30, 1, n_users=1, height_m=(200.0, 250.0))
    test = make_layouts(kw["scene"], 20, 2, n_users=1, height_m=(200.0, 250.0))
    demos, planner_success = collect(cfg, train)
    assert planner_success == 1.0
    assert demos.obs.shape[1] == 12 and demos.actions.shape[1] == 4 and len(demos) > 30
    model = _model(kw)
    before, _ = rollout(model, cfg, test)
    first = fit_actor(model.policy, demos, epochs=1, lr=1e-3)
    last = fit_actor(model.policy, demos, epochs=60, lr=1e-3)
    assert last < first
    after, _ = rollout(model, cfg, test)
    assert after.success.mean() > before.success.mean()
    assert after.success.mean() >= 0.8


def test_dagger_labels_the_states_the_actor_visits():
    """An actor that only hovers stays home: DAgger records those home states, labelled with the
    planner's action there (full thrust away from home)."""
    from ckmtool.env.core import make_config

    class Hover:
        def predict(self, obs, deterministic=True):
            return np.tile([-1.0, -1.0, 0.0, 1.0], (len(obs), 1)).astype(np.float32), None

    kw = _one_user_kw()
    cfg = make_config(**kw)
    layouts = make_layouts(kw["scene"], 2, 4, n_users=1, height_m=(200.0, 250.0))
    demos, success = collect(cfg, layouts, actor=Hover())
    assert success == 0.0 and len(demos) == 2 * 160  # never succeeds: every slot of both missions
    np.testing.assert_allclose(demos.obs[:, :2], 0.0)  # the UAV never left home (x = y = 0)
    assert np.all(demos.actions[:, 0] == 1.0)  # the planner's label: accelerate


def test_critic_warmup_freezes_only_the_actor():
    from stable_baselines3.common.callbacks import CallbackList

    from ckmtool.imitation import actor_parameters
    from ckmtool.policy import CriticWarmup, EpisodeLogger

    model = _model(_one_user_kw(), n_epochs=2)
    actor0 = [p.detach().clone() for p in actor_parameters(model.policy)]
    critic0 = [p.detach().clone() for p in model.policy.mlp_extractor.value_net.parameters()]
    warm = CriticWarmup(10**6)
    model.learn(total_timesteps=128, callback=CallbackList([EpisodeLogger(10**6), warm]))
    for a, b in zip(actor0, actor_parameters(model.policy), strict=True):
        assert torch.equal(a, b)
    changed = [
        not torch.equal(a, b)
        for a, b in zip(critic0, model.policy.mlp_extractor.value_net.parameters(), strict=True)
    ]
    assert any(changed)


def test_params_validation():
    with pytest.raises(ConfigError, match="user_order"):
        TrainPolicyParams(user_order="random")
    with pytest.raises(ConfigError, match="normalize_obs"):
        TrainPolicyParams(imitation_missions=10, normalize_obs=True)
    with pytest.raises(ConfigError, match="dagger_rounds"):
        TrainPolicyParams(dagger_rounds=-1)
    with pytest.raises(ConfigError, match="dagger_epochs"):
        TrainPolicyParams(dagger_epochs=0)
    with pytest.raises(ConfigError, match="dagger_select"):
        TrainPolicyParams(dagger_select="median")
    with pytest.raises(ConfigError, match="imitation_batch_size"):
        TrainPolicyParams(imitation_batch_size=0)


def test_warm_start_refits_with_dagger_epochs():
    """The cloning fit makes ``epochs`` passes, each DAgger refit ``dagger_epochs``: the report says so."""
    from ckmtool.env.core import make_config
    from ckmtool.imitation import warm_start

    kw = _one_user_kw()
    model = _model(kw)
    report = warm_start(
        model,
        make_config(**kw),
        missions=3,
        dagger_rounds=2,
        dagger_missions=2,
        epochs=3,
        lr=1e-3,
        seed=0,
        dagger_epochs=1,
        expert="planner",
        select="last",
    )
    assert [r["epochs"] for r in report] == [3, 1, 1]
    assert [r["missions"] for r in report] == [3, 2, 2]
    assert report[2]["pairs"] > report[1]["pairs"] > report[0]["pairs"] > 0
    assert [r["kept"] for r in report] == [False, False, True]


def test_warm_start_keeps_the_best_dagger_actor(monkeypatch):
    """select="best": round r's flights score the actor fitted in round r - 1 and one extra round
    scores the last; the kept weights are exactly those after the fit of the best-scored round."""
    import ckmtool.imitation as im
    from ckmtool.env.core import make_config

    kw = _one_user_kw()
    model = _model(kw)
    # flights of rounds 0..3: the expert, then the actors fitted in rounds 0, 1, 2
    scores = iter([1.0, 0.5, 0.9, 0.3])
    real_collect, fitted = im.collect, []

    def fake_collect(*args, **kwargs):
        demos, _ = real_collect(*args, **kwargs)
        return demos, next(scores)

    def recording_fit(policy, demos, **kwargs):
        loss = real_fit(policy, demos, **kwargs)
        fitted.append({k: v.detach().clone() for k, v in policy.state_dict().items()})
        return loss

    real_fit = im.fit_actor
    monkeypatch.setattr(im, "collect", fake_collect)
    monkeypatch.setattr(im, "fit_actor", recording_fit)
    report = im.warm_start(
        model, make_config(**kw), missions=2, dagger_rounds=2, dagger_missions=2, epochs=2, lr=1e-2, seed=0
    )
    assert [r["round"] for r in report] == [0, 1, 2, 3]
    assert [r["epochs"] for r in report] == [2, 2, 2, 0] and report[3]["loss"] is None
    assert [r["kept"] for r in report] == [False, True, False, False]  # round 1's actor flew 0.9
    kept = model.policy.state_dict()
    assert all(torch.equal(kept[k], fitted[1][k]) for k in kept)
    assert not all(torch.equal(kept[k], fitted[2][k]) for k in kept)


def test_demonstrations_extend():
    a = Demonstrations(np.zeros((2, 3)), np.zeros((2, 4)))
    b = Demonstrations(np.ones((1, 3)), np.ones((1, 4)))
    c = a.extend(b)
    assert len(c) == 3 and c.obs[-1, 0] == 1.0


def test_warm_start_cli_records_rounds_and_evaluate_reorders(tmp_path, params_file):
    """train-policy with a warm start and priority order writes the rounds to policy.json;
    evaluate applies the same user order (an unknown order in policy.json is refused)."""
    out = tmp_path / "art"
    common = small(params_file, out)
    runner = CliRunner()
    r = runner.invoke(
        app,
        [
            "train-policy",
            *common,
            *TINY_ORACLE_POLICY,
            "--user-order",
            "priority",
            "--imitation-missions",
            "4",
            "--dagger-rounds",
            "1",
        ],
    )
    assert r.exit_code == 0, r.output
    info = json.loads((out / "policy" / "oracle-cep0" / "policy.json").read_text())
    assert info["user_order"] == "priority"
    # the cloning, one DAgger round, and the round that scores its refit (dagger_select: best)
    assert [row["flown_by"] for row in info["imitation"]] == ["greedy", "actor", "actor"]
    assert sum(row["kept"] for row in info["imitation"]) == 1
    r = runner.invoke(
        app,
        ["evaluate", *common, *ONE_SEED, "--policies", "oracle-cep0", "--n-episodes", "2", "--no-dynamic"],
    )
    assert r.exit_code == 0, r.output
    info["user_order"] = "shuffled"
    from ckmtool.policy_io import info_digest

    info["info_sha256"] = info_digest(info)  # re-sealed: the check under test is the user order's
    (out / "policy" / "oracle-cep0" / "policy.json").write_text(json.dumps(info))
    r = runner.invoke(
        app,
        ["evaluate", *common, *ONE_SEED, "--policies", "oracle-cep0", "--n-episodes", "2", "--no-dynamic"],
    )
    assert r.exit_code != 0 and "user_order" in r.output


def _greedy_cfg():
    from ckmtool.env.core import make_config

    return make_config("oracle", scene=Scene(), n_users=2)


def _greedy_obs(users, uav=(0.0, 0.0, 0.0, 0.0)):
    """UAV (x, y, z, V) scaled; heading entries 0; users (x, y, z, alpha, eta, distance)."""
    return np.array([*uav, 0.0, 0.5] + [v for u in users for v in u], dtype=np.float32)


def test_greedy_policy_hand_cases():
    from ckmtool.planners import HOVER_ACTION, GreedyPolicy

    pol = GreedyPolicy(_greedy_cfg())
    # two waiting users, none associated: fly at the nearer one (x = 1000 m, y = 0: heading +x, u = -1)
    obs = _greedy_obs([(0.0, 1.0, 0.0, 0.0, 1.0, 0.9), (1.0, 0.0, 0.0, 0.0, 1.0, 0.7)])
    a, _ = pol.predict(obs)
    assert a[0] == pytest.approx(1.0) and a[1] == pytest.approx(-1.0) and a[2] == pytest.approx(0.0)
    # the far user is associated and receiving (payload 0.5 left): hover
    obs = _greedy_obs([(0.0, 1.0, 0.0, 1.0, 0.5, 0.9), (1.0, 0.0, 0.0, 0.0, 1.0, 0.7)])
    np.testing.assert_array_equal(pol.predict(obs)[0], HOVER_ACTION)
    # associated but nothing received (belief above, truth below P_min): keep flying at the near one
    obs = _greedy_obs([(0.0, 1.0, 0.0, 1.0, 1.0, 0.9), (1.0, 0.0, 0.0, 0.0, 1.0, 0.7)])
    assert pol.predict(obs)[0][1] == pytest.approx(-1.0)
    # everything delivered, UAV at (500, 500, 250) at rest: home is at 225 degrees, theta / pi - 1 = 0.25
    obs = _greedy_obs(
        [(0.0, 1.0, 0.0, 0.0, 0.0, 0.9), (1.0, 0.0, 0.0, 0.0, 0.0, 0.7)], uav=(0.5, 0.5, 0.0, 0.0)
    )
    a, _ = pol.predict(obs[None])
    assert a.shape == (1, 4) and a[0, 1] == pytest.approx(0.25) and a[0, 0] == pytest.approx(1.0)
    with pytest.raises(RuntimeError, match="config"):
        GreedyPolicy().predict(obs)


def test_greedy_policy_serves_the_corridor_user_and_evaluate_knows_it(tmp_path, params_file):
    from ckmtool.env.core import make_config
    from ckmtool.planners import GreedyPolicy

    kw = _one_user_kw()
    cfg = make_config(**kw)
    eps, _ = rollout(
        GreedyPolicy(), cfg, make_layouts(kw["scene"], 10, 3, n_users=1, height_m=(200.0, 250.0))
    )
    assert eps.success.all()
    common = ["--params", str(params_file), "--profile", "small", "--out", str(tmp_path / "art")]
    r = CliRunner().invoke(
        app,
        ["evaluate", *common, "--policies", "greedy,greedy-los-cep5", "--n-episodes", "2", "--no-dynamic"],
    )
    assert r.exit_code == 0, r.output
    ep = pd.read_parquet(tmp_path / "art" / "eval" / "episodes.parquet")
    assert list(dict.fromkeys(ep.policy)) == ["greedy", "greedy-los-cep5"]
    assert set(ep[ep.policy == "greedy-los-cep5"].knowledge) == {"los"}
