"""Exact resume of ``train-policy``: the whole state of a PPO run at a roll-out boundary, in safe files.

A run killed after a checkpoint and started again continues as if it had never stopped: its
``policy.pt`` and ``episodes.parquet`` equal the uninterrupted run's byte for byte
(``tests/test_resume.py``). That needs everything the rest of the run depends on:

* **when**: at the start of a roll-out (SB3's ``on_rollout_start``), after the previous PPO update.
  Within a roll-out SB3's roll-out buffer is half full and ``_last_obs`` lags the environment by
  one step, neither of which a fresh ``learn()`` could take over; at its start the buffer is empty.
  :class:`ckmtool.policy.EpisodeLogger` checkpoints at the first roll-out start after every
  ``checkpoint_every_episodes`` episodes, and at the first one after a warm start
  (:mod:`ckmtool.imitation`), so a kill during PPO never repeats the warm start;
* **PPO**: the policy's weights (``policy.pt``), Adam's state (``training.pt``), ``num_timesteps``,
  ``_n_updates``, ``_last_obs``, ``_last_episode_starts``, ``_last_original_obs``;
* **every generator**: torch's global one (SB3 samples the actions with it; ``training.pt``),
  numpy's global one (SB3 shuffles the minibatches with ``np.random.permutation``), Python's
  ``random`` (seeded by SB3), the action space's generator, and each mission's generator of the
  batched environment;
* **the environment mid-episode**: :class:`~ckmtool.env.UavCommVecEnv`'s pending seeds, the
  missions' arrays (``MissionBatch.STATE``) and the online compensation's (``STATE``);
  ``VecMonitor``'s running returns and lengths; :class:`~ckmtool.policy.PotentialShaping`'s last
  potential; :class:`~ckmtool.policy.VecTargetHeading`'s last observation; ``VecNormalize``'s running statistics (observations, when normalised, and returns) and
  its running discounted returns (which SB3's own ``VecNormalize.save`` drops);
* **the callbacks**: the episode log so far, :class:`~ckmtool.policy.CriticWarmup`'s episode count,
  the warm start's report and the list of earlier resumes (``resumed_from_episode``, written to
  ``policy.json``).

Not restored, because no number depends on them: SB3's episode-info deque and timers (the rolling
means and fps of a TensorBoard log restart after a resume), ``VecMonitor``'s start time (the ``t``
of ``info["episode"]``, not logged), and ``reset_infos`` of missions still flying (read only for the
missions that have just been reset, which refresh it). A wrapper this module does not know is
refused when training starts (:func:`check_checkpointable`), so a new wrapper cannot silently break
the resume.

A checkpoint folder (``.checkpoints/policy-<run>/``) is sealed like a policy folder
(:mod:`ckmtool.policy_io`, whose functions write and read it): ``policy.pt`` and
``training.pt`` are read with ``torch.load(weights_only=True)``, ``state.npz`` (the arrays of the
state) with ``np.load(allow_pickle=False)``, and ``checkpoint.json`` records the format, the
run's fingerprint, the JSON part of the state, each file's SHA-256 and its own (``info_sha256``), all
checked before anything is used. A checkpoint that fails a check is refused (:class:`CheckpointError`)
and the run starts over; nothing in it is ever unpickled.
"""

from __future__ import annotations

import random
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ckmtool.artifacts import ArtifactError, atomic_folder, write_json
from ckmtool.layout import (
    CHECKPOINT_INFO,
    CHECKPOINT_STATE,
    CHECKPOINT_TRAINING,
    POLICY_LEGACY_MODEL,
    POLICY_LEGACY_VECNORMALIZE,
    POLICY_WEIGHTS,
)
from ckmtool.policy_io import (
    check_seal,
    check_state_dict,
    load_arrays,
    load_tensors,
    policy_state,
    read_json_object,
    seal,
    verified_file,
    verify_files,
    write_arrays,
    write_tensors,
)

FORMAT = "ckmtool-policy-checkpoint"
"""``checkpoint.json["format"]``."""
FORMAT_VERSION = 1
"""``checkpoint.json["format_version"]``."""
FILES = (POLICY_WEIGHTS, CHECKPOINT_TRAINING, CHECKPOINT_STATE)
"""The files of a checkpoint besides ``checkpoint.json``."""
LEGACY = (POLICY_LEGACY_MODEL, POLICY_LEGACY_VECNORMALIZE, "state.json")
"""The files of an older ckmtool's checkpoint (SB3 pickles; refused, never read)."""
_BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")
_ARRAY = "__array__"  # marks an array leaf of the JSON state (the array is in state.npz)


