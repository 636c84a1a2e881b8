"""Exact resume of train-policy (ckmtool.resume): a run killed after a checkpoint and started again
ends byte for byte as the uninterrupted run; checkpoints are safe files (planted pickles never run).

Set-ups are chosen so that the checkpoint falls inside episodes (``n_steps`` does not divide the
160-slot missions): a checkpoint at an episode boundary would not exercise the mid-episode state.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from cli_args import TINY_ORACLE_POLICY, small
from test_env import FakeCkm
from test_policy_io import Payload

from ckmtool.artifacts import file_sha256
from ckmtool.policy import KILL_ENV, TrainPolicyParams, train_ppo
from ckmtool.policy_io import info_digest, read_policy_info
from ckmtool.resume import CheckpointError, check_checkpointable, load_checkpoint
from ckmtool.scene import Scene

ROOT = Path(__file__).resolve().parents[1]

# pec draws uncertainty samples every slot from each mission's generator; CEP 5 m draws reports at
# every reset; offset compensation, potential shaping, priority order and VecNormalize (observations
# and rewards) all carry state from slot to slot; the critic warm-up spans the first checkpoint.
ENV = dict(
    knowledge="pec", cep_m=5.0, ckm=FakeCkm("robust", offset_db=-3.0), scene=Scene(), compensation="offset"
)
PARAMS = TrainPolicyParams(
    knowledge="pec",
    cep_m=5.0,
    episodes=6,
    n_envs=2,
    n_steps=48,
    batch_size=32,
    n_epochs=2,
    checkpoint_every_episodes=2,
    normalize_obs=True,
    reward_shaping="potential",
    user_order="priority",
    compensation="offset",
    critic_warmup_episodes=3,
    net_arch_pi=(32,),
    net_arch_vf=(32,),
)


class Killed(Exception):
    """Stands for the SIGKILL of the CLI tests (in process: nothing after the raise runs)."""


def _raise_after_checkpoint(n: int):
    """A stand-in for ``ckmtool.policy._kill_point`` that raises after the ``n``-th checkpoint."""

    def kill_point(event, count):
        if event == "checkpoint" and count == n:
            raise Killed

    return kill_point


def _tensor_bytes(tree) -> bytes:
    """The values, dtypes and shapes of every tensor in a (nested) state dict, in its order.

    Values, not ``torch.save`` bytes: pickling memoises Python objects by identity, so two equal
    optimizer states (one loaded from a checkpoint) can serialise differently.
    """
    import torch

    if isinstance(tree, torch.Tensor):
        t = tree.detach().cpu().contiguous()
        return f"{t.dtype}{tuple(t.shape)}".encode() + t.numpy().tobytes()
    if isinstance(tree, dict):
        return b"".join(repr(k).encode() + _tensor_bytes(v) for k, v in tree.items())
    if isinstance(tree, list | tuple):
        return b"".join(_tensor_bytes(v) for v in tree)
    return repr(tree).encode()


def _state_bytes(result) -> dict:
    """Every number the rest of the run would use: weights, Adam state, VecNormalize statistics."""
    venv = vars(result.venv)
    rms = {k: venv[k] for k in ("obs_rms", "ret_rms") if k in venv}
    return {
        "policy": _tensor_bytes(result.model.policy.state_dict()),
        "optimizer": _tensor_bytes(result.model.policy.optimizer.state_dict()),
        **{k: r.mean.tobytes() + r.var.tobytes() + repr(r.count).encode() for k, r in rms.items()},
        "timesteps": result.model.num_timesteps,
    }


@pytest.fixture(scope="module")
def uninterrupted():
    """The reference: the run in one go, without checkpoints."""
    import torch

    # module fixtures run before conftest's per-test one; the thread count changes torch's sums
    torch.set_num_threads(1)
    return train_ppo(ENV, PARAMS, seed=4)


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    """The checkpoint a run left when it was killed right after its first checkpoint."""
    import torch

    import ckmtool.policy as policy

    torch.set_num_threads(1)
    ckpt = tmp_path_factory.mktemp("killed") / "ckpt"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(policy, "_kill_point", _raise_after_checkpoint(1))
        with pytest.raises(Killed):
            train_ppo(ENV, PARAMS, seed=4, checkpoint_dir=ckpt, fingerprint="run")
    return ckpt


@pytest.fixture
def checkpoint(killed, tmp_path) -> Path:
    """A fresh copy of the killed run's checkpoint (tests may resume from it or tamper with it)."""
    dst = tmp_path / "ckpt"
    shutil.copytree(killed, dst)
    return dst


