"""The ``target`` heading frame (ckmtool.env.frames): hand values, the training wrapper, the warm
start's labels, evaluate, export-sb3 and the checkpoint state."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from cli_args import TINY_ORACLE_POLICY, small
from typer.testing import CliRunner

from ckmtool.config import ConfigError
from ckmtool.env.frames import FramedPolicy, TargetHeading
from ckmtool.env.spaces import ActionCodec, ObsLayout
from ckmtool.policy import TrainPolicyParams
from stages.cli import app


def _obs(uav_xy, users, size=(1000.0, 1000.0)):
    """One observation [1, D] (no feedback): UAV at ``uav_xy`` [m], users ``(x, y, payload share)``."""
    layout = ObsLayout(len(users))
    obs = np.zeros((1, layout.size), dtype=np.float32)
    obs[0, layout.X], obs[0, layout.Y] = uav_xy[0] / size[0], uav_xy[1] / size[1]
    u = layout.users(obs)
    for i, (x, y, share) in enumerate(users):
        u[0, i, layout.GU_X], u[0, i, layout.GU_Y], u[0, i, layout.PAYLOAD] = x / size[0], y / size[1], share
    return obs


def test_bearing_hand_values():
    frame = TargetHeading(2, False, (1000.0, 1000.0))
    # target = first block (user at +x of the UAV): bearing 0; the second block is ignored
    assert frame.bearing_rad(_obs((500, 500), [(800, 500, 1.0), (500, 100, 1.0)]))[0] == pytest.approx(
        0.0, abs=1e-6
    )
    # nothing left: home (0, 0) from (500, 500) is at -3 pi / 4
    done = _obs((500, 500), [(800, 500, 0.0), (500, 100, 0.0)])
    assert frame.bearing_rad(done)[0] == pytest.approx(-3 * math.pi / 4, abs=1e-6)
    # a non-square scene: positions are scaled by (Lx, Ly) = (2000, 1000) m before the angle
    wide = TargetHeading(1, False, (2000.0, 1000.0))
    obs = _obs((1000, 500), [(1500, 1000, 1.0)], size=(2000.0, 1000.0))
    assert wide.bearing_rad(obs)[0] == pytest.approx(math.pi / 4, abs=1e-6)


def test_to_env_and_back_by_hand():
    frame = TargetHeading(1, False, (1000.0, 1000.0))
    obs = _obs((500, 500), [(500, 900, 1.0)])  # target straight north: bearing pi / 2
    rel = np.array([[0.3, 0.0, 0.1, 1.0], [0.3, 0.5, 0.1, 1.0], [0.3, -1.0, 0.1, 1.0]], dtype=np.float32)
    env = frame.to_env(np.repeat(obs, 3, axis=0), rel)
    # theta = pi/2 + u pi: pi/2 (action -0.5), pi (action 0), -pi/2 = 3 pi/2 (action +0.5)
    assert env[:, ActionCodec.HEADING] == pytest.approx([-0.5, 0.0, 0.5], abs=1e-6)
    assert np.array_equal(env[:, [0, 2, 3]], rel[:, [0, 2, 3]])  # only the heading changes
    rng = np.random.default_rng(0)
    many = np.repeat(obs, 50, axis=0)
    x = rng.uniform(-0.999, 0.999, (50, 4)).astype(np.float32)
    assert frame.from_env(many, frame.to_env(many, x)) == pytest.approx(x, abs=1e-5)


def test_framed_policy_flies_at_the_target():
    """A policy that always says "straight at the target, full thrust" reaches a user the
    environment's frame would need a heading of pi/2 for; its single-observation call keeps shape."""
    from ckmtool.env.core import make_config
    from ckmtool.evaluation import make_layouts, rollout
    from ckmtool.scene import Scene

    class Straight:
        def predict(self, obs, deterministic=True):
            return np.tile([1.0, 0.0, 0.0, 1.0], (len(np.atleast_2d(obs)), 1)).astype(np.float32), None

    cfg = make_config("oracle", scene=Scene(), n_users=1)
    policy = FramedPolicy(Straight(), TargetHeading.of(cfg))
    one, _ = policy.predict(_obs((0, 0), [(0, 700, 1.0)])[0])
    assert one.shape == (4,) and one[ActionCodec.HEADING] == pytest.approx(-0.5, abs=1e-6)
    layouts = make_layouts(cfg.scene, 3, 11, n_users=1)
    eps, _ = rollout(policy, cfg, layouts, batch=3)
    assert eps.served.min() == 1  # it reached every user (and did not hover: home is not reached)


