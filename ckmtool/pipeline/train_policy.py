"""Step ``train-policy``: PPO flies the mission with one kind of channel knowledge.

Writes ``policy/<knowledge>-cep<k>/`` (``policy/<knowledge>-cep<k>-seed<s>/`` for a training seed
``train_policy.seed`` = s > 0; see :mod:`ckmtool.policy_io`); checkpoints under
``.checkpoints/policy-<folder>/`` let a killed run resume exactly (:mod:`ckmtool.resume`).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path

from ckmtool.artifacts import provenance, run_id
from ckmtool.config import BaseParams, to_dict
from ckmtool.imitation import warm_start_rounds
from ckmtool.layout import ArtifactLayout
from ckmtool.pipeline.mission import env_kwargs_for
from ckmtool.pipeline.support import (
    Progress,
    Stream,
    discard_checkpoint,
    ensure_writable,
    no_progress,
    stream_rng,
    warn,
)
from ckmtool.policy_io import save_policy

STAGE = "train-policy"


def _fingerprint(all_params: dict, env_kwargs: dict) -> str:
    """What a checkpoint must share with the run to be resumed: the parameters, the city and the
    weights of the CKMs flown with (a retrained map between a kill and the rerun starts over)."""
    inputs = {"scene_id": env_kwargs["scene"].scene_id}
    for key in ("ckm", "truth_ckm"):
        if hasattr(env_kwargs.get(key), "metadata"):
            inputs[key] = env_kwargs[key].metadata()["weights_hash"]
    text = json.dumps({"params": all_params, "inputs": inputs}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def training_seed(base_seed: int, train_seed: int) -> int:
    """The seed of a policy's training (PPO, the warm start's expert layouts, DAgger): from the master
    seed and ``train_policy.seed``, as :func:`ckmtool.pipeline.train_ckm.training_seed` does for the
    maps (seed 0 keeps the stream of the runs trained before training seeds existed)."""
    sub = (train_seed,) if train_seed else ()
    return int(stream_rng(base_seed, Stream.PPO, *sub).integers(2**31))


def run_flags(run: str | None, knowledge: str | None, cep_m: float | None) -> tuple:
    """``(knowledge, cep_m)`` of ``train-policy``'s flags: ``--run <knowledge>-cep<k>`` (DVC's seed
    matrix names the run) or ``--knowledge`` / ``--cep``, not both."""
    if run is None:
        return knowledge, cep_m
    from ckmtool.errors import UserError
    from ckmtool.runs import RunName

    parsed = RunName.parse(run)
    if parsed.is_reference or parsed.cep_m is None:
        raise UserError(f"--run must name a trained run <knowledge>-cep<k>, got {run!r}")
    if knowledge is not None or cep_m is not None:
        raise UserError("give --run or --knowledge / --cep, not both")
    return parsed.knowledge, parsed.cep_m


def run(
    base: BaseParams,
    params,
    layout: ArtifactLayout | Path,
    *,
    profile: str | None = None,
    tensorboard_log: str | None = None,
    progress: Progress | None = None,
    notice: Callable[[str], None] | None = None,
) -> Path:
    """Train a PPO policy (``params``: :class:`ckmtool.policy.TrainPolicyParams`); returns its folder.

    A checkpoint of the same run (same parameters, scene and CKM weights) is resumed exactly
    (:mod:`ckmtool.resume`); one that cannot be used safely is ignored and ``notice`` (default: a
    ``warning:`` line on stderr) says why.
    """
    from ckmtool.policy import train_ppo

    layout = ArtifactLayout.of(layout)
    run_name = ArtifactLayout.seed_name(params.run_name, params.seed)
    target = layout.output(layout.policy(params.run_name, params.seed), key="train-policy run")
    layout.output(layout.checkpoint("policy", run_name), key="train-policy checkpoints")
    ensure_writable(target.parent)
    env_kwargs = env_kwargs_for(base, params, layout)
    all_params = {"base": to_dict(base), "train_policy": to_dict(params)}
    fingerprint = _fingerprint(all_params, env_kwargs)
    ckpt = layout.checkpoint("policy", run_name)
    seed = training_seed(base.seed, params.seed)
    bars = [(f"PPO {run_name} (episodes)", params.episodes)]
    rounds = warm_start_rounds(params.dagger_rounds, params.dagger_select)
    if params.imitation_missions > 0:
        bars.insert(0, (f"warm start {run_name} (rounds)", rounds))
    with (progress or no_progress)(*bars) as updates:
        update, on_round = updates[-1], (updates[0] if len(updates) > 1 else None)
        model, venv, episodes, imitation, resumed = train_ppo(
            env_kwargs,
            params,
            seed=seed,
            checkpoint_dir=ckpt,
            fingerprint=fingerprint,
            # several missions can end in the last step: the log keeps the first `episodes`
            on_episode=lambda done: update(min(done, params.episodes)),
            tensorboard_log=tensorboard_log,
            on_imitation_round=on_round,
            on_notice=notice or warn,
        )
        update(len(episodes))
        if on_round is not None:  # a resumed run did its warm start before the checkpoint
            on_round(rounds)
    scene = env_kwargs["scene"]
    info = {
        "knowledge": params.knowledge,
        "cep_m": params.cep_m,
        "training_seed": params.seed,
        "convention": params.convention,
        "observation_size": int(venv.observation_space.shape[0]),
        "action_size": int(venv.action_space.shape[0]),
        "n_users": base.scenario.n_users,
        "scene_id": scene.scene_id,
        "profile": profile or "default",
        "episodes": len(episodes),
        "timesteps": int(model.num_timesteps),
        "vecnormalize": hasattr(venv, "obs_rms"),
        "user_order": params.user_order,
        "heading_frame": params.heading_frame,
        "link_feedback": params.link_feedback,
        "imitation": imitation,
        "resumed_from_episode": resumed,
        "params": all_params,
    }
    meta = provenance(stage=STAGE, schema="policy_episodes", params=all_params, seed=base.seed)
    meta["run_id"] = run_id(meta, [episodes])
    save_policy(target, model, venv, episodes, info, meta=meta)
    discard_checkpoint(ckpt)
    return target
