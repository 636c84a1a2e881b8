"""PPO (stable-baselines3) for the UAV mission: configuration, wrapper stack, logging, resume.

The wrapper stack, in one place (:func:`make_training_env`)::

    UavCommVecEnv(n_envs)          # N missions stepped together (ckmtool.env)
      -> VecMonitor                # episode return / length in info["episode"]
      -> PotentialShaping          # optional, reward_shaping = "potential"
      -> VecSortUsers              # optional, user_order = "priority" (ckmtool.env.observation)
      -> VecNormalize              # optional observation / reward normalisation (saved with the model)

Checkpoints and the exact resume of a killed run: :mod:`ckmtool.resume`.

SB3 is used as a library: ``PPO`` is configured through keyword arguments, ``policy_kwargs`` and
callbacks, never subclassed.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pandas as pd
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

from ckmtool.compensation import COMPENSATIONS
from ckmtool.config import TRUTHS, ConfigError, check_range
from ckmtool.env.frames import HEADING_FRAMES, TargetHeading
from ckmtool.env.observation import USER_ORDERS, observation_transform
from ckmtool.env.wrappers import PotentialShaping, VecSortUsers, VecTargetHeading
from ckmtool.imitation import EXPERTS, SELECTIONS
from ckmtool.knowledge import VARIANTS
from ckmtool.positioning import CONVENTIONS
from ckmtool.schemas import EPISODE_COLUMNS

SHAPING = ("none", "potential")

FLAGS: dict[str, str] = {
    "train_policy.seed": "--train-seed",
    "train_policy.knowledge": "--knowledge",
    "train_policy.cep_m": "--cep",
    "train_policy.episodes": "--episodes",
    "train_policy.n_envs": "--n-envs",
    "train_policy.learning_rate": "--learning-rate",
    "train_policy.reward_shaping": "--reward-shaping",
    "train_policy.user_order": "--user-order",
    "train_policy.imitation_missions": "--imitation-missions",
    "train_policy.dagger_rounds": "--dagger-rounds",
    "train_policy.truth": "--truth",
}
"""The keys of ``train_policy`` with a flag of their own, in the order of ``--help``; each flag's
help, type and choices are its field's (:func:`ckmtool.pipeline.params_doc.flags`)."""


