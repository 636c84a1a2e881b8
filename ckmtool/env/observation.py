"""Observation transforms of the UAV mission: a pure function of the observation, so any policy,
planner or roll-out can apply it (``ckmtool.evaluation.rollout(obs_transform=...)``) and the env's
own observation stays the paper's.

``priority`` ordering (**choice**, ``train_policy.user_order``): the paper fixes *what* is observed per
user, not in which order. Reordering the 15 user blocks every slot so that block 0 is always the most
urgent user turns "find the user that matters among 15 slots" into "look at slot 0", which an MLP
learns far more easily (see README, "Policy training"). The order is

1. users with payload left that are **not** associated (``alpha = 0``: the UAV believes it cannot
   reach them from here), nearest first;
2. users with payload left that are associated, nearest first;
3. users already served, nearest first.

Ties keep the users' index order (stable sort). The UAV block (first 6 values) is unchanged.

With the link feedback (:class:`~ckmtool.env.spaces.ObsLayout`, ``feedback=True``) the UAV knows
whether bits flowed, so the order follows the link instead of the belief's association:

1. users with payload left whose link did not deliver in the last slot, nearest first -- the UAV
   should get closer to them, whether its belief associated them (failed: belief above, truth
   below P_min) or not;
2. users with payload left that received bits in the last slot, nearest first;
3. users with payload left whose link did not deliver although the UAV is right above their
   reported position (within :data:`OVERHEAD` of the scene's extent in x and y): given up from
   here, so that the expert moves on instead of hovering over them for ever;
4. users already served, nearest first.

The length of an observation does not say whether it carries the link feedback
(:class:`~ckmtool.env.spaces.ObsLayout`), so every function takes ``feedback`` (default False, the
paper's layout); the feedback fields travel with their user block.
"""

from __future__ import annotations

from functools import partial

import numpy as np

from ckmtool.env.spaces import ObsLayout
from ckmtool.errors import UserError

OVERHEAD = 0.01
"""A user is "right below" the UAV when their normalised x and y differ by at most this (10 m in the
default 1000 m city)."""
USER_ORDERS = ("index", "priority")
"""``index``: users in their fixed order (the paper's layout); ``priority``: see the module docstring."""


def priority_order(obs: np.ndarray, *, feedback: bool = False) -> np.ndarray:
    """Permutation ``[..., n_users]`` of the user blocks of ``obs [..., D]`` (see module)."""
    obs = np.asarray(obs)
    layout = ObsLayout.of(obs, feedback=feedback)
    users = layout.users(obs)
    waiting = users[..., layout.PAYLOAD] > 0
    if feedback:
        delivered = users[..., layout.LINK] > 0.75
        uav = layout.uav(obs)[..., None, :]
        below = (np.abs(users[..., layout.GU_X] - uav[..., layout.X]) <= OVERHEAD) & (
            np.abs(users[..., layout.GU_Y] - uav[..., layout.Y]) <= OVERHEAD
        )
        group = np.where(waiting, np.where(delivered, 1.0, np.where(below, 2.0, 0.0)), 3.0)
    else:
        covered = users[..., layout.ALPHA] > 0.5
        group = np.where(waiting, np.where(covered, 1.0, 0.0), 2.0)
    # distance is scaled to [0, 1]: group * 2 + distance sorts by group first, then distance
    return np.argsort(group * 2.0 + users[..., layout.DISTANCE], axis=-1, kind="stable")


def sort_users(obs: np.ndarray, *, feedback: bool = False) -> np.ndarray:
    """``obs`` with its user blocks in :func:`priority_order` (same shape and dtype)."""
    obs = np.asarray(obs)
    layout = ObsLayout.of(obs, feedback=feedback)
    order = priority_order(obs, feedback=feedback)
    sorted_users = np.take_along_axis(layout.users(obs), order[..., None], axis=-2)
    return layout.with_users(obs, sorted_users)


def observation_transform(user_order: str, *, feedback: bool = False):
    """The transform for ``user_order`` (``None`` for ``index``) of observations with or without the
    link ``feedback``; raises ValueError on unknown names."""
    if user_order not in USER_ORDERS:
        raise UserError(f"unknown user_order {user_order!r}; choose one of {', '.join(USER_ORDERS)}")
    if user_order != "priority":
        return None
    return partial(sort_users, feedback=True) if feedback else sort_users