class CheckpointError(ArtifactError):
    """A checkpoint that cannot be used (foreign format, modified, unreadable, not this set-up)."""


@dataclass
class Checkpoint:
    """A verified, loaded checkpoint (:func:`load_checkpoint`); :func:`restore` applies it."""

    rows: list
    """The episode log so far (``EpisodeLogger.rows``)."""
    imitation: list
    """The warm start's report (``policy.json["imitation"]``)."""
    warmup_count: int
    """``CriticWarmup.count``: episodes ended so far."""
    resumed_from_episode: list
    """Episodes at which earlier resumes of this run started."""
    policy: dict
    """The policy's state dict."""
    training: dict
    """``{"optimizer": Adam state dict, "torch_rng": torch's generator state}``."""
    state: dict
    """PPO's counters and last observation, the generators and the wrapper stack's state."""


# ------------------------------------------------------------------------------------------ state tree
def _split(tree, arrays: dict, path: str):
    """The JSON form of ``tree``: arrays go to ``arrays`` (by path) and leave a marker."""
    if isinstance(tree, np.ndarray):
        arrays[path] = tree
        return {_ARRAY: path}
    if isinstance(tree, dict):
        return {str(k): _split(v, arrays, f"{path}.{k}") for k, v in tree.items()}
    if isinstance(tree, list | tuple):
        return [_split(v, arrays, f"{path}.{i}") for i, v in enumerate(tree)]
    if tree is None or isinstance(tree, bool | int | float | str):
        return tree
    raise TypeError(f"checkpoint state {path}: cannot store a {type(tree).__name__}")


def _array_keys(tree) -> list[str]:
    if isinstance(tree, dict):
        if set(tree) == {_ARRAY}:
            return [str(tree[_ARRAY])]
        return [k for v in tree.values() for k in _array_keys(v)]
    if isinstance(tree, list):
        return [k for v in tree for k in _array_keys(v)]
    return []


def _join(tree, arrays: dict):
    if isinstance(tree, dict):
        if set(tree) == {_ARRAY}:
            return arrays[tree[_ARRAY]]
        return {k: _join(v, arrays) for k, v in tree.items()}
    if isinstance(tree, list):
        return [_join(v, arrays) for v in tree]
    return tree


def _generator_state(gen) -> dict | None:
    return None if gen is None else gen.bit_generator.state


def _generator(state) -> np.random.Generator | None:
    if state is None:
        return None
    name = state.get("bit_generator") if isinstance(state, dict) else None
    if name not in _BIT_GENERATORS:  # a name, never an arbitrary attribute of numpy
        raise CheckpointError(f"unknown bit generator {name!r} in the checkpoint")
    gen = np.random.Generator(getattr(np.random, name)())
    gen.bit_generator.state = state
    return gen


def _arrays_of(obj) -> dict:
    """Copies of the ``STATE`` arrays of a mission batch or compensation."""
    return {name: np.array(getattr(obj, name), copy=True) for name in obj.STATE}


def _set_arrays(obj, saved: dict, what: str) -> None:
    if not isinstance(saved, dict) or set(saved) != set(obj.STATE):
        raise CheckpointError(f"checkpoint {what}: saved fields do not match {type(obj).__name__}.STATE")
    for name in obj.STATE:
        now, new = np.asarray(getattr(obj, name)), np.asarray(saved[name])
        if new.shape != now.shape or new.dtype != now.dtype:
            raise CheckpointError(
                f"checkpoint {what}.{name}: shape {new.shape} {new.dtype}, the run has {now.shape} {now.dtype}"
            )
        setattr(obj, name, new.copy())