@dataclass(frozen=True)
class TrainPolicyParams:
    """``train_policy`` section: one PPO run. Defaults are the paper's (Table I)."""

    knowledge: str = "pec"
    """Channel knowledge of the UAV: oracle, los, ckm, pec or os (or a registered variant, ckmtool.knowledge)."""
    cep_m: float = 5.0
    """CEP of the reported user positions. [m]"""
    convention: str = "paper"
    """CEP convention (paper, circular, spherical)."""
    episodes: int = 40_000
    """Training episodes (paper: M = 40 000). [count]"""
    n_envs: int = 64
    """Missions stepped in parallel (one batched world-model and CKM call per step; not fixed by the
    paper, chosen for speed: docs/mission.md, "PPO settings"). [count]"""
    learning_rate: float = 1e-5
    """Adam learning rate (paper: 1e-5)."""
    n_steps: int = 160
    """Roll-out length per environment between PPO updates. [slots]"""
    batch_size: int = 256
    """Minibatch size of the PPO update."""
    n_epochs: int = 5
    """Passes over each roll-out (not fixed by the paper; SB3's default is 10)."""
    gamma: float = 0.99
    """Discount factor (paper: 0.99)."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    clip_range: float = 0.2
    """PPO clip range (paper: 0.2)."""
    ent_coef: float = 0.0
    """Entropy bonus."""
    log_std_init: float = 0.0
    """Initial log standard deviation of the Gaussian policy."""
    net_arch_pi: tuple[int, ...] = (256, 256)
    """Actor hidden layers (paper: 96-256-256-4)."""
    net_arch_vf: tuple[int, ...] = (256, 256)
    """Critic hidden layers (paper: 96-256-256-1)."""
    normalize_obs: bool = False
    """VecNormalize on observations (they are already in [0, 1])."""
    normalize_reward: bool = True
    """VecNormalize on rewards (scales the paper's small reward factors)."""
    reward_shaping: str = "none"
    """Reward shaping: 'none' (the paper's reward) or 'potential'. The potential shaping adds
    w (Phi(s') - Phi(s)) (see PotentialShaping)."""
    shaping_weight: float = 1.0
    """Scale of the potential Phi (see PotentialShaping)."""
    user_order: str = "index"
    """Order of the user blocks the policy sees: 'index' (fixed, the paper's) or 'priority' (most
    urgent user first). With 'priority' the blocks are re-sorted every slot (see
    ckmtool.env.observation)."""
    heading_frame: str = "absolute"
    """Frame of the policy's heading action: 'absolute' (the environment's, the paper's) or 'target'
    (relative to the bearing of the first user of the priority order, home when all are served;
    needs user_order 'priority'; see ckmtool.env.frames)."""
    link_feedback: bool = False
    """Observation with link feedback (False: the paper's): each user block also carries the bits it
    received in the last slot and the link state (see ckmtool.env.spaces.ObsLayout)."""
    imitation_missions: int = 0
    """Warm start: missions of the expert cloned into the actor before PPO (0 = off, the paper).
    Their (observation, action) pairs pre-train the actor by behaviour cloning (see
    ckmtool.imitation). [count]"""
    imitation_expert: str = "greedy"
    """Expert of the warm start: 'greedy' (ckmtool.planners.GreedyPolicy) or 'planner' (OraclePlanner)."""
    dagger_rounds: int = 0
    """DAgger rounds after the cloning: the actor flies, the expert labels the states it visits. [count]"""
    dagger_missions: int = 200
    """Missions flown per DAgger round."""
    imitation_epochs: int = 30
    """Passes over the demonstrations of the first cloning fit (the expert's missions)."""
    dagger_epochs: int = 30
    """Passes over all demonstrations so far in each DAgger round's refit. The actor starts from the
    previous round's weights, so fewer passes than ``imitation_epochs`` suffice (choice, fast profile)."""
    imitation_lr: float = 1e-3
    """Adam learning rate of the cloning fits (one Adam for the cloning and every DAgger refit)."""
    imitation_batch_size: int = 512
    """Minibatch of the cloning fits."""
    dagger_select: str = "best"
    """DAgger iterate the warm start keeps: 'best' (the actor whose own training flights succeeded
    most, scored by one extra round of flights) or 'last' (see ckmtool.imitation.warm_start)."""
    critic_warmup_episodes: int = 0
    """PPO episodes at the start during which only the critic learns (the cloned actor is frozen)."""
    home_radius_m: float = 25.0
    """The mission ends when all payloads are delivered and the UAV is this close to home. [m]"""
    robust_ckm: str = "ckm/robust-cep5"
    """Robust CKM folder (pec, os), relative to the artifacts root."""
    plain_ckm: str = "ckm/plain"
    """Plain CKM folder (ckm), relative to the artifacts root."""
    truth: str = "world"
    """Who decides delivery: 'world' (the world model at the true positions) or 'ckm' (the paper's
    Sec. III-D). With 'ckm' the CKM ``truth_ckm`` decides, at the true positions with flag 0."""
    truth_ckm: str = "ckm/robust-cep5"
    """CKM folder that decides delivery when ``truth`` is 'ckm', relative to the artifacts root."""
    compensation: str = "none"
    """Online belief correction from the link outcomes: 'none' (paper) or 'offset'
    (ckmtool.compensation: per-user offset from delivered rates and failed links)."""
    checkpoint_every_episodes: int = 500
    """Checkpoint period; a killed run resumes from the last one."""
    seed: int = 0
    """Training seed of the run (PPO, warm start, DAgger; the city and the CKMs stay on
    ``base.seed``); s > 0 writes the replicate ``policy/<run>-seed<s>``. Seed 0 is the run the
    figures show (``policy/<run>``); ``evaluate.policy_seeds`` flies the replicates beside it."""

    def __post_init__(self):
        from ckmtool.layout import confine

        for key in ("robust_ckm", "plain_ckm", "truth_ckm"):  # folders inside the artifacts root
            confine(getattr(self, key), key=f"train_policy.{key}")
        if self.knowledge not in VARIANTS:
            raise ConfigError(f"unknown knowledge {self.knowledge!r}; choose one of {', '.join(VARIANTS)}")
        if self.convention not in CONVENTIONS:
            raise ConfigError(
                f"train_policy.convention must be one of {', '.join(CONVENTIONS)}, got {self.convention!r}"
            )
        if self.compensation not in COMPENSATIONS:
            raise ConfigError(
                f"train_policy.compensation must be one of {', '.join(COMPENSATIONS)}, got {self.compensation!r}"
            )
        if self.truth not in TRUTHS:
            raise ConfigError(f"train_policy.truth must be one of {', '.join(TRUTHS)}, got {self.truth!r}")
        if self.reward_shaping not in SHAPING:
            raise ConfigError(
                f"reward_shaping must be one of {', '.join(SHAPING)}, got {self.reward_shaping!r}"
            )
        if not isinstance(self.link_feedback, bool):
            raise ConfigError(f"train_policy.link_feedback must be true or false, got {self.link_feedback!r}")
        if self.heading_frame not in HEADING_FRAMES:
            raise ConfigError(
                f"train_policy.heading_frame must be one of {', '.join(HEADING_FRAMES)}, got {self.heading_frame!r}"
            )
        if self.heading_frame == "target" and (self.user_order != "priority" or self.normalize_obs):
            raise ConfigError(
                "train_policy.heading_frame: target needs user_order: priority and normalize_obs: false "
                "(the target is the first user block of the observation the policy sees)"
            )
        if self.user_order not in USER_ORDERS:
            raise ConfigError(f"user_order must be one of {', '.join(USER_ORDERS)}, got {self.user_order!r}")
        if self.dagger_select not in SELECTIONS:
            raise ConfigError(
                f"dagger_select must be one of {', '.join(SELECTIONS)}, got {self.dagger_select!r}"
            )
        if self.imitation_expert not in EXPERTS:
            raise ConfigError(
                f"imitation_expert must be one of {', '.join(EXPERTS)}, got {self.imitation_expert!r}"
            )
        if self.cep_m < 0:
            raise ConfigError(f"cep_m must be >= 0 m, got {self.cep_m}")
        if self.imitation_missions > 0 and self.normalize_obs:
            raise ConfigError(
                "train_policy.imitation_missions needs normalize_obs: false (the cloned actor sees raw observations)"
            )
        for name in ("imitation_missions", "dagger_rounds", "critic_warmup_episodes"):
            check_range(f"train_policy.{name}", getattr(self, name), ge=0)
        for name in (
            "episodes",
            "n_envs",
            "n_steps",
            "batch_size",
            "n_epochs",
            "checkpoint_every_episodes",
            "dagger_missions",
            "imitation_epochs",
            "dagger_epochs",
            "imitation_batch_size",
            "learning_rate",
            "clip_range",
            "home_radius_m",
            "imitation_lr",
        ):
            check_range(f"train_policy.{name}", getattr(self, name), gt=0)
        if not 0 < self.gamma <= 1 or not 0 < self.gae_lambda <= 1:
            raise ConfigError("train_policy.gamma and gae_lambda must be in (0, 1]")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"train_policy.seed must be an integer >= 0, got {self.seed!r}")

    @property
    def run_name(self) -> str:
        """Folder name ``<knowledge>-cep<k>`` (e.g. ``pec-cep5``)."""
        from ckmtool.runs import RunName

        return str(RunName.policy(self.knowledge, self.cep_m))

    def ppo_kwargs(self) -> dict:
        """Keyword arguments of ``stable_baselines3.PPO``."""
        return dict(
            learning_rate=self.learning_rate,
            n_steps=self.n_steps,
            batch_size=self.batch_size,
            n_epochs=self.n_epochs,
            gamma=self.gamma,
            gae_lambda=self.gae_lambda,
            clip_range=self.clip_range,
            ent_coef=self.ent_coef,
            policy_kwargs=dict(
                net_arch=dict(pi=list(self.net_arch_pi), vf=list(self.net_arch_vf)),
                log_std_init=self.log_std_init,
            ),
        )


