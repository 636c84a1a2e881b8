r"""Action frames of a policy: the heading as the environment takes it, or relative to the target.

The environment's heading action is absolute, ``theta = (u + 1) pi`` with ``u`` clipped to
``[-1, 1]`` (:class:`~ckmtool.env.spaces.ActionCodec`), so ``u = -1`` and ``u = +1`` are both +x.
An MLP actor is a continuous function of the observation, and the heading that points at a target
winds once around it: somewhere around every target the actor's output has to cross the seam, and
wherever it does so it points the wrong way. Measured (oracle knowledge, 200
evaluation layouts of the default city): the cloned greedy expert, 98.5 % success in the
environment's frame, succeeded on 88.5–90 %; in the 8 failures inspected, the actor's heading sat
clipped at ``u = -1`` (+x) while the expert's was 0.47 (south), and the UAV pushed into the east
wall until ``T_max``. With the heading relative to the bearing of the target (below), the same
warm start succeeded on 98.5 % in 43.2 s.

``frame = "target"`` (``train_policy.heading_frame``): the policy's heading action ``u`` means
``theta = beta + u pi``, where ``beta`` is the bearing from the UAV to its target -- the reported
horizontal position of the first user block of the observation the policy sees (the
:func:`~ckmtool.env.observation.priority_order`, so ``user_order: priority``) while any payload is
left, else home. Flying at the target is ``u = 0``; the seam is at "straight away from it", which a
sensible policy rarely needs. The environment itself is unchanged: :meth:`TargetHeading.to_env`
turns the policy's action into the environment's before every step (a VecEnv wrapper in training,
:class:`FramedPolicy` in evaluation, and the warm start's expert labels go the other way with
:meth:`TargetHeading.from_env`). The frame is a function of the observation alone, so the policy stays
Markov; it is recorded in ``policy.json``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ckmtool.env.spaces import ActionCodec, ObsLayout
from ckmtool.errors import UserError

HEADING_FRAMES = ("absolute", "target")
"""``train_policy.heading_frame`` values: the environment's heading, or relative to the target."""


def check_frame(frame: str) -> str:
    """``frame`` if it is one of :data:`HEADING_FRAMES`; else one clear error."""
    if frame not in HEADING_FRAMES:
        raise UserError(f"unknown heading_frame {frame!r}; choose one of {', '.join(HEADING_FRAMES)}")
    return frame


@dataclass(frozen=True)
class TargetHeading:
    """The ``target`` frame for observations of ``n_users`` users (see module docstring).

    Parameters
    ----------
    n_users : int
        User blocks of the observation.
    feedback : bool
        Whether the observation carries the link feedback (:class:`~ckmtool.env.spaces.ObsLayout`).
    size_m : tuple of float
        Scene extent ``(Lx, Ly)`` (or ``(Lx, Ly, Lz)``); the observation's positions are scaled by it. [m]
    home_xy_m : tuple of float
        Home position ``(x, y)``, the target once every payload is delivered. [m]
    """

    n_users: int
    feedback: bool
    size_m: tuple
    home_xy_m: tuple = (0.0, 0.0)

    @classmethod
    def of(cls, config) -> TargetHeading:
        """The frame for a :class:`~ckmtool.env.core.MissionConfig`."""
        return cls(
            config.n_users, config.link_feedback, tuple(config.scenario.size_m), tuple(config.home_m[:2])
        )

    def bearing_rad(self, obs) -> np.ndarray:
        """Bearing ``[n]`` from the UAV to its target for priority-sorted observations ``[n, D]``. [rad]"""
        obs = np.atleast_2d(np.asarray(obs, dtype=float))
        layout = ObsLayout(self.n_users, self.feedback)
        users = layout.users(obs)
        lx, ly = float(self.size_m[0]), float(self.size_m[1])
        waiting = (users[:, :, layout.PAYLOAD] > 0).any(axis=1)
        tx = np.where(waiting, users[:, 0, layout.GU_X] * lx, self.home_xy_m[0])
        ty = np.where(waiting, users[:, 0, layout.GU_Y] * ly, self.home_xy_m[1])
        return np.arctan2(ty - obs[:, layout.Y] * ly, tx - obs[:, layout.X] * lx)

    def to_env(self, obs, actions) -> np.ndarray:
        """The environment's actions ``[n, 4]`` for the policy's ``actions`` taken on ``obs``."""
        act = np.array(np.atleast_2d(actions), dtype=np.float32, copy=True)
        h = ActionCodec.HEADING
        theta = self.bearing_rad(obs) + np.clip(act[:, h], ActionCodec.LOW, ActionCodec.HIGH) * np.pi
        act[:, h] = np.mod(theta, 2 * np.pi) / np.pi - 1.0
        return act

    def from_env(self, obs, actions) -> np.ndarray:
        """The policy's actions ``[n, 4]`` that :meth:`to_env` turns into the environment's ``actions``."""
        act = np.array(np.atleast_2d(actions), dtype=np.float32, copy=True)
        h = ActionCodec.HEADING
        theta = (np.clip(act[:, h], ActionCodec.LOW, ActionCodec.HIGH) + 1.0) * np.pi
        act[:, h] = (np.mod(theta - self.bearing_rad(obs) + np.pi, 2 * np.pi) - np.pi) / np.pi
        return act


class FramedPolicy:
    """A policy (``predict(obs, deterministic)``, e.g. an SB3 policy) whose actions are in the
    ``target`` frame, seen from outside in the environment's frame."""

    def __init__(self, policy, frame: TargetHeading):
        self.policy, self.frame = policy, frame

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        out = self.policy.predict(obs, deterministic=deterministic)
        actions = np.asarray(out[0] if isinstance(out, tuple) else out)
        env = self.frame.to_env(obs, actions)
        return (env[0] if np.ndim(obs) == 1 else env), None


def framed(policy, info: dict, config):
    """``policy`` as the environment sees it, by the ``heading_frame`` recorded in its ``policy.json``
    ``info`` (absent: ``absolute``, policies trained before frames existed)."""
    from ckmtool.artifacts import ArtifactError

    frame = info.get("heading_frame", "absolute")
    if frame not in HEADING_FRAMES:
        raise ArtifactError(
            f"policy.json: unknown heading_frame {frame!r} (one of {', '.join(HEADING_FRAMES)})"
        )
    if frame == "absolute":
        return policy
    if info.get("user_order") != "priority":
        raise ArtifactError("policy.json: heading_frame target needs user_order priority")
    return FramedPolicy(policy, TargetHeading.of(config))
