"""Saving and loading a trained policy folder (``policy/<run>/``) without unpickling anything.

A policy folder (format ``ckmtool-policy``, version :data:`FORMAT_VERSION`) holds

``policy.pt``
    the state dict of the SB3 ``ActorCriticPolicy`` (actor, critic, log std): tensors only, read
    with ``torch.load(..., weights_only=True)``;
``vecnormalize.npz`` (when VecNormalize was used)
    its statistics as plain arrays (:data:`VECNORMALIZE_KEYS`), read with
    ``np.load(..., allow_pickle=False)``;
``episodes.parquet``
    the training log;
``policy.json``
    what the policy needs to be rebuilt and evaluated: ``format``, ``format_version``,
    ``architecture`` (the policy's constructor settings: ``net_arch``, ``activation_fn``,
    ``log_std_init``, ...), ``observation_space`` and ``action_space`` (shape, bounds, dtype) and
    ``files`` (the SHA-256 of each file above) and ``info_sha256`` (the SHA-256 of the rest of
    ``policy.json``, :func:`info_digest`), all checked by :func:`read_policy_info` before anything
    of the folder is used; ``resumed_from_episode`` lists the checkpoints a killed run resumed from
    (:mod:`ckmtool.resume`).

A folder holding a symbolic link is refused before anything of it is read (its files are read as
they are, never through a link elsewhere; the folder itself may be a link).

The same sealed-file functions (:func:`write_tensors`, :func:`write_arrays`, :func:`seal`,
:func:`verified_file`, :func:`load_tensors`, :func:`load_arrays`) write and read the training
checkpoints of ``train-policy`` (:mod:`ckmtool.resume`).

SB3's own pickled formats (``model.zip``, ``vecnormalize.pkl``) are never read: unpickling a file
can run any code planted in it. :func:`ckmtool.pipeline.export_sb3.export_sb3` writes them from a folder for users who want
SB3's tools (``ckmtool export-sb3``, see README.md).
"""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ckmtool.artifacts import (
    ArtifactError,
    atomic_folder,
    atomic_write_bytes,
    check_seal,
    file_sha256,
    info_digest,  # noqa: F401 (re-exported: the tests re-seal edited policy folders with it)
    read_json_object,
    refuse_linked_files,
    seal,
    write_json,
    write_table,
)
from ckmtool.invocation import hint
from ckmtool.layout import (
    POLICY_EPISODES,
    POLICY_INFO,
    POLICY_LEGACY_MODEL,
    POLICY_LEGACY_VECNORMALIZE,
    POLICY_VECNORMALIZE,
    POLICY_WEIGHTS,
)

FORMAT = "ckmtool-policy"
"""``policy.json["format"]`` of a policy folder."""
FORMAT_VERSION = 2
"""``policy.json["format_version"]`` (1: the SB3 pickles ``model.zip`` / ``vecnormalize.pkl``, refused)."""
ACTIVATIONS = ("Tanh", "ReLU", "ELU", "LeakyReLU", "GELU", "SiLU")
"""Activation functions (``torch.nn`` class names) a policy may be rebuilt with."""
ARCHITECTURE_KEYS = ("net_arch", "activation_fn", "log_std_init", "ortho_init", "share_features_extractor")
"""``policy.json["architecture"]``: the ``ActorCriticPolicy`` keyword arguments recorded."""
VECNORMALIZE_KEYS = (
    "obs_mean",
    "obs_var",
    "obs_count",
    "ret_mean",
    "ret_var",
    "ret_count",
    "clip_obs",
    "clip_reward",
    "epsilon",
    "gamma",
    "norm_obs",
    "norm_reward",
)
"""Arrays of ``vecnormalize.npz`` (VecNormalize's ``obs_rms``, ``ret_rms`` and settings)."""


# ------------------------------------------------------------------------------------------ helpers
def _space_json(space) -> dict:
    """A ``gymnasium.spaces.Box`` as JSON (exact bounds: float32 values are exact in float64)."""
    from gymnasium import spaces

    if not isinstance(space, spaces.Box):
        raise ArtifactError(f"a policy folder stores Box spaces only, got {type(space).__name__}")
    return {
        "shape": [int(n) for n in space.shape],
        "low": np.asarray(space.low, dtype=np.float64).ravel().tolist(),
        "high": np.asarray(space.high, dtype=np.float64).ravel().tolist(),
        "dtype": np.dtype(space.dtype).name,
    }


