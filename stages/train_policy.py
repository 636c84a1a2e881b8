"""Stage ``train-policy``: PPO flies the mission with one kind of channel knowledge.

Inputs: ``params.yaml`` (``base``, ``train_policy``), ``<out>/data/scene.parquet`` (the city the
CKMs were trained on; a random city from ``base.seed`` when absent and no CKM is needed), and the
CKM folder the knowledge needs (``ckm``: plain, ``pec``/``os``: robust).
Outputs (``<out>/policy/<knowledge>-cep<k>/``): ``model.zip`` (SB3), ``vecnormalize.pkl`` (SB3's
VecNormalize statistics, when used), ``episodes.parquet`` (one row per training episode: Fig. 9) and
``policy.json`` (what the policy needs to be evaluated: knowledge, CEP, observation size, scene id,
profile and parameters). Checkpoints under ``<out>/.checkpoints/`` let a killed run resume.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path
from typing import Annotated

import pyarrow as pa
import typer

from ckmtool.artifacts import (
    ArtifactError,
    atomic_folder,
    provenance,
    read_scene,
    register_schema,
    write_json,
    write_table,
)
from ckmtool.config import BaseParams, to_dict
from ckmtool.policy import TrainPolicyParams
from stages.common import (
    OutOpt,
    ParamsOpt,
    ProfileOpt,
    SeedOpt,
    ensure_writable,
    load_params,
    progress_bars,
    report_errors,
    stream_rng,
)
from stages.gen_data import build_scene

STAGE = "train-policy"
RNG_PPO = 31
register_schema(
    "policy_episodes",
    pa.schema(
        [
            ("episode", pa.int64()),
            ("timesteps", pa.int64()),
            ("flight_time_s", pa.float64()),
            ("reward", pa.float64()),
            ("success", pa.bool_()),
            ("served", pa.int64()),
            ("energy_j", pa.float64()),
            ("failed_attempts", pa.int64()),
            ("boundary_hits", pa.int64()),
        ]
    ),
)


def mission_scene(base: BaseParams, out: Path):
    """The city of the mission: the one gen-data simulated (and the CKMs learnt), else the random one."""
    path = out / "data" / "scene.parquet"
    return read_scene(path) if path.exists() else build_scene(base)


def env_kwargs_for(
    base: BaseParams, params: TrainPolicyParams, out: Path, *, scene=None, ckm_folder=None
) -> dict:
    """Keyword arguments of :class:`ckmtool.env.UavCommEnv` for this run."""
    scene = scene if scene is not None else mission_scene(base, out)
    kwargs = dict(
        knowledge=params.knowledge,
        cep_m=params.cep_m,
        convention=params.convention,
        scene=scene,
        n_users=base.scenario.n_users,
        home_radius_m=params.home_radius_m,
        scenario=base.scenario,
        radio=base.radio,
        kinematics=base.kinematics,
        channel_options=base.channel,
    )
    if params.knowledge in ("ckm", "pec", "os"):
        folder = ckm_folder or out / (params.plain_ckm if params.knowledge == "ckm" else params.robust_ckm)
        if not (folder / "ckm.json").exists():
            raise ArtifactError(
                f"knowledge {params.knowledge!r} needs a CKM, none at {folder} (run train-ckm)"
            )
        from ckmtool.ckm.model import Ckm

        ckm = Ckm.load(folder)
        want = "plain" if params.knowledge == "ckm" else "robust"
        if ckm.kind != want:
            raise ArtifactError(f"knowledge {params.knowledge!r} needs a {want} CKM, {folder} is {ckm.kind}")
        if not ckm.trained_on(scene):
            raise ArtifactError(f"CKM {folder} was not trained on the mission's scene {scene.scene_id}")
        kwargs["ckm"] = ckm
    return kwargs


def run(
    base: BaseParams,
    params: TrainPolicyParams,
    out: Path,
    *,
    profile: str | None = None,
    tensorboard_log: str | None = None,
) -> Path:
    from ckmtool.policy import train_ppo

    target = out / "policy" / params.run_name
    ensure_writable(target.parent)
    env_kwargs = env_kwargs_for(base, params, out)
    all_params = {"base": to_dict(base), "train_policy": to_dict(params)}
    fingerprint = hashlib.sha256(json.dumps(all_params, sort_keys=True).encode()).hexdigest()
    ckpt = out / ".checkpoints" / f"policy-{params.run_name}"
    seed = int(stream_rng(base.seed, RNG_PPO).integers(2**31))
    bars = [(f"PPO {params.run_name} (episodes)", params.episodes)]
    if params.imitation_missions > 0:
        bars.insert(0, (f"warm start {params.run_name} (rounds)", params.dagger_rounds + 1))
    with progress_bars(*bars) as updates:
        update, on_round = updates[-1], (updates[0] if len(updates) > 1 else None)
        model, venv, episodes, imitation = train_ppo(
            env_kwargs,
            params,
            seed=seed,
            checkpoint_dir=ckpt,
            fingerprint=fingerprint,
            on_episode=update,
            tensorboard_log=tensorboard_log,
            on_imitation_round=on_round,
        )
    scene = env_kwargs["scene"]
    info = {
        "knowledge": params.knowledge,
        "cep_m": params.cep_m,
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
        "imitation": imitation,
        "params": all_params,
    }
    with atomic_folder(target) as tmp:
        model.save(tmp / "model.zip")
        if info["vecnormalize"]:
            venv.save(str(tmp / "vecnormalize.pkl"))
        meta = provenance(stage=STAGE, schema="policy_episodes", params=all_params, seed=base.seed)
        write_table(episodes, tmp / "episodes.parquet", schema="policy_episodes", meta=meta)
        write_json(info, tmp / "policy.json")
    shutil.rmtree(ckpt, ignore_errors=True)
    return target


@report_errors
def command(
    params: ParamsOpt = Path("params.yaml"),
    profile: ProfileOpt = None,
    out: OutOpt = Path("artifacts"),
    seed: SeedOpt = None,
    knowledge: Annotated[
        str | None, typer.Option(help="Channel knowledge: oracle, los, ckm, pec or os.")
    ] = None,
    cep: Annotated[
        float | None, typer.Option("--cep", help="CEP of the reported user positions. [m]")
    ] = None,
    episodes: Annotated[int | None, typer.Option(help="Training episodes. [count]")] = None,
    n_envs: Annotated[int | None, typer.Option(help="Missions stepped in parallel. [count]")] = None,
    learning_rate: Annotated[float | None, typer.Option(help="Adam learning rate. [1]")] = None,
    reward_shaping: Annotated[
        str | None, typer.Option(help="'none' (paper reward) or 'potential' (potential-based shaping).")
    ] = None,
    user_order: Annotated[
        str | None,
        typer.Option(
            help="'index' (users in fixed order, the paper's) or 'priority' (most urgent user first)."
        ),
    ] = None,
    imitation_missions: Annotated[
        int | None,
        typer.Option(help="Warm start: planner missions cloned into the actor before PPO (0 = off). [count]"),
    ] = None,
    dagger_rounds: Annotated[
        int | None, typer.Option(help="DAgger rounds after the cloning (warm start only). [count]")
    ] = None,
    threads: Annotated[
        int, typer.Option(help="torch CPU threads (1 is fastest on 2 busy cores). [count]")
    ] = 1,
    tensorboard: Annotated[
        Path | None, typer.Option(help="Also write a TensorBoard log to this folder (needs `tensorboard`).")
    ] = None,
) -> None:
    """Train a PPO policy (stable-baselines3) for the flight-time-minimisation mission."""
    import torch

    torch.set_num_threads(threads)
    overrides = {
        "base.seed": seed,
        "train_policy.knowledge": knowledge,
        "train_policy.cep_m": cep,
        "train_policy.episodes": episodes,
        "train_policy.n_envs": n_envs,
        "train_policy.learning_rate": learning_rate,
        "train_policy.reward_shaping": reward_shaping,
        "train_policy.user_order": user_order,
        "train_policy.imitation_missions": imitation_missions,
        "train_policy.dagger_rounds": dagger_rounds,
    }
    base, stage = load_params(params, "train_policy", profile=profile, overrides=overrides)
    folder = run(base, stage, out, profile=profile, tensorboard_log=str(tensorboard) if tensorboard else None)
    typer.echo(f"wrote policy: {folder}")
    typer.echo(f"training log: {folder / 'episodes.parquet'}")
