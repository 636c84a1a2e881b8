"""Policy training and evaluation: paired layouts, CLI, bad input (statistics: test_evaluation.py)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from cli_args import ONE_SEED, TINY_ORACLE_POLICY, small
from typer.testing import CliRunner

from ckmtool.evaluation import make_layouts, rollout
from ckmtool.scene import Scene
from stages.cli import app

runner = CliRunner()


def test_layouts_are_seeded_and_paired(rng):
    scene = Scene.random(rng=np.random.default_rng(0))
    a = make_layouts(scene, 5, 3, n_users=15)
    b = make_layouts(scene, 5, 3, n_users=15)
    for la, lb in zip(a, b, strict=True):
        np.testing.assert_array_equal(la.true_m, lb.true_m)
        np.testing.assert_array_equal(
            la.reported_m(5.0, "paper", scene.size_m), lb.reported_m(5.0, "paper", scene.size_m)
        )
        np.testing.assert_array_equal(la.reported_m(0.0, "paper", scene.size_m), la.true_m)
    # the same error direction scales with CEP (common random numbers across CEPs)
    lay = a[0]
    e5 = lay.reported_m(5.0, "paper", scene.size_m) - lay.true_m
    e10 = lay.reported_m(10.0, "paper", scene.size_m) - lay.true_m
    inside = np.all((lay.true_m + 2 * e5 > 0) & (lay.true_m + 2 * e5 < scene.size_m), axis=1)
    np.testing.assert_allclose(e10[inside], 2 * e5[inside])


class _Hover:
    """A non-learned policy: full power, no motion."""

    def predict(self, obs, deterministic=True):
        a = np.zeros((len(obs), 4), dtype=np.float32)
        a[:, 0] = -1.0
        a[:, 3] = 1.0
        return a, None


def test_rollout_same_layouts_for_every_policy():
    from ckmtool.env import UavCommEnv

    env = UavCommEnv(knowledge="oracle", cep_m=5.0)
    layouts = make_layouts(env.scene, 4, 11, n_users=15)
    eps1, traj = rollout(_Hover(), env.config, layouts, batch=3, record={0})
    eps2, _ = rollout(_Hover(), env.config, layouts, batch=4)
    pd.testing.assert_frame_equal(eps1, eps2)  # batching does not change results
    assert list(eps1.layout_seed) == [0, 1, 2, 3]
    assert (eps1.flight_time_s == 160).all() and not eps1.success.any()  # it never flies home... it is home
    assert set(traj.layout_seed) == {0} and len(traj) == 160


def test_train_policy_and_evaluate_cli(tmp_path, params_file):
    out = tmp_path / "art"
    common = ["--params", str(params_file), "--profile", "small", "--out", str(out)]
    r = runner.invoke(
        app,
        ["train-policy", *common, "--knowledge", "oracle", "--cep", "0", "--episodes", "4", "--n-envs", "2"],
    )
    assert r.exit_code == 0, r.output
    folder = out / "policy" / "oracle-cep0"
    info = json.loads((folder / "policy.json").read_text())
    assert info["observation_size"] == 96 and info["episodes"] == 4
    log = pd.read_parquet(folder / "episodes.parquet")
    assert len(log) == 4 and set(log.columns) >= {"flight_time_s", "reward", "success", "served", "energy_j"}
    flown = ["--policies", "oracle-cep0,greedy", "--n-episodes", "3"]
    r = runner.invoke(app, ["evaluate", *common, *ONE_SEED, *flown])
    assert r.exit_code == 0, r.output
    eps = pd.read_parquet(out / "eval" / "episodes.parquet")
    assert len(eps) == 6 and list(eps.layout_seed[eps.policy == "oracle-cep0"]) == [0, 1, 2]
    assert (out / "eval" / "summary.parquet").exists() and (out / "eval" / "trajectories.parquet").exists()
    # the small profile warm-starts from the greedy expert: the summary names it, the report compares
    summary = pd.read_parquet(out / "eval" / "summary.parquet").set_index("policy")
    assert summary.teacher.to_dict() == {"oracle-cep0": "greedy-oracle-cep0", "greedy": ""}
    report = (out / "eval" / "summary.md").read_text()
    assert "## Learned policies against their teachers" in report and "| oracle-cep0 | greedy | 1 |" in report


@pytest.mark.parametrize(
    "args, match",
    [
        (["train-policy", "--knowledge", "psychic"], "unknown knowledge"),
        (["train-policy", "--knowledge", "ckm", "--cep", "5"], "needs a CKM"),
        (["train-policy", "--cep", "-2", "--knowledge", "oracle"], "cep_m must be >= 0"),
        (["evaluate", "--policies", "nothing-cep0"], "no trained policy"),
    ],
)
def test_bad_input(tmp_path, params_file, args, match):
    r = runner.invoke(
        app, [*args, "--params", str(params_file), "--profile", "small", "--out", str(tmp_path / "a")]
    )
    assert r.exit_code == 2, r.output
    assert match in r.output.strip().splitlines()[-1], r.output


def test_policy_for_another_observation_size_is_refused(tmp_path, params_file):
    out = tmp_path / "art"
    common = small(params_file, out)
    assert runner.invoke(app, ["train-policy", *common, *TINY_ORACLE_POLICY]).exit_code == 0
    params_file.write_text(params_file.read_text().replace("    n_users: 15", "    n_users: 10"))
    r = runner.invoke(app, ["evaluate", *common, *ONE_SEED, "--policies", "oracle-cep0", "--n-episodes", "2"])
    assert r.exit_code == 2 and "trained for 96 observations" in r.output, r.output


class _Random:
    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)

    def predict(self, obs, deterministic=True):
        return self.rng.uniform(-1, 1, (len(obs), 4)).astype(np.float32), None


def test_tiny_ppo_beats_a_random_policy_on_one_user():
    """One user in a 1000 m x 200 m corridor, reachable only within ~240 m (P_min = -60 dBm):
    the UAV must fly out along +x, serve, and come back. 300 PPO episodes (potential shaping)
    against uniform random actions on the same 50 layouts. Measured when written: PPO mean return
    0.42 / success 52 %, random 0.28 / 32 %."""
    from ckmtool.config import ChannelOptions, Radio, Scenario
    from ckmtool.env.core import make_config
    from ckmtool.policy import TrainPolicyParams, train_ppo

    size = (1000.0, 200.0, 750.0)
    scene = Scene(size_m=size)
    kw = dict(
        knowledge="oracle",
        scene=scene,
        scenario=Scenario(size_m=size, n_users=1, user_height_m=(200.0, 250.0)),
        radio=Radio(p_min_dbm=-60.0),
        n_users=1,
        channel_options=ChannelOptions(ground_reflection=False),  # free space, as written (no ground ray)
    )
    p = TrainPolicyParams(
        knowledge="oracle",
        cep_m=0,
        episodes=300,
        n_envs=8,
        learning_rate=1e-3,
        n_steps=64,
        batch_size=256,
        n_epochs=5,
        reward_shaping="potential",
        log_std_init=-1.0,
    )
    model, _, log, *_ = train_ppo(kw, p, seed=0)
    assert len(log) == 300
    layouts = make_layouts(scene, 50, 5, n_users=1, height_m=(200.0, 250.0))
    cfg = make_config(**kw)
    ppo, _ = rollout(model, cfg, layouts)
    rand, _ = rollout(_Random(0), cfg, layouts)
    assert ppo.reward.mean() > rand.reward.mean()
    assert ppo.success.mean() > rand.success.mean()


def test_belief_planner_runs_and_bad_planner_name(tmp_path, params_file):
    common = ["--params", str(params_file), "--profile", "small", "--out", str(tmp_path / "art")]
    r = runner.invoke(
        app, ["evaluate", *common, "--policies", "planner-los-cep5", "--n-episodes", "2", "--no-dynamic"]
    )
    assert r.exit_code == 0, r.output
    eps = pd.read_parquet(tmp_path / "art" / "eval" / "episodes.parquet")
    assert set(eps.knowledge) == {"los"} and set(eps.cep_m) == {5.0}
    r = runner.invoke(app, ["evaluate", *common, "--policies", "planner-los", "--no-dynamic"])
    assert r.exit_code == 2 and "planner-<knowledge>-cep<k>" in r.output, r.output