def test_killed_and_resumed_equals_uninterrupted(uninterrupted, checkpoint):
    saved = json.loads((checkpoint / "checkpoint.json").read_text())
    assert 2 <= saved["episodes"] < PARAMS.episodes
    with np.load(checkpoint / "state.npz") as state:  # mid-episode: the missions' clocks are not 0
        assert np.all(state["state.env.4.batch.t"] > 0)
    resumed = train_ppo(ENV, PARAMS, seed=4, checkpoint_dir=checkpoint, fingerprint="run")
    assert resumed.resumed_from_episode == [saved["episodes"]]
    assert _state_bytes(resumed) == _state_bytes(uninterrupted)
    assert resumed.episodes.equals(uninterrupted.episodes)


def test_resumed_twice_equals_uninterrupted_and_records_both(uninterrupted, checkpoint, monkeypatch):
    import ckmtool.policy as policy

    first = json.loads((checkpoint / "checkpoint.json").read_text())["episodes"]
    monkeypatch.setattr(policy, "_kill_point", _raise_after_checkpoint(1))
    with pytest.raises(Killed):  # the resumed run is killed after its first checkpoint of its own
        train_ppo(ENV, PARAMS, seed=4, checkpoint_dir=checkpoint, fingerprint="run")
    second = json.loads((checkpoint / "checkpoint.json").read_text())["episodes"]
    monkeypatch.undo()
    resumed = train_ppo(ENV, PARAMS, seed=4, checkpoint_dir=checkpoint, fingerprint="run")
    assert first < second and resumed.resumed_from_episode == [first, second]
    assert _state_bytes(resumed) == _state_bytes(uninterrupted)
    assert resumed.episodes.equals(uninterrupted.episodes)


def test_another_runs_checkpoint_is_not_used(checkpoint):
    assert load_checkpoint(checkpoint, "run") is not None
    assert load_checkpoint(checkpoint, "another run") is None
    assert load_checkpoint(checkpoint.parent / "none", "run") is None


# ------------------------------------------------------------------------------------------ completeness
def _stack(seed: int):
    from ckmtool.policy import make_training_env

    venv = make_training_env(ENV, PARAMS, seed)
    venv.reset()
    rng = np.random.default_rng(seed)
    for _ in range(37):  # mid-episode, with some links delivered and some failed
        venv.step(rng.uniform(-1, 1, (PARAMS.n_envs, 4)).astype(np.float32))
    return venv


def _same(a, b, where: str) -> None:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=where)
        assert np.asarray(a).dtype == np.asarray(b).dtype, where
    elif isinstance(a, np.random.Generator):
        assert a.bit_generator.state == b.bit_generator.state, where
    elif isinstance(a, dict):
        assert set(a) == set(b), where
        for k in a:
            _same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{i}]")
    elif hasattr(a, "__dict__") and type(a).__module__.startswith(("ckmtool", "stable_baselines3")):
        _same(vars(a), vars(b), where)
    else:
        assert a == b, where


# attributes that are not state (shared settings, objects below the layer) or documented as not restored
NOT_STATE = {"venv", "config", "class_attributes", "t_start", "results_writer", "reset_infos", "_transform"}


