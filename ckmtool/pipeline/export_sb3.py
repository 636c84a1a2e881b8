"""``ckmtool export-sb3``: a safe policy folder (:mod:`ckmtool.policy_io`) written in
stable-baselines3's own pickled formats, for SB3's tools (README.md, "Policy files").

Kept apart from :mod:`~ckmtool.policy_io` so that ``evaluate`` does not depend on the
training parameters' module.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ckmtool.artifacts import ArtifactError, atomic_write_bytes, make_dirs
from ckmtool.policy_io import apply_vecnormalize, load_actor, load_vecnormalize


class _SpacesEnv:
    """The smallest gymnasium environment with given spaces (SB3's ``PPO`` needs one to be built)."""

    metadata: dict = {}
    render_mode = None
    spec = None

    def __init__(self, observation_space, action_space):
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed=None, options=None):
        return np.zeros(self.observation_space.shape, self.observation_space.dtype), {}

    def step(self, action):
        return self.reset()[0], 0.0, True, False, {}

    def close(self):
        pass


def export_sb3(folder: Path, out: Path) -> dict[str, Path]:
    """Write a verified policy folder in SB3's own formats: ``out`` (``PPO.save``) and, when the
    policy used VecNormalize, ``<out stem>_vecnormalize.pkl`` (``VecNormalize.save``).

    For SB3's tools (``PPO.load``, ``VecNormalize.load``): those files are pickles, load them only
    where you trust them. Returns ``{"model": ..., "vecnormalize": ...}`` of the files written.
    """
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from ckmtool.policy import TrainPolicyParams

    folder, out = Path(folder), Path(out)
    if out.suffix != ".zip":
        raise ArtifactError(f"--out {out}: the SB3 model file must end in .zip")
    policy, info = load_actor(folder)
    if info.get("heading_frame", "absolute") != "absolute":
        raise ArtifactError(
            f"policy {folder}: its heading is in the {info['heading_frame']!r} frame, which an SB3 model "
            "file cannot carry (ckmtool.env.frames.FramedPolicy flies it); not exported"
        )
    recorded = (info.get("params") or {}).get("train_policy") or {}
    known = {k: v for k, v in recorded.items() if k in TrainPolicyParams.__dataclass_fields__}
    try:
        tp = TrainPolicyParams(**known)
    except (TypeError, ValueError) as exc:
        raise ArtifactError(
            f"policy {folder}: recorded train_policy parameters are not valid ({exc})"
        ) from None
    kwargs = tp.ppo_kwargs()
    import torch

    kwargs["policy_kwargs"] = {
        **info["architecture"],
        "activation_fn": getattr(torch.nn, info["architecture"]["activation_fn"]),
    }
    env_cls = type("SpacesEnv", (_SpacesEnv, gym.Env), {})
    venv = DummyVecEnv([lambda: env_cls(policy.observation_space, policy.action_space)])
    with warnings.catch_warnings():  # a one-environment dummy: SB3 warns about the minibatch split
        warnings.simplefilter("ignore")
        model = PPO("MlpPolicy", venv, device="cpu", verbose=0, **kwargs)
    model.policy.load_state_dict(policy.state_dict(), strict=True)
    model.num_timesteps = int(info.get("timesteps", 0))
    written = {"model": out}
    make_dirs(out.parent)
    atomic_write_bytes(out, lambda p: model.save(p))
    if info.get("vecnormalize"):
        vn = load_vecnormalize(folder, info)
        wrapper = VecNormalize(
            venv,
            training=False,
            norm_obs=bool(vn["norm_obs"]),
            norm_reward=bool(vn["norm_reward"]),
            clip_obs=float(vn["clip_obs"]),
            clip_reward=float(vn["clip_reward"]),
            gamma=float(vn["gamma"]),
            epsilon=float(vn["epsilon"]),
        )
        apply_vecnormalize(wrapper, vn)
        vn_path = out.with_name(out.stem + "_vecnormalize.pkl")
        atomic_write_bytes(vn_path, lambda p: wrapper.save(str(p)))
        written["vecnormalize"] = vn_path
    return written