def test_params_validation():
    with pytest.raises(ConfigError, match="heading_frame"):
        TrainPolicyParams(heading_frame="relative")
    with pytest.raises(ConfigError, match="user_order: priority"):
        TrainPolicyParams(heading_frame="target", user_order="index")


def test_wrapper_and_warm_start_labels_in_the_target_frame():
    """Training stack: VecTargetHeading turns a relative heading of 0 into the bearing of the first
    sorted user; the warm start stores the greedy expert's labels in the relative frame, where
    flying at the target is ~0, and its checkpoint state round-trips."""
    from ckmtool.env.core import make_config
    from ckmtool.imitation import collect
    from ckmtool.policy import VecTargetHeading, make_training_env
    from ckmtool.resume import _layer_state, _restore_layer
    from ckmtool.scene import Scene

    kw = dict(knowledge="oracle", scene=Scene(), n_users=3, link_feedback=True)
    params = TrainPolicyParams(
        knowledge="oracle",
        cep_m=0,
        n_envs=2,
        heading_frame="target",
        user_order="priority",
        link_feedback=True,
    )
    venv = make_training_env(kw, params, seed=3)
    layer = venv
    while not isinstance(layer, VecTargetHeading):
        layer = layer.venv
    obs = venv.reset()
    sent = []
    inner = layer.venv
    real = inner.step_async
    inner.step_async = lambda a: (sent.append(np.array(a)), real(a))[1]
    venv.step(np.tile([1.0, 0.0, 0.0, 1.0], (2, 1)).astype(np.float32))
    expected = layer.frame.to_env(obs, np.tile([1.0, 0.0, 0.0, 1.0], (2, 1)))
    assert np.allclose(sent[0], expected)
    state = _layer_state(layer)
    saved = state["last_obs"].copy()
    layer.last_obs = None
    _restore_layer(layer, state)
    assert np.array_equal(layer.last_obs, saved)

    from ckmtool.env.observation import observation_transform
    from ckmtool.evaluation import make_layouts

    cfg = make_config(**kw)
    demos, success = collect(
        cfg,
        make_layouts(cfg.scene, 4, 5, n_users=3),
        transform=observation_transform("priority", feedback=True),
        frame=TargetHeading.of(cfg),
    )
    flying = demos.actions[:, ActionCodec.ACCEL] > 0.5  # accelerating: heading straight at the target
    assert success == 1.0 and flying.any()
    assert np.abs(demos.actions[flying, ActionCodec.HEADING]).max() < 1e-4


def test_cli_records_the_frame_evaluate_flies_it_export_refuses(tmp_path, params_file):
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
            "3",
            "--set",
            "train_policy.heading_frame=target",
        ],
    )
    assert r.exit_code == 0, r.output
    info = json.loads((out / "policy" / "oracle-cep0" / "policy.json").read_text())
    assert info["heading_frame"] == "target"
    r = runner.invoke(
        app,
        [
            "evaluate",
            *common,
            "--policies",
            "oracle-cep0",
            "--n-episodes",
            "2",
            "--no-dynamic",
            "--policy-seeds",
            "",
        ],
    )
    assert r.exit_code == 0, r.output
    r = runner.invoke(
        app, ["export-sb3", "oracle-cep0", "--artifacts", str(out), "--out", str(tmp_path / "x.zip")]
    )
    assert r.exit_code != 0 and "heading" in r.output and not (tmp_path / "x.zip").exists()
