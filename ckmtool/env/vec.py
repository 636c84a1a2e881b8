"""``UavCommVecEnv``: N missions stepped together, with SB3 ``VecEnv`` semantics.

Steps N UAVs with one world-model call and one knowledge (CKM) call per step, covering all
``N x n_users`` pairs, instead of N separate environments. Semantics follow SB3's ``DummyVecEnv``:
a finished mission is reset at once, its last observation is in ``info["terminal_observation"]``,
``info["TimeLimit.truncated"]`` tells truncation from termination, ``seed(s)`` gives mission ``i`` the
seed ``s + i`` at the next ``reset()``, and ``set_options`` passes reset options. Mission ``i``
reproduces ``UavCommEnv(**env_kwargs)`` reset with seed ``s + i`` and fed the same actions.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from ckmtool.env.core import ConfigViews, MissionBatch, make_config
from ckmtool.errors import UserError


class UavCommVecEnv(ConfigViews, VecEnv):
    """``n_envs`` missions of ``UavCommEnv(**env_kwargs)`` in one batched simulation.

    Parameters
    ----------
    n_envs : int
        Number of parallel missions.
    **env_kwargs
        Keywords of :class:`~ckmtool.env.UavCommEnv` (``knowledge``, ``ckm_path``, ``cep_m``, ...);
        all missions share the scene and the channel knowledge.
    """

    def __init__(self, n_envs: int = 8, **env_kwargs):
        if isinstance(n_envs, bool) or not isinstance(n_envs, int | np.integer) or n_envs < 1:
            raise UserError(f"n_envs must be an integer >= 1, got {n_envs!r}")
        self.config = make_config(**env_kwargs)
        self._batch = MissionBatch(self.config, int(n_envs))
        self.render_mode = None  # read by VecEnv.__init__ through get_attr
        super().__init__(int(n_envs), self.config.observation_space(), self.config.action_space())
        self._generators: list[np.random.Generator | None] = [None] * self.num_envs
        self._actions: np.ndarray | None = None

    def _generator(self, i: int, seed: int | None) -> np.random.Generator:
        # as gymnasium.Env.reset(seed=...): a given seed makes a new generator, None keeps the old one
        if seed is not None or self._generators[i] is None:
            self._generators[i], _ = seeding.np_random(seed)
        return self._generators[i]

    def reset(self) -> np.ndarray:
        rows = list(range(self.num_envs))
        gens = [self._generator(i, self._seeds[i]) for i in rows]
        self._batch.reset_rows(rows, gens, self._options)
        self.reset_infos = self._batch.infos(rows)
        self._reset_seeds()
        self._reset_options()
        return self._batch.observation()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async(actions)")
        if any(g is None for g in self._generators):
            raise RuntimeError("call reset() before step()")
        rewards, terminated, truncated = self._batch.step(self._actions, self._generators)
        self._actions = None
        obs = self._batch.observation()
        infos = self._batch.infos()
        dones = terminated | truncated
        for i in range(self.num_envs):
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        done_rows = np.flatnonzero(dones)
        if len(done_rows):
            for i in done_rows:
                infos[i]["terminal_observation"] = obs[i].copy()
            self._batch.reset_rows(done_rows, [self._generators[i] for i in done_rows])
            obs[done_rows] = self._batch.observation(done_rows)
            for i, info in zip(done_rows, self._batch.infos(done_rows), strict=True):
                self.reset_infos[i] = info
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        pass

    # ------------------------------------------------------------------ SB3 plumbing
    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """Settings shared by all missions (``knowledge``, ``config``, ``observation_space``, ...)."""
        value = getattr(self, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise NotImplementedError(
            "UavCommVecEnv missions share one configuration; build a new UavCommVecEnv to change it"
        )

    def env_method(
        self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs
    ) -> list[Any]:
        raise NotImplementedError(
            f"UavCommVecEnv has no per-mission environment objects to call {method_name!r} on; "
            "use UavCommEnv with DummyVecEnv for that"
        )

    def env_is_wrapped(self, wrapper_class, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]