def _space_from_json(spec, what: str, folder: Path):
    from gymnasium import spaces

    try:
        shape = tuple(int(n) for n in spec["shape"])
        dtype = np.dtype(spec["dtype"])
        if dtype.kind != "f":
            raise ValueError(f"dtype {dtype} is not a float type")
        low = np.asarray(spec["low"], dtype=np.float64).reshape(shape).astype(dtype)
        high = np.asarray(spec["high"], dtype=np.float64).reshape(shape).astype(dtype)
        return spaces.Box(low, high, shape=shape, dtype=dtype)
    except (KeyError, TypeError, ValueError) as exc:
        raise ArtifactError(f"policy {folder}: {POLICY_INFO} has a bad {what}: {exc}") from None


def _architecture(policy) -> dict:
    """The JSON settings that rebuild ``policy`` (refuses one :func:`build_policy` could not rebuild)."""
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.torch_layers import FlattenExtractor

    if type(policy) is not ActorCriticPolicy:
        raise ArtifactError(f"a policy folder stores an SB3 ActorCriticPolicy, got {type(policy).__name__}")
    kw = policy._get_constructor_parameters()
    if (
        kw.get("use_sde")
        or kw.get("squash_output")
        or kw.get("features_extractor_class") is not FlattenExtractor
    ):
        raise ArtifactError(
            "a policy folder stores an MLP policy without gSDE, squashing or a custom extractor"
        )
    activation = kw["activation_fn"].__name__
    if activation not in ACTIVATIONS:
        raise ArtifactError(f"activation {activation} cannot be stored (one of {', '.join(ACTIVATIONS)})")
    net_arch = kw["net_arch"]
    net_arch = (
        {k: [int(n) for n in v] for k, v in net_arch.items()}
        if isinstance(net_arch, dict)
        else [int(n) for n in net_arch]
    )
    return {
        "net_arch": net_arch,
        "activation_fn": activation,
        "log_std_init": float(kw["log_std_init"]),
        "ortho_init": bool(policy.ortho_init),
        "share_features_extractor": bool(policy.share_features_extractor),
    }


def build_policy(architecture: dict, observation_space, action_space):
    """A fresh ``ActorCriticPolicy`` with the recorded architecture (CPU, evaluation mode).

    Its initial weights are meant to be overwritten with ``load_state_dict``; they are drawn inside
    ``torch.random.fork_rng`` so building a policy leaves torch's global generator untouched.
    """
    import torch
    from stable_baselines3.common.policies import ActorCriticPolicy

    if set(architecture) != set(ARCHITECTURE_KEYS):
        raise ValueError(
            f"architecture keys must be {', '.join(ARCHITECTURE_KEYS)}, got {sorted(architecture)}"
        )
    if architecture["activation_fn"] not in ACTIVATIONS:
        raise ValueError(f"activation_fn must be one of {', '.join(ACTIVATIONS)}")
    net_arch = architecture["net_arch"]
    if isinstance(net_arch, dict):
        if set(net_arch) - {"pi", "vf"}:
            raise ValueError("net_arch keys must be pi and vf")
        net_arch = {k: [int(n) for n in v] for k, v in net_arch.items()}
    else:
        net_arch = [int(n) for n in net_arch]
    with torch.random.fork_rng(devices=[]):
        policy = ActorCriticPolicy(
            observation_space,
            action_space,
            lambda _: 0.0,
            net_arch=net_arch,
            activation_fn=getattr(torch.nn, architecture["activation_fn"]),
            log_std_init=float(architecture["log_std_init"]),
            ortho_init=bool(architecture["ortho_init"]),
            share_features_extractor=bool(architecture["share_features_extractor"]),
        )
    policy.set_training_mode(False)
    return policy


@dataclass(frozen=True)
class ObsNormalizer:
    """VecNormalize's observation normalisation from its saved statistics (what ``normalize_obs`` does)."""

    mean: np.ndarray
    """Running mean of the observations (``obs_rms.mean``)."""
    var: np.ndarray
    """Running variance of the observations (``obs_rms.var``)."""
    epsilon: float
    """Added to the variance before the square root."""
    clip_obs: float
    """Normalised observations are clipped to ``[-clip_obs, clip_obs]``."""

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.clip(
            (obs - self.mean) / np.sqrt(self.var + self.epsilon), -self.clip_obs, self.clip_obs
        ).astype(np.float32)