def make_training_env(env_kwargs: dict, params: TrainPolicyParams, seed: int, *, training: bool = True):
    """The whole wrapper stack (see module docstring)."""
    from ckmtool.env import UavCommVecEnv

    venv = UavCommVecEnv(params.n_envs, **env_kwargs)
    venv.seed(seed)
    venv = VecMonitor(venv)
    if params.reward_shaping == "potential":
        core = venv.unwrapped if hasattr(venv, "unwrapped") else venv
        venv = PotentialShaping(
            venv,
            weight=params.shaping_weight,
            payload_bits=core.radio.payload_bits,
            n_users=core.n_users,
            diag_m=float(np.linalg.norm(core.scene.size_m)),
        )
    if params.user_order == "priority":
        venv = VecSortUsers(venv)
    if params.heading_frame == "target":
        venv = VecTargetHeading(venv)
    if params.normalize_obs or params.normalize_reward:
        venv = VecNormalize(
            venv,
            training=training,
            norm_obs=params.normalize_obs,
            norm_reward=params.normalize_reward,
            gamma=params.gamma,
        )
    return venv


KILL_ENV = "CKMTOOL_TEST_KILL_AFTER"
"""Test-only: ``checkpoint:N`` kills the process (SIGKILL, no clean-up) right after it wrote its N-th
checkpoint, ``warm-start:N`` after the N-th round of the warm start (tests/test_resume.py)."""


