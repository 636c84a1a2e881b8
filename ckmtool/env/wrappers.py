"""Stable-Baselines3 VecEnv wrappers of the training environment: potential-based reward shaping,
the user-order transform and the target heading frame (:func:`ckmtool.policy.make_training_env`
stacks them; :mod:`ckmtool.resume` rebuilds the same stack when it resumes a run)."""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper

from ckmtool.env.frames import TargetHeading
from ckmtool.env.observation import observation_transform


class PotentialShaping(VecEnvWrapper):
    """Potential-based reward shaping, ``r' = r + w (Phi(s') - Phi(s))`` (Ng, Harada, Russell 1999).

    Phi(s) = -(remaining payload share) - 1 - (distance to the nearest waiting user's reported
    position) / D while payload is left, and -(distance to home) / D once everything is delivered
    (D = scene diagonal); it is computed from ``info`` (only what the UAV knows) and is 0 at home
    after success. The potential
    difference is undiscounted (gamma_shaping = 1): with the discounted form ``gamma Phi(s') - Phi(s)``
    and Phi < 0, every slot would earn ``(1 - gamma) |Phi|`` for merely staying alive, which in
    practice taught PPO to prolong the mission. For gamma = 0.99 the undiscounted form is
    policy-invariant up to that same small discounting term.
    """

    def __init__(self, venv, *, weight: float, payload_bits: float, n_users: int, diag_m: float):
        super().__init__(venv)
        self.weight = weight
        self.total_bits = payload_bits * n_users
        self.diag_m = diag_m
        self._phi = np.zeros(self.num_envs)

    def _potential(self, infos) -> np.ndarray:
        phi = np.zeros(len(infos))
        for i, info in enumerate(infos):
            left_bits = np.asarray(info["payload_left_bits"], dtype=float)
            uav = np.asarray(info["uav_position_m"], dtype=float)
            left = float(left_bits.sum()) / self.total_bits
            if left > 0:  # guide towards the nearest user (reported position) still waiting
                waiting = np.asarray(info["gu_reported_position_m"], dtype=float)[left_bits > 0]
                nearest = float(np.min(np.linalg.norm(waiting - uav, axis=1))) / self.diag_m
                phi[i] = -left - 1.0 - nearest
            else:
                phi[i] = -float(np.linalg.norm(uav - np.asarray(info["home_m"], dtype=float))) / self.diag_m
        return phi

    def reset(self):
        obs = self.venv.reset()
        self._phi = self._potential(self.unwrapped.reset_infos)
        return obs

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        new_phi = self._potential(infos)  # infos of finished missions describe their last state
        shaped = new_phi - self._phi
        rewards = rewards + self.weight * shaped
        # after an auto-reset the next potential is that of the new episode's first state
        reset_phi = self._potential(self.unwrapped.reset_infos) if np.any(dones) else new_phi
        self._phi = np.where(dones, reset_phi, new_phi)
        return obs, rewards.astype(np.float32), dones, infos


class VecSortUsers(VecEnvWrapper):
    """Applies :func:`ckmtool.env.observation.sort_users` to every observation (``user_order = "priority"``).

    ``feedback`` says whether the observations carry the link feedback (default: the wrapped
    ``UavCommVecEnv``'s ``config.link_feedback``, else False).
    """

    def __init__(self, venv, *, feedback: bool | None = None):
        super().__init__(venv)
        if feedback is None:
            config = getattr(venv.unwrapped, "config", None)
            feedback = bool(getattr(config, "link_feedback", False))
        self._transform = observation_transform("priority", feedback=feedback)

    def reset(self):
        return self._transform(self.venv.reset())

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        for info in infos:
            if "terminal_observation" in info:
                info["terminal_observation"] = self._transform(info["terminal_observation"])
        return self._transform(obs), rewards, dones, infos


class VecTargetHeading(VecEnvWrapper):
    """The policy's heading in the ``target`` frame (:mod:`ckmtool.env.frames`): each action is turned
    into the environment's with the observation it was chosen on (the last one this wrapper returned,
    users already in priority order)."""

    def __init__(self, venv):
        super().__init__(venv)
        self.frame = TargetHeading.of(venv.unwrapped.config)
        self.last_obs = None

    def reset(self):
        self.last_obs = self.venv.reset()
        return self.last_obs

    def step_async(self, actions):
        self.venv.step_async(self.frame.to_env(self.last_obs, actions))

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        self.last_obs = obs  # after an auto-reset: the new episode's first observation
        return obs, rewards, dones, infos