def vecnormalize_arrays(venv) -> dict[str, np.ndarray]:
    """A ``VecNormalize``'s running statistics and settings as :data:`VECNORMALIZE_KEYS` arrays."""
    return {
        "obs_mean": np.asarray(venv.obs_rms.mean),
        "obs_var": np.asarray(venv.obs_rms.var),
        "obs_count": np.asarray(venv.obs_rms.count, dtype=np.float64),
        "ret_mean": np.asarray(venv.ret_rms.mean),
        "ret_var": np.asarray(venv.ret_rms.var),
        "ret_count": np.asarray(venv.ret_rms.count, dtype=np.float64),
        "clip_obs": np.asarray(venv.clip_obs, dtype=np.float64),
        "clip_reward": np.asarray(venv.clip_reward, dtype=np.float64),
        "epsilon": np.asarray(venv.epsilon, dtype=np.float64),
        "gamma": np.asarray(venv.gamma, dtype=np.float64),
        "norm_obs": np.asarray(bool(venv.norm_obs)),
        "norm_reward": np.asarray(bool(venv.norm_reward)),
    }


def apply_vecnormalize(venv, arrays: dict[str, np.ndarray]) -> None:
    """Set a ``VecNormalize``'s running statistics from :data:`VECNORMALIZE_KEYS` arrays (copies)."""
    venv.obs_rms.mean, venv.obs_rms.var = arrays["obs_mean"].copy(), arrays["obs_var"].copy()
    venv.obs_rms.count = float(arrays["obs_count"])
    venv.ret_rms.mean, venv.ret_rms.var = arrays["ret_mean"].copy(), arrays["ret_var"].copy()
    venv.ret_rms.count = float(arrays["ret_count"])


# ------------------------------------------------------------------------------------------ sealed files
# A policy folder and a training checkpoint (ckmtool.resume) are both "sealed": tensors and arrays
# in files that cannot carry code, and a JSON file recording each file's SHA-256 and its own
# (ckmtool.artifacts.seal, check_seal and read_json_object, imported here for both).
def write_tensors(path: Path, state) -> str:
    """``torch.save`` a state (tensors in dicts / lists, numbers, strings) to ``path``; returns its SHA-256.

    Serialised in memory first: ``torch.save`` to a file names the archive after the file, which
    would put a temporary name into the bytes.
    """
    import torch

    buffer = io.BytesIO()
    torch.save(state, buffer)
    atomic_write_bytes(path, lambda p: p.write_bytes(buffer.getvalue()))
    return file_sha256(path)


def write_arrays(path: Path, arrays: dict[str, np.ndarray]) -> str:
    """Plain numeric arrays to ``path`` (``.npz``, refused when one would need pickle); returns its SHA-256."""
    for key, value in arrays.items():
        if np.asarray(value).dtype.hasobject:
            raise ArtifactError(f"{path.name}: array {key!r} is not numeric")
    atomic_write_bytes(path, lambda p: p.write_bytes(_npz_bytes(arrays)))
    return file_sha256(path)


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """What ``np.savez`` writes, with a fixed member date: ``np.savez`` stamps each member with the
    current time, so the same arrays saved twice would differ in their bytes (and SHA-256)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for key, value in arrays.items():
            member = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            with zf.open(member, "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(value), allow_pickle=False)
    return buffer.getvalue()


def verified_file(folder: Path, info: dict, name: str, *, where: str, info_name: str) -> Path:
    """``folder / name`` after its SHA-256 matched ``info["files"][name]`` (a symbolic link is refused)."""
    files = info.get("files")
    if not isinstance(files, dict) or not isinstance(files.get(name), str):
        raise ArtifactError(f"{where}: {info_name} records no SHA-256 of {name}")
    path = Path(folder) / name
    if path.is_symlink():
        refuse_linked_files(folder, where=where)
    if not path.is_file():
        raise ArtifactError(f"{where}: {name} is missing")
    if file_sha256(path) != files[name]:
        raise ArtifactError(f"{where}: {name} does not match the SHA-256 in {info_name} (modified?)")
    return path


def verify_files(folder: Path, info: dict, allowed: tuple[str, ...], *, where: str, info_name: str) -> None:
    """Check the SHA-256 of every file ``info["files"]`` records; only the names in ``allowed`` may appear."""
    files = info.get("files")
    if not isinstance(files, dict):
        raise ArtifactError(f"{where}: {info_name} records no file hashes")
    unknown = sorted(set(files) - set(allowed))
    if unknown:
        raise ArtifactError(f"{where}: {info_name} records unknown files {unknown}")
    for name in files:
        verified_file(folder, info, name, where=where, info_name=info_name)


def _first_line(exc: BaseException) -> str:
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__


def load_tensors(path: Path, *, where: str):
    """What ``torch.load(weights_only=True)`` gives for ``path`` (tensors, containers, numbers, strings).

    Anything else -- a pickled object of any class -- is refused before it is built, so no code
    planted in the file runs.
    """
    import pickle

    import torch

    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:  # torch's own text would suggest loading it without the guard
        raise ArtifactError(
            f"{where}: {Path(path).name} is not a plain state dict (it holds other objects; not loaded)"
        ) from None
    except (RuntimeError, EOFError, ValueError, OSError, zipfile.BadZipFile) as exc:
        raise ArtifactError(
            f"{where}: {Path(path).name} is not a plain state dict ({_first_line(exc)})"
        ) from None


def load_arrays(path: Path, keys, *, where: str) -> dict[str, np.ndarray]:
    """The arrays ``keys`` of an ``.npz`` file (``np.load(allow_pickle=False)``: object arrays are refused)."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {k: npz[k] for k in keys}
    except (KeyError, ValueError, OSError, zipfile.BadZipFile) as exc:
        raise ArtifactError(f"{where}: {Path(path).name} is not plain arrays ({exc})") from None