def test_restore_reproduces_every_attribute_of_the_wrapper_stack():
    """Every attribute of every layer (and of the missions and the compensation) after a restore
    equals the original's, so no state can be forgotten when a field is added."""
    from ckmtool.resume import _layer_state, _layers, _restore_layer

    original, fresh = _stack(0), _stack(1)
    for a, b in zip(_layers(original), _layers(fresh), strict=True):
        _restore_layer(b, _layer_state(a))
    for a, b in zip(_layers(original), _layers(fresh), strict=True):
        attrs = set(vars(a)) - NOT_STATE
        assert attrs == set(vars(b)) - NOT_STATE
        for name in attrs:
            _same(getattr(a, name), getattr(b, name), f"{type(a).__name__}.{name}")
    # and they step on identically
    action = np.full((PARAMS.n_envs, 4), 0.3, dtype=np.float32)
    for _ in range(5):
        (oa, ra, da, _), (ob, rb, db, _) = original.step(action), fresh.step(action)
        np.testing.assert_array_equal(oa, ob)
        np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(da, db)


def test_an_unknown_wrapper_is_refused_before_training():
    from stable_baselines3.common.vec_env import VecEnvWrapper

    from ckmtool.policy import make_training_env

    class Stateful(VecEnvWrapper):
        def reset(self):
            return self.venv.reset()

        def step_wait(self):
            return self.venv.step_wait()

    with pytest.raises(TypeError, match="cannot checkpoint a Stateful"):
        check_checkpointable(Stateful(make_training_env(ENV, PARAMS, 0)))


# ------------------------------------------------------------------------------------------ safety
def _reseal(folder: Path, name: str) -> None:
    """Record the SHA-256 of a replaced file and re-seal checkpoint.json, as an attacker would."""
    info = json.loads((folder / "checkpoint.json").read_text())
    if name in info["files"]:
        info["files"][name] = file_sha256(folder / name)
    info["info_sha256"] = info_digest(info)
    (folder / "checkpoint.json").write_text(json.dumps(info))


def _plant(folder: Path, name: str, marker: Path) -> None:
    import torch

    if name.endswith(".pt"):
        torch.save({"w": Payload(marker)}, folder / name)
    elif name.endswith(".npz"):
        with np.load(folder / name) as npz:
            arrays = {k: npz[k] for k in npz.files}
        first = sorted(arrays)[0]
        arrays[first] = np.array([Payload(marker)], dtype=object)
        with open(folder / name, "wb") as fh:
            np.savez(fh, **arrays)
    elif name == "checkpoint.json":
        (folder / name).write_bytes(pickle.dumps(Payload(marker)))
        return
    _reseal(folder, name)


@pytest.mark.parametrize(
    ("name", "match"),
    [
        ("policy.pt", "policy.pt is not a plain state dict"),
        ("training.pt", "training.pt is not a plain state dict"),
        ("state.npz", "state.npz is not plain arrays"),
        ("checkpoint.json", "checkpoint.json is not a JSON file"),
    ],
)
def test_a_payload_in_any_checkpoint_file_never_runs(checkpoint, tmp_path, name, match):
    marker = tmp_path / "PWNED"
    _plant(checkpoint, name, marker)
    with pytest.raises(CheckpointError, match=match):
        load_checkpoint(checkpoint, "run")
    assert not marker.exists()


@pytest.mark.parametrize("name", ["policy.pt", "training.pt", "state.npz"])
def test_a_modified_checkpoint_file_is_refused_by_its_hash(checkpoint, name):
    data = bytearray((checkpoint / name).read_bytes())
    data[-1] ^= 1
    (checkpoint / name).write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match=f"{name} does not match the SHA-256 in checkpoint.json"):
        load_checkpoint(checkpoint, "run")


def test_a_modified_checkpoint_json_is_refused(checkpoint):
    info = json.loads((checkpoint / "checkpoint.json").read_text())
    info["rows"] = info["rows"][:1]
    (checkpoint / "checkpoint.json").write_text(json.dumps(info))
    with pytest.raises(CheckpointError, match="does not match its info_sha256"):
        load_checkpoint(checkpoint, "run")


