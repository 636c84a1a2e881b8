"""Gymnasium environment of the UAV communication mission (the paper's MDP; README "The mission as an MDP").

``import ckmtool.env`` registers ``ckmtool/UavComm-v0``::

    import gymnasium as gym
    import ckmtool.env

    env = gym.make("ckmtool/UavComm-v0", knowledge="pec", ckm_path="artifacts/ckm/robust-cep5", cep_m=5)
    vec = ckmtool.env.UavCommVecEnv(8, knowledge="pec", ckm_path="artifacts/ckm/robust-cep5", cep_m=5)

:class:`UavCommEnv` is one mission (gymnasium API); :class:`UavCommVecEnv` steps N missions with one
world-model call and one CKM call per step (SB3 ``VecEnv`` API; imported lazily because it needs
stable-baselines3). Both run the same physics, :class:`ckmtool.env.core.MissionBatch`;
:class:`ObsLayout` and :class:`ActionCodec` (:mod:`ckmtool.env.spaces`) are the observation layout and
action mapping every policy and planner reads and writes through.
"""

from __future__ import annotations

import gymnasium

from ckmtool.env.core import KNOWLEDGE_VARIANTS, POWER_MODES, MissionBatch, MissionConfig, make_config
from ckmtool.env.spaces import ActionCodec, ObsLayout
from ckmtool.env.uav_comm import UavCommEnv

ENV_ID = "ckmtool/UavComm-v0"
"""Registered gymnasium id."""

__all__ = [
    "ENV_ID",
    "ActionCodec",
    "ObsLayout",
    "KNOWLEDGE_VARIANTS",
    "POWER_MODES",
    "MissionBatch",
    "MissionConfig",
    "UavCommEnv",
    "UavCommVecEnv",
    "make_config",
]

if ENV_ID not in gymnasium.registry:
    # no max_episode_steps: the environment truncates itself at kinematics.t_max_slots
    gymnasium.register(id=ENV_ID, entry_point="ckmtool.env:UavCommEnv")


def __getattr__(name: str):
    if name == "UavCommVecEnv":
        from ckmtool.env.vec import UavCommVecEnv

        return UavCommVecEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