def policy_state(policy) -> dict:
    """The ``ActorCriticPolicy``'s state dict as detached CPU tensors (what ``policy.pt`` holds)."""
    return {k: v.detach().cpu().clone() for k, v in policy.state_dict().items()}


def check_state_dict(state, *, where: str, name: str) -> dict:
    """``state`` if it is a dict of tensors (a policy's state dict), else an :class:`ArtifactError`."""
    import torch

    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ArtifactError(f"{where}: {name} is not a state dict of tensors")
    return state


# ------------------------------------------------------------------------------------------ save
def save_policy(target: Path, model, venv, episodes, info: dict, *, meta: dict) -> Path:
    """Write a policy folder in one rename (``info["vecnormalize"]`` says whether to save ``venv``'s statistics).

    ``info`` is completed with the format, the architecture, the spaces and the files' SHA-256.
    """
    policy = model.policy
    info = {
        **info,
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "architecture": _architecture(policy),
        "observation_space": _space_json(policy.observation_space),
        "action_space": _space_json(policy.action_space),
    }
    with atomic_folder(target) as tmp:
        files = {POLICY_WEIGHTS: write_tensors(tmp / POLICY_WEIGHTS, policy_state(policy))}
        if info["vecnormalize"]:
            files[POLICY_VECNORMALIZE] = write_arrays(tmp / POLICY_VECNORMALIZE, vecnormalize_arrays(venv))
        write_table(episodes, tmp / POLICY_EPISODES, schema="policy_episodes", meta=meta)
        files[POLICY_EPISODES] = file_sha256(tmp / POLICY_EPISODES)
        write_json(seal({**info, "files": files}), tmp / POLICY_INFO)
    return target


# ------------------------------------------------------------------------------------------ load
POLICY_FILES = (POLICY_WEIGHTS, POLICY_VECNORMALIZE, POLICY_EPISODES)
"""The files a ``policy.json`` may record (``files``)."""


def read_policy_info(folder: Path) -> dict:
    """The verified ``policy.json`` of a trained run.

    Refuses a folder without one, a folder holding a symbolic link, an older pickled folder, a
    foreign format, a ``policy.json`` that does not match its ``info_sha256``, and any recorded file
    whose SHA-256 differs (nothing of the folder is used before these checks pass).
    """
    folder = Path(folder)
    info_path = folder / POLICY_INFO
    if not info_path.exists():
        raise ArtifactError(f"no trained policy in {folder} (run {hint('train-policy')} first)")
    refuse_linked_files(folder, where=f"policy {folder}")
    info = read_json_object(info_path, where=f"policy {folder}")
    _check_format(folder, info)
    if not isinstance(info.get("files"), dict) or POLICY_WEIGHTS not in info["files"]:
        raise ArtifactError(f"policy {folder}: {POLICY_INFO} records no SHA-256 of {POLICY_WEIGHTS}")
    verify_files(folder, info, POLICY_FILES, where=f"policy {folder}", info_name=POLICY_INFO)
    return info


