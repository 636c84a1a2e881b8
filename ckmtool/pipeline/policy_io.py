"""Saving and loading a trained policy folder (``policy/<run>/``): SB3's own file formats.

``model.zip`` (``PPO.save``), ``vecnormalize.pkl`` (``VecNormalize.save``, when used),
``episodes.parquet`` (the training log) and ``policy.json`` (what the policy needs to be evaluated).
"""

from __future__ import annotations

import json
from pathlib import Path

from ckmtool.artifacts import ArtifactError, atomic_folder, write_json, write_table
from ckmtool.pipeline.layout import POLICY_EPISODES, POLICY_INFO, POLICY_MODEL, POLICY_VECNORMALIZE


def read_policy_info(folder: Path) -> dict:
    """The ``policy.json`` of a trained run; refuses a folder without one."""
    info_path = Path(folder) / POLICY_INFO
    if not info_path.exists():
        raise ArtifactError(f"no trained policy in {info_path.parent} (run `ckmtool train-policy` first)")
    return json.loads(info_path.read_text())


def save_policy(target: Path, model, venv, episodes, info: dict, *, meta: dict) -> Path:
    """Write a policy folder in one rename (``info["vecnormalize"]`` says whether to save ``venv``)."""
    with atomic_folder(target) as tmp:
        model.save(tmp / POLICY_MODEL)
        if info["vecnormalize"]:
            venv.save(str(tmp / POLICY_VECNORMALIZE))
        write_table(episodes, tmp / POLICY_EPISODES, schema="policy_episodes", meta=meta)
        write_json(info, tmp / POLICY_INFO)
    return target


def load_policy(folder: Path, expected_obs: int):
    """An SB3 PPO model, its observation transform (or None) and its ``policy.json``.

    Refuses a foreign policy or one trained for another observation size.
    """
    from stable_baselines3 import PPO

    from ckmtool.env.observation import observation_transform

    folder = Path(folder)
    if not (folder / POLICY_INFO).exists() or not (folder / POLICY_MODEL).exists():
        raise ArtifactError(f"no trained policy in {folder} (run `ckmtool train-policy` first)")
    info = json.loads((folder / POLICY_INFO).read_text())
    if info.get("observation_size") != expected_obs:
        raise ArtifactError(
            f"policy {folder} was trained for {info.get('observation_size')} observations, "
            f"the environment has {expected_obs}"
        )
    model = PPO.load(folder / POLICY_MODEL, device="cpu")
    try:  # the training wrapper stack: users re-ordered first, then VecNormalize
        feedback = bool(info.get("link_feedback", False))
        transforms = [observation_transform(info.get("user_order", "index"), feedback=feedback)]
    except ValueError as exc:
        raise ArtifactError(f"policy {folder}: {exc}") from None
    if info.get("vecnormalize") and (folder / POLICY_VECNORMALIZE).exists():
        import pickle

        with open(folder / POLICY_VECNORMALIZE, "rb") as fh:
            vn = pickle.load(fh)  # SB3's own VecNormalize format
        if vn.norm_obs:
            transforms.append(vn.normalize_obs)
    transforms = [t for t in transforms if t is not None]
    if not transforms:
        return model, None, info

    def transform(obs):
        for t in transforms:
            obs = t(obs)
        return obs

    return model, transform, info