def _kill_point(event: str, count: int) -> None:
    """SIGKILL this process when :data:`KILL_ENV` names this event (tests of the resume only)."""
    if os.environ.get(KILL_ENV) == f"{event}:{count}":
        os.kill(os.getpid(), signal.SIGKILL)


class EpisodeLogger(BaseCallback):
    """Logs one row per finished episode and stops training after ``n_episodes`` (SB3 callback).

    With a ``checkpoint_dir`` it also writes a checkpoint (:func:`ckmtool.resume.save_checkpoint`)
    at the first roll-out start after every ``checkpoint_every`` episodes, and at the first roll-out
    start of a run when ``checkpoint_first`` (after a warm start). Roll-out starts are the only
    points from which a resumed run can continue exactly (:mod:`ckmtool.resume`).
    """

    def __init__(
        self,
        n_episodes: int,
        *,
        rows: list | None = None,
        checkpoint_dir: Path | None = None,
        checkpoint_every: int = 500,
        checkpoint_first: bool = False,
        fingerprint: str = "",
        on_episode: Callable[[int], None] | None = None,
        imitation: list | None = None,
        warmup: CriticWarmup | None = None,
        resumed_from_episode: list | None = None,
    ):
        super().__init__()
        self.n_episodes = n_episodes
        self.rows = rows if rows is not None else []
        self.checkpoint_dir = checkpoint_dir
        self.checkpoint_every = checkpoint_every
        self.fingerprint = fingerprint
        self.on_episode = on_episode
        self.imitation = imitation or []  # the warm start's report, saved with every checkpoint
        self.warmup = warmup
        self.resumed_from_episode = list(resumed_from_episode or [])
        self._saved_block = len(self.rows) // checkpoint_every  # a resumed run: this one is on disk
        self._save_first = checkpoint_first
        self.checkpoints_written = 0

    def _on_rollout_start(self) -> None:
        if self.checkpoint_dir is None:
            return
        block = len(self.rows) // self.checkpoint_every
        if block > self._saved_block or self._save_first:
            from ckmtool.resume import save_checkpoint

            save_checkpoint(
                self.checkpoint_dir,
                self.model,
                fingerprint=self.fingerprint,
                rows=self.rows,
                imitation=self.imitation,
                warmup_count=self.warmup.count if self.warmup is not None else len(self.rows),
                resumed_from_episode=self.resumed_from_episode,
            )
            self._saved_block, self._save_first = block, False
            self.checkpoints_written += 1
            _kill_point("checkpoint", self.checkpoints_written)

    def _on_step(self) -> bool:
        for done, info in zip(self.locals["dones"], self.locals["infos"], strict=True):
            if not done or "episode" not in info:
                continue
            self.rows.append(
                {
                    "episode": len(self.rows),
                    "timesteps": int(self.num_timesteps),
                    "flight_time_s": float(info["flight_time_s"]),
                    "reward": float(info["episode"]["r"]),
                    "success": bool(info["is_success"]),
                    "served": int(info["served"]),
                    "energy_j": float(info["energy_j"]),
                    "failed_attempts": int(info["failed_attempts"]),
                    "boundary_hits": int(info["boundary_hits"]),
                }
            )
            if self.on_episode is not None:
                self.on_episode(len(self.rows))
        return len(self.rows) < self.n_episodes

    def frame(self) -> pd.DataFrame:
        return pd.DataFrame(self.rows, columns=EPISODE_COLUMNS).iloc[: self.n_episodes]