def _legacy(folder: Path, marker: Path) -> None:
    """An older ckmtool's checkpoint: SB3's model.zip (a pickle inside) and vecnormalize.pkl."""
    for p in folder.iterdir():
        p.unlink()
    with zipfile.ZipFile(folder / "model.zip", "w") as zf:
        zf.writestr(
            "data", json.dumps({"policy_class": {":serialized:": pickle.dumps(Payload(marker)).hex()}})
        )
    (folder / "vecnormalize.pkl").write_bytes(pickle.dumps(Payload(marker)))
    (folder / "state.json").write_text(json.dumps({"fingerprint": "run", "rows": []}))


def test_an_old_pickled_checkpoint_is_refused_without_unpickling(checkpoint, tmp_path):
    marker = tmp_path / "PWNED"
    _legacy(checkpoint, marker)
    with pytest.raises(CheckpointError, match="older ckmtool .*pickles, never loaded"):
        load_checkpoint(checkpoint, "run")
    assert not marker.exists()


def test_a_refused_checkpoint_is_ignored_with_a_notice_and_the_run_starts_over(
    uninterrupted, checkpoint, tmp_path
):
    marker = tmp_path / "PWNED"
    _plant(checkpoint, "training.pt", marker)
    notices = []
    result = train_ppo(
        ENV, PARAMS, seed=4, checkpoint_dir=checkpoint, fingerprint="run", on_notice=notices.append
    )
    assert not marker.exists()
    assert len(notices) == 1 and "training.pt is not a plain state dict" in notices[0]
    assert "training starts from episode 0" in notices[0]
    assert result.resumed_from_episode == []
    assert _state_bytes(result) == _state_bytes(uninterrupted)
    assert result.episodes.equals(uninterrupted.episodes)


def test_a_checkpoint_that_does_not_fit_is_not_half_applied(uninterrupted, checkpoint):
    """A sealed checkpoint of another wrapper stack (as after a code change) fails in ``restore``,
    after the weights were loaded: the run is built again and equals a fresh one."""
    info = json.loads((checkpoint / "checkpoint.json").read_text())
    del info["state"]["env"][2]  # PotentialShaping's state
    info["info_sha256"] = info_digest(info)
    (checkpoint / "checkpoint.json").write_text(json.dumps(info))
    notices = []
    result = train_ppo(
        ENV, PARAMS, seed=4, checkpoint_dir=checkpoint, fingerprint="run", on_notice=notices.append
    )
    assert len(notices) == 1 and "another wrapper stack" in notices[0]
    assert _state_bytes(result) == _state_bytes(uninterrupted)
    assert result.episodes.equals(uninterrupted.episodes)


def test_stale_temporary_checkpoint_folders_are_removed(checkpoint):
    stale = checkpoint.parent / f".{checkpoint.name}.abc123"
    stale.mkdir()
    (stale / "policy.pt").write_bytes(b"half")
    assert load_checkpoint(checkpoint, "run") is not None
    assert not stale.exists()


# ------------------------------------------------------------------------------------------ CLI, SIGKILL
# the small profile with tiny numbers: a warm start of 2 rounds, then 4 PPO episodes on 2 missions
# with a checkpoint every 2 episodes (the first one right after the warm start)
TINY = [
    *("--knowledge", "oracle", "--cep", "5", "--episodes", "4", "--n-envs", "2"),
    *("--imitation-missions", "4", "--dagger-rounds", "1"),
    *("--set", "train_policy.dagger_missions=4"),
    *("--set", "train_policy.imitation_epochs=2"),
    *("--set", "train_policy.dagger_epochs=2"),
    *("--set", "train_policy.checkpoint_every_episodes=2"),
    *("--set", "train_policy.critic_warmup_episodes=3"),
    *("--set", "train_policy.n_steps=48"),
    *("--set", "train_policy.reward_shaping=potential"),
    *("--set", "train_policy.compensation=offset"),
]
RUN = "oracle-cep5"