def read_verified_info(folder: Path) -> dict:
    """The ``policy.json`` of a trained run after its format and ``info_sha256`` were checked: what
    it records (knowledge, CEP, scene, ...) can be trusted before any weights are read."""
    folder = Path(folder)
    info = read_policy_info(folder)
    _check_format(folder, info)
    return info


def _check_format(folder: Path, info: dict) -> None:
    if info.get("format") != FORMAT or info.get("format_version") != FORMAT_VERSION:
        if "format" not in info and (
            (folder / POLICY_LEGACY_MODEL).exists() or (folder / POLICY_LEGACY_VECNORMALIZE).exists()
        ):
            raise ArtifactError(
                f"policy folder {folder} written by an older ckmtool: retrain it with {hint('train-policy')} "
                f"({POLICY_LEGACY_MODEL} / {POLICY_LEGACY_VECNORMALIZE} are pickles and are never loaded)"
            )
        raise ArtifactError(
            f"policy {folder}: {POLICY_INFO} format {info.get('format')!r} version "
            f"{info.get('format_version')!r}, expected {FORMAT!r} version {FORMAT_VERSION}"
        )
    check_seal(info, where=f"policy {folder}", info_name=POLICY_INFO)


def _verified(folder: Path, info: dict, name: str) -> Path:
    """``folder / name`` after its SHA-256 matched ``policy.json["files"]``."""
    return verified_file(folder, info, name, where=f"policy {folder}", info_name=POLICY_INFO)


def _load_weights(folder: Path, info: dict) -> dict:
    where = f"policy {folder}"
    state = load_tensors(_verified(folder, info, POLICY_WEIGHTS), where=where)
    return check_state_dict(state, where=where, name=POLICY_WEIGHTS)


def load_vecnormalize(folder: Path, info: dict) -> dict[str, np.ndarray]:
    """The arrays of a verified ``vecnormalize.npz`` (:data:`VECNORMALIZE_KEYS`)."""
    path = _verified(Path(folder), info, POLICY_VECNORMALIZE)
    return load_arrays(path, VECNORMALIZE_KEYS, where=f"policy {folder}")


def load_actor(folder: Path):
    """The verified ``(policy, info)`` of a folder: an SB3 ``ActorCriticPolicy`` with its weights."""
    folder = Path(folder)
    info = read_policy_info(folder)
    obs_space = _space_from_json(info.get("observation_space"), "observation_space", folder)
    act_space = _space_from_json(info.get("action_space"), "action_space", folder)
    state = _load_weights(folder, info)
    try:
        policy = build_policy(info.get("architecture") or {}, obs_space, act_space)
        policy.load_state_dict(state, strict=True)
    except (ValueError, TypeError, RuntimeError) as exc:
        raise ArtifactError(
            f"policy {folder}: the weights do not fit the recorded architecture ({_first_line(exc)})"
        ) from None
    return policy, info


def load_policy(folder: Path, expected_obs: int):
    """The policy (an SB3 ``ActorCriticPolicy``: ``predict(obs, deterministic=True)``), its
    observation transform (or None) and its ``policy.json``.

    Refuses a foreign or modified policy, an old pickled folder, or one trained for another
    observation size. Nothing is unpickled.
    """
    from ckmtool.env.observation import observation_transform

    folder = Path(folder)
    info = read_policy_info(folder)
    if info.get("observation_size") != expected_obs:
        raise ArtifactError(
            f"policy {folder} was trained for {info.get('observation_size')} observations, "
            f"the environment has {expected_obs}"
        )
    model, info = load_actor(folder)
    try:  # the training wrapper stack: users re-ordered first, then VecNormalize
        feedback = bool(info.get("link_feedback", False))
        transforms = [observation_transform(info.get("user_order", "index"), feedback=feedback)]
    except ValueError as exc:
        raise ArtifactError(f"policy {folder}: {exc}") from None
    if info.get("vecnormalize"):
        vn = load_vecnormalize(folder, info)
        if bool(vn["norm_obs"]):
            transforms.append(
                ObsNormalizer(vn["obs_mean"], vn["obs_var"], float(vn["epsilon"]), float(vn["clip_obs"]))
            )
    transforms = [t for t in transforms if t is not None]
    if not transforms:
        return model, None, info

    def transform(obs):
        for t in transforms:
            obs = t(obs)
        return obs

    return model, transform, info