class CriticWarmup(BaseCallback):
    """Freezes the actor (hidden layers, mean head, log std) until ``episodes`` episodes have ended.

    After a warm start (ckmtool.imitation) the critic knows nothing: the first PPO updates would
    follow advantages from a random value function and undo the cloned actor. While frozen, PPO
    updates only the critic, from roll-outs of the cloned actor.
    """

    def __init__(self, episodes: int, done_so_far: int = 0):
        super().__init__()
        self.episodes = episodes
        self.count = done_so_far
        self._frozen: list = []

    def _on_training_start(self) -> None:
        if self.count < self.episodes:
            from ckmtool.imitation import actor_parameters

            self._frozen = actor_parameters(self.model.policy) + [self.model.policy.log_std]
            for p in self._frozen:
                p.requires_grad_(False)

    def _on_step(self) -> bool:
        self.count += int(np.sum(self.locals["dones"]))
        if self._frozen and self.count >= self.episodes:
            for p in self._frozen:
                p.requires_grad_(True)
            self._frozen = []
        return True


class TrainedPolicy(NamedTuple):
    """What :func:`train_ppo` returns."""

    model: PPO
    venv: object
    """The training wrapper stack (its VecNormalize statistics are saved with the policy)."""
    episodes: pd.DataFrame
    """One row per training episode (:data:`ckmtool.schemas.EPISODE_COLUMNS`)."""
    imitation: list
    """The warm start's per-round report (empty without a warm start)."""
    resumed_from_episode: list
    """Episodes of the checkpoints this run was resumed from (empty when it ran in one go)."""


def _new_run(env_kwargs: dict, params: TrainPolicyParams, seed: int, tensorboard_log: str | None):
    venv = make_training_env(env_kwargs, params, seed)
    model = PPO(
        "MlpPolicy",
        venv,
        seed=seed,
        device="cpu",
        verbose=0,
        tensorboard_log=tensorboard_log,
        **params.ppo_kwargs(),
    )
    return venv, model