def _cli(base: Path, out: str, options: list[str] = TINY, kill: str | None = None):
    """``ckmtool train-policy`` in a subprocess (``kill``: :data:`ckmtool.policy.KILL_ENV`)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "CKMTOOL_NO_PROGRESS": "1"}
    env.pop(KILL_ENV, None)
    if kill is not None:
        env[KILL_ENV] = kill
    command = [sys.executable, "-m", "stages.cli", "train-policy", *small(base / "params.yaml", base / out)]
    return subprocess.run(
        [*command, *options], cwd=base, env=env, capture_output=True, text=True, timeout=900
    )


@pytest.fixture(scope="module")
def cli_base(tmp_path_factory):
    base = tmp_path_factory.mktemp("cli")
    shutil.copy(ROOT / "params.yaml", base / "params.yaml")
    return base


@pytest.fixture(scope="module")
def cli_reference(cli_base):
    r = _cli(cli_base, "ref")
    assert r.returncode == 0, r.stderr
    return cli_base / "ref" / "policy" / RUN


def _assert_same_policy(folder: Path, ref: Path) -> dict:
    """policy.pt and episodes.parquet byte for byte; policy.json up to the resume record."""
    for name in ("policy.pt", "episodes.parquet"):
        assert (folder / name).read_bytes() == (ref / name).read_bytes(), name
    info, ref_info = (json.loads((f / "policy.json").read_text()) for f in (folder, ref))
    drop = {"resumed_from_episode", "info_sha256"}
    assert {k: v for k, v in info.items() if k not in drop} == {
        k: v for k, v in ref_info.items() if k not in drop
    }
    return info


def test_cli_sigkill_after_checkpoints_then_rerun_gives_the_same_policy(cli_base, cli_reference):
    """Killed after the checkpoint that follows the warm start, rerun and killed again after its next
    checkpoint (mid-PPO), rerun to the end: the same bytes as the run in one go."""
    ckpt = cli_base / "run" / ".checkpoints" / f"policy-{RUN}"
    killed = _cli(cli_base, "run", kill="checkpoint:1")
    assert killed.returncode == -9, killed.stderr
    assert json.loads((ckpt / "checkpoint.json").read_text())["episodes"] == 0
    killed = _cli(cli_base, "run", kill="checkpoint:1")  # the rerun's first checkpoint of its own
    assert killed.returncode == -9, killed.stderr
    at = json.loads((ckpt / "checkpoint.json").read_text())["episodes"]
    assert 2 <= at < 4 and not (cli_base / "run" / "policy" / RUN).exists()
    rerun = _cli(cli_base, "run")
    assert rerun.returncode == 0, rerun.stderr
    info = _assert_same_policy(cli_base / "run" / "policy" / RUN, cli_reference)
    assert info["resumed_from_episode"] == [0, at]
    assert json.loads((cli_reference / "policy.json").read_text())["resumed_from_episode"] == []
    assert not ckpt.exists()  # removed once the policy is written


def test_cli_sigkill_during_the_warm_start_restarts_it_cleanly(cli_base, cli_reference):
    """No checkpoint exists before PPO starts: the rerun does the warm start again from the beginning."""
    killed = _cli(cli_base, "warm", kill="warm-start:1")  # after the cloning round, before DAgger's
    assert killed.returncode == -9, killed.stderr
    assert not (cli_base / "warm" / ".checkpoints" / f"policy-{RUN}" / "checkpoint.json").exists()
    rerun = _cli(cli_base, "warm")
    assert rerun.returncode == 0, rerun.stderr
    info = _assert_same_policy(cli_base / "warm" / "policy" / RUN, cli_reference)
    assert info["resumed_from_episode"] == []


def test_cli_warns_once_about_an_old_pickled_checkpoint(cli_base):
    ckpt = cli_base / "old" / ".checkpoints" / "policy-oracle-cep0"
    ckpt.mkdir(parents=True)
    marker = cli_base / "PWNED"
    _legacy(ckpt, marker)
    r = _cli(cli_base, "old", options=TINY_ORACLE_POLICY)
    assert r.returncode == 0, r.stderr
    warnings = [ln for ln in r.stderr.splitlines() if ln.startswith("warning: ")]
    assert len(warnings) == 1, r.stderr
    assert "older ckmtool" in warnings[0] and "training starts from episode 0" in warnings[0]
    assert not marker.exists()
    assert read_policy_info(cli_base / "old" / "policy" / "oracle-cep0")["resumed_from_episode"] == []
