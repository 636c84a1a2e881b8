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
"""

from __future__ import annotations

import numpy as np

from ckmtool.env.spaces import ObsLayout
from ckmtool.errors import UserError

USER_ORDERS = ("index", "priority")
"""``index``: users in their fixed order (the paper's layout); ``priority``: see the module docstring."""


def priority_order(obs: np.ndarray) -> np.ndarray:
    """Permutation ``[..., n_users]`` of the user blocks of ``obs [..., 6 + 6 n_users]`` (see module)."""
    obs = np.asarray(obs)
    layout = ObsLayout.of(obs)
    users = layout.users(obs)
    waiting = users[..., layout.PAYLOAD] > 0
    covered = users[..., layout.ALPHA] > 0.5
    group = np.where(waiting, np.where(covered, 1.0, 0.0), 2.0)
    # distance is scaled to [0, 1]: group * 2 + distance sorts by group first, then distance
    return np.argsort(group * 2.0 + users[..., layout.DISTANCE], axis=-1, kind="stable")


def sort_users(obs: np.ndarray) -> np.ndarray:
    """``obs`` with its user blocks in :func:`priority_order` (same shape and dtype)."""
    obs = np.asarray(obs)
    layout = ObsLayout.of(obs)
    order = priority_order(obs)
    sorted_users = np.take_along_axis(layout.users(obs), order[..., None], axis=-2)
    return layout.with_users(obs, sorted_users)


def observation_transform(user_order: str):
    """The transform for ``user_order`` (``None`` for ``index``); raises ValueError on unknown names."""
    if user_order not in USER_ORDERS:
        raise UserError(f"unknown user_order {user_order!r}; choose one of {', '.join(USER_ORDERS)}")
    return sort_users if user_order == "priority" else None