# ------------------------------------------------------------------------------------------ wrapper stack
def _layers(venv) -> list:
    """The wrapper stack from the outermost wrapper down to the environment."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    layers = [venv]
    while isinstance(layers[-1], VecEnvWrapper):
        layers.append(layers[-1].venv)
    return layers


def _kind(layer) -> str:
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from ckmtool.env import UavCommVecEnv
    from ckmtool.env.wrappers import PotentialShaping, VecSortUsers, VecTargetHeading

    kinds = {
        VecNormalize: "VecNormalize",
        VecSortUsers: "VecSortUsers",
        VecTargetHeading: "VecTargetHeading",
        PotentialShaping: "PotentialShaping",
        VecMonitor: "VecMonitor",
        UavCommVecEnv: "UavCommVecEnv",
    }
    if type(layer) not in kinds:  # exact types: a subclass may carry state of its own
        raise TypeError(
            f"train-policy cannot checkpoint a {type(layer).__name__} exactly; add its state to ckmtool.resume"
        )
    return kinds[type(layer)]


def check_checkpointable(venv) -> None:
    """Refuse (TypeError) a wrapper stack with a layer whose state :mod:`ckmtool.resume` does not save."""
    for layer in _layers(venv):
        _kind(layer)


def _layer_state(layer) -> dict:
    kind = _kind(layer)
    if kind == "VecNormalize":
        old_obs = vars(layer).get("old_obs")
        return {
            "kind": kind,
            # obs_rms exists only with norm_obs (vars: VecEnvWrapper.__getattr__ would look below)
            "obs_rms": _rms_state(vars(layer)["obs_rms"]) if "obs_rms" in vars(layer) else None,
            "ret_rms": _rms_state(layer.ret_rms),
            "returns": np.array(layer.returns, copy=True),
            "old_obs": None if old_obs is None else np.array(old_obs, copy=True),
            "old_reward": np.array(layer.old_reward, copy=True),
        }
    if kind == "VecMonitor":
        return {
            "kind": kind,
            "episode_returns": layer.episode_returns.copy(),
            "episode_lengths": layer.episode_lengths.copy(),
            "episode_count": int(layer.episode_count),
        }
    if kind == "PotentialShaping":
        return {"kind": kind, "phi": layer._phi.copy()}
    if kind == "VecTargetHeading":  # the observation the next actions are taken on
        return {
            "kind": kind,
            "last_obs": None if layer.last_obs is None else np.array(layer.last_obs, copy=True),
        }
    if kind == "UavCommVecEnv":
        if any(layer._options):
            raise RuntimeError("cannot checkpoint UavCommVecEnv with pending reset options")
        batch = layer._batch
        comp = batch.compensation
        return {
            "kind": kind,
            "generators": [_generator_state(g) for g in layer._generators],
            "seeds": [None if s is None else int(s) for s in layer._seeds],
            "batch": _arrays_of(batch),
            "compensation": None if comp is None else _arrays_of(comp),
        }
    return {"kind": kind}  # VecSortUsers: a function of the observation only


def _restore_layer(layer, state: dict) -> None:
    kind = _kind(layer)
    saved = state.get("kind") if isinstance(state, dict) else None
    if saved != kind:
        raise CheckpointError(f"checkpoint of another wrapper stack ({saved!r} where {kind} is)")
    n = layer.num_envs
    if kind == "VecNormalize":
        if (state["obs_rms"] is None) != ("obs_rms" not in vars(layer)):
            raise CheckpointError("checkpoint of a run with another VecNormalize setting")
        if state["obs_rms"] is not None:
            _set_rms(layer.obs_rms, state["obs_rms"], "VecNormalize.obs_rms")
        _set_rms(layer.ret_rms, state["ret_rms"], "VecNormalize.ret_rms")
        layer.returns = _array(state["returns"], (n,), "VecNormalize.returns")
        if state["old_obs"] is not None:
            layer.old_obs = np.array(state["old_obs"], copy=True)
        layer.old_reward = np.array(state["old_reward"], copy=True)
    elif kind == "VecMonitor":
        layer.episode_returns = _array(state["episode_returns"], (n,), "VecMonitor.episode_returns")
        layer.episode_lengths = _array(state["episode_lengths"], (n,), "VecMonitor.episode_lengths")
        layer.episode_count = int(state["episode_count"])
    elif kind == "PotentialShaping":
        layer._phi = _array(state["phi"], (n,), "PotentialShaping.phi")
    elif kind == "VecTargetHeading":
        last = state.get("last_obs")
        layer.last_obs = (
            None
            if last is None
            else _array(last, (n, layer.observation_space.shape[0]), "VecTargetHeading.last_obs")
        )
    elif kind == "UavCommVecEnv":
        if len(state["generators"]) != n or len(state["seeds"]) != n:
            raise CheckpointError(f"checkpoint of {len(state['generators'])} missions, the run has {n}")
        layer._generators = [_generator(g) for g in state["generators"]]
        layer._seeds = [None if s is None else int(s) for s in state["seeds"]]
        batch = layer._batch
        _set_arrays(batch, state["batch"], "missions")
        if (batch.compensation is None) != (state["compensation"] is None):
            raise CheckpointError("checkpoint of a run with another compensation setting")
        if batch.compensation is not None:
            _set_arrays(batch.compensation, state["compensation"], "compensation")


def _rms_state(rms) -> dict:
    """A ``RunningMeanStd``: mean and variance arrays, count (a float, exact in JSON)."""
    return {
        "mean": np.array(rms.mean, copy=True),
        "var": np.array(rms.var, copy=True),
        "count": float(rms.count),
    }


def _set_rms(rms, state: dict, what: str) -> None:
    shape = np.shape(rms.mean)
    rms.mean = _array(state["mean"], shape, f"{what}.mean")
    rms.var = _array(state["var"], shape, f"{what}.var")
    rms.count = float(state["count"])


def _array(value, shape: tuple, what: str) -> np.ndarray:
    arr = np.asarray(value)
    if arr.shape != shape:
        raise CheckpointError(f"checkpoint {what}: shape {arr.shape}, expected {shape}")
    return arr.copy()


# ------------------------------------------------------------------------------------------ save
def _model_state(model) -> dict:
    last_original = getattr(model, "_last_original_obs", None)
    space_rng = getattr(model.action_space, "_np_random", None)
    return {
        "num_timesteps": int(model.num_timesteps),
        "n_updates": int(model._n_updates),
        "episode_num": int(model._episode_num),
        "progress_remaining": float(model._current_progress_remaining),
        "last_obs": np.array(model._last_obs, copy=True),
        "last_episode_starts": np.array(model._last_episode_starts, copy=True),
        "last_original_obs": None if last_original is None else np.array(last_original, copy=True),
        "rng": {
            "numpy": np.random.get_state(legacy=False),  # noqa: NPY002  (SB3 draws from the global one)
            "python": random.getstate(),
            "action_space": _generator_state(space_rng),
        },
        "env": [_layer_state(layer) for layer in _layers(model.get_env())],
    }


def save_checkpoint(
    folder: Path,
    model,
    *,
    fingerprint: str,
    rows: list,
    imitation: list,
    warmup_count: int,
    resumed_from_episode: list,
) -> Path:
    """Write the checkpoint of a PPO run at a roll-out start into ``folder`` (replaced in one rename)."""
    import torch

    from ckmtool.policy_io import FORMAT_VERSION as POLICY_FORMAT_VERSION

    arrays: dict = {}
    state = _split(_model_state(model), arrays, "state")
    info = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "policy_format_version": POLICY_FORMAT_VERSION,
        "fingerprint": fingerprint,
        "episodes": len(rows),
        "timesteps": int(model.num_timesteps),
        "rows": rows,
        "imitation": imitation,
        "critic_warmup_count": int(warmup_count),
        "resumed_from_episode": [int(e) for e in resumed_from_episode],
        "state": state,
    }
    training = {"optimizer": model.policy.optimizer.state_dict(), "torch_rng": torch.get_rng_state()}
    with atomic_folder(folder) as tmp:
        files = {
            POLICY_WEIGHTS: write_tensors(tmp / POLICY_WEIGHTS, policy_state(model.policy)),
            CHECKPOINT_TRAINING: write_tensors(tmp / CHECKPOINT_TRAINING, training),
            CHECKPOINT_STATE: write_arrays(tmp / CHECKPOINT_STATE, arrays),
        }
        write_json(seal({**info, "files": files}), tmp / CHECKPOINT_INFO)
    return folder


# ------------------------------------------------------------------------------------------ load
def remove_stale_temp(folder: Path) -> None:
    """Remove temporary siblings of ``folder`` left by a run killed while it wrote a checkpoint."""
    folder = Path(folder)
    if folder.parent.is_dir():
        for tmp in folder.parent.glob(f".{folder.name}.*"):
            shutil.rmtree(tmp, ignore_errors=True)


def load_checkpoint(folder: Path | None, fingerprint: str) -> Checkpoint | None:
    """The verified checkpoint in ``folder``; None when there is none or it belongs to another run
    (other parameters or inputs, ``fingerprint``).

    Raises :class:`CheckpointError` for one that must not be used: an older ckmtool's pickles, a
    foreign format, a modified or unreadable file. Nothing is unpickled.
    """
    if folder is None:
        return None
    folder = Path(folder)
    remove_stale_temp(folder)
    try:
        return _load(folder, fingerprint)
    except CheckpointError:
        raise
    except ArtifactError as exc:  # from the sealed-file functions: the same message, this class
        raise CheckpointError(str(exc)) from None
    except (KeyError, TypeError, ValueError, AttributeError) as exc:  # well sealed, badly formed
        raise CheckpointError(f"checkpoint {folder}: {CHECKPOINT_INFO} is malformed ({exc!r})") from None


def _load(folder: Path, fingerprint: str) -> Checkpoint | None:
    where = f"checkpoint {folder}"
    info_path = folder / CHECKPOINT_INFO
    if not info_path.exists():
        legacy = [name for name in LEGACY if (folder / name).exists()]
        if legacy:
            raise CheckpointError(
                f"{where} was written by an older ckmtool ({', '.join(legacy)}: pickles, never loaded)"
            )
        return None
    info = read_json_object(info_path, where=where)
    if info.get("format") != FORMAT or info.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{where}: {CHECKPOINT_INFO} format {info.get('format')!r} version "
            f"{info.get('format_version')!r}, expected {FORMAT!r} version {FORMAT_VERSION}"
        )
    check_seal(info, where=where, info_name=CHECKPOINT_INFO)
    if info.get("fingerprint") != fingerprint:
        return None
    return _load_verified(folder, info, where)


def _load_verified(folder: Path, info: dict, where: str) -> Checkpoint:
    names = dict(where=where, info_name=CHECKPOINT_INFO)
    verify_files(folder, info, FILES, **names)
    paths = {name: verified_file(folder, info, name, **names) for name in FILES}
    policy = check_state_dict(
        load_tensors(paths[POLICY_WEIGHTS], where=where), where=where, name=POLICY_WEIGHTS
    )
    training = load_tensors(paths[CHECKPOINT_TRAINING], where=where)
    if not isinstance(training, dict) or set(training) != {"optimizer", "torch_rng"}:
        raise CheckpointError(
            f"{where}: {CHECKPOINT_TRAINING} does not hold the optimizer and torch's generator"
        )
    tree = info.get("state")
    arrays = load_arrays(paths[CHECKPOINT_STATE], _array_keys(tree), where=where)
    rows, imitation, resumed = info.get("rows"), info.get("imitation"), info.get("resumed_from_episode")
    if not (isinstance(rows, list) and isinstance(imitation, list) and isinstance(resumed, list)):
        raise CheckpointError(f"{where}: {CHECKPOINT_INFO} lacks the episode log or the resume record")
    return Checkpoint(
        rows=rows,
        imitation=imitation,
        warmup_count=int(info.get("critic_warmup_count", len(rows))),
        resumed_from_episode=[int(e) for e in resumed],
        policy=policy,
        training=training,
        state=_join(tree, arrays),
    )


# ------------------------------------------------------------------------------------------ restore
def restore(model, ckpt: Checkpoint) -> None:
    """Put a freshly built PPO run (same parameters and seed) into the checkpoint's state.

    Raises :class:`CheckpointError` when the checkpoint does not fit the run; the caller then
    builds the run again (part of it may already be overwritten).
    """
    import torch

    state, venv = ckpt.state, model.get_env()
    try:
        model.policy.load_state_dict(ckpt.policy, strict=True)
        model.policy.optimizer.load_state_dict(ckpt.training["optimizer"])
        layers = _layers(venv)
        if len(layers) != len(state["env"]):
            raise CheckpointError("checkpoint of another wrapper stack")
        for layer, saved in zip(layers, state["env"], strict=True):
            _restore_layer(layer, saved)
        n, obs_shape = venv.num_envs, venv.observation_space.shape
        model._last_obs = _array(state["last_obs"], (n, *obs_shape), "last_obs")
        model._last_episode_starts = _array(state["last_episode_starts"], (n,), "last_episode_starts")
        if state["last_original_obs"] is not None:
            model._last_original_obs = np.array(state["last_original_obs"], copy=True)
        model.num_timesteps = int(state["num_timesteps"])
        model._n_updates = int(state["n_updates"])
        model._episode_num = int(state["episode_num"])
        model._current_progress_remaining = float(state["progress_remaining"])
        rng = state["rng"]  # last: nothing above may draw from them
        torch.set_rng_state(ckpt.training["torch_rng"])
        np.random.set_state(rng["numpy"])  # noqa: NPY002  (SB3 draws from the global one)
        version, internal, gauss = rng["python"]
        random.setstate((int(version), tuple(int(x) for x in internal), gauss))
        if rng["action_space"] is not None:
            model.action_space._np_random = _generator(rng["action_space"])
    except CheckpointError:
        raise
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as exc:
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"checkpoint does not fit this run ({text})") from None