def train_ppo(
    env_kwargs: dict,
    params: TrainPolicyParams,
    *,
    seed: int,
    checkpoint_dir: Path | None = None,
    fingerprint: str = "",
    on_episode: Callable[[int], None] | None = None,
    tensorboard_log: str | None = None,
    on_imitation_round: Callable[[int], None] | None = None,
    on_notice: Callable[[str], None] | None = None,
) -> TrainedPolicy:
    """Train PPO for ``params.episodes`` episodes (see :class:`TrainedPolicy`).

    With ``params.imitation_missions > 0`` a new model's actor is first warm-started from a
    non-learned expert (:func:`ckmtool.imitation.warm_start`). With ``checkpoint_dir`` the run writes
    checkpoints there, and a checkpoint of the same run (``fingerprint``) found at the start is
    resumed exactly (:mod:`ckmtool.resume`): the result equals an uninterrupted run's. A kill during
    the warm start leaves no checkpoint (the first one is written when PPO starts), so the next run
    starts the warm start again from the beginning. A checkpoint that fails a safety check is not
    used: ``on_notice`` gets one line saying so, and the run starts over.
    """
    from ckmtool.resume import CheckpointError, check_checkpointable, load_checkpoint, restore

    venv, model = _new_run(env_kwargs, params, seed, tensorboard_log)
    resume = None
    if checkpoint_dir is not None:
        check_checkpointable(venv)
        try:
            resume = load_checkpoint(checkpoint_dir, fingerprint)
            if resume is not None:
                restore(model, resume)
        except CheckpointError as exc:
            if on_notice is not None:
                on_notice(f"{exc}; not resumed, training starts from episode 0")
            resume = None
            venv, model = _new_run(env_kwargs, params, seed, tensorboard_log)  # restore may have begun
    imitation = resume.imitation if resume is not None else []
    if resume is not None and imitation and on_imitation_round is not None:
        on_imitation_round(len(imitation))  # done before the checkpoint: its bar ends at N/N
    if resume is None and params.imitation_missions > 0:
        from ckmtool.imitation import warm_start

        def on_round(done: int) -> None:
            if on_imitation_round is not None:
                on_imitation_round(done)
            _kill_point("warm-start", done)

        imitation = warm_start(
            model,
            venv.unwrapped.config,
            missions=params.imitation_missions,
            dagger_rounds=params.dagger_rounds,
            dagger_missions=params.dagger_missions,
            epochs=params.imitation_epochs,
            dagger_epochs=params.dagger_epochs,
            lr=params.imitation_lr,
            seed=seed,
            expert=params.imitation_expert,
            transform=observation_transform(params.user_order, feedback=venv.unwrapped.config.link_feedback),
            batch_size=params.imitation_batch_size,
            select=params.dagger_select,
            frame=TargetHeading.of(venv.unwrapped.config) if params.heading_frame == "target" else None,
            on_round=on_round,
        )
    rows = resume.rows if resume is not None else []
    resumed = resume.resumed_from_episode + [len(rows)] if resume is not None else []
    warmup = None
    if params.critic_warmup_episodes > 0:
        warmup = CriticWarmup(
            params.critic_warmup_episodes, done_so_far=resume.warmup_count if resume is not None else 0
        )
    logger = EpisodeLogger(
        params.episodes,
        rows=rows,
        checkpoint_dir=checkpoint_dir,
        checkpoint_every=params.checkpoint_every_episodes,
        checkpoint_first=resume is None and params.imitation_missions > 0,
        fingerprint=fingerprint,
        on_episode=on_episode,
        imitation=imitation,
        warmup=warmup,
        resumed_from_episode=resumed,
    )
    if on_episode is not None and rows:
        on_episode(len(rows))
    if len(rows) < params.episodes:
        # the same total for a resumed run (SB3 adds num_timesteps back): identical progress schedule
        t_max = env_kwargs.get("kinematics").t_max_slots if env_kwargs.get("kinematics") else 160
        budget = (params.episodes + params.n_envs) * t_max + params.n_steps * params.n_envs
        callbacks = [logger] + ([warmup] if warmup is not None else [])
        model.learn(
            total_timesteps=budget - model.num_timesteps,
            callback=CallbackList(callbacks),
            reset_num_timesteps=resume is None,
        )
    return TrainedPolicy(model, venv, logger.frame(), imitation, resumed)
