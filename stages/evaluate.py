"""Stage ``evaluate``: every trained policy on the same seeded layouts (paired comparison).

Inputs: ``<out>/policy/<run>/`` for each run in ``evaluate.policies`` and the CKMs they fly with.
Outputs (``<out>/eval/``): ``episodes.parquet`` (one row per episode), ``trajectories.parquet`` (per
slot), ``summary.parquet`` (mean and 95 % CI per policy) and ``metrics.json``.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Annotated

import numpy as np
import pandas as pd
import pyarrow as pa
import typer

from ckmtool.artifacts import ArtifactError, provenance, read_scene, register_schema, write_json, write_table
from ckmtool.config import BaseParams, to_dict
from ckmtool.env.observation import observation_transform
from ckmtool.evaluation import (
    SUMMARY_KEYS,
    EvaluateParams,
    make_layouts,
    paired_differences,
    rollout,
    summarize,
)
from ckmtool.planners import GreedyPolicy, OraclePlanner, lower_bound_s
from ckmtool.policy import TrainPolicyParams
from stages.common import (
    OutOpt,
    ParamsOpt,
    ProfileOpt,
    SeedOpt,
    ensure_writable,
    load_params,
    progress_bar,
    report_errors,
)
from stages.train_policy import env_kwargs_for, mission_scene

STAGE = "evaluate"
PLANNER = "planner"
"""Policy name of the non-learned reference (ckmtool.planners.OraclePlanner: knows the true channel)."""
GREEDY = "greedy"
"""Policy name of the observation-only reference (ckmtool.planners.GreedyPolicy)."""
REFERENCES = (PLANNER, GREEDY)
BOUND_KEYS = ("n_users", "home_radius_m", "scenario", "radio", "kinematics", "channel_options")


register_schema(
    "eval_summary",
    pa.schema(
        [("policy", pa.string()), ("knowledge", pa.string()), ("cep_m", pa.float64()), ("n", pa.int64())]
        + [(k, pa.float64()) for k in SUMMARY_KEYS if k != "n"]
        + [("flight_time_over_bound", pa.float64())]
    ),
    nonfinite_ok=[k for k in SUMMARY_KEYS if k != "n"] + ["flight_time_over_bound"],  # NaN: no success
)
register_schema(
    "eval_users",
    pa.schema(
        [("policy", pa.string()), ("layout_seed", pa.int64())]
        + [(f"gu_{axis}_m", pa.float64()) for axis in "xyz"]
    ),
)
register_schema(
    "eval_paired",
    pa.schema(
        [("policy_a", pa.string()), ("policy_b", pa.string()), ("metric", pa.string())]
        + [(k, pa.float64()) for k in ("mean_diff", "low", "high")]
        + [("n", pa.int64())]
    ),
)
register_schema(
    "eval_trajectories",
    pa.schema(
        [("policy", pa.string()), ("layout_seed", pa.int64()), ("t_s", pa.float64())]
        + [(k, pa.float64()) for k in ("x_m", "y_m", "z_m", "transmit_power_w", "payload_left_bits")]
        + [("served", pa.int64())]
    ),
)
register_schema(
    "eval_episodes",
    pa.schema(
        [
            ("policy", pa.string()),
            ("knowledge", pa.string()),
            ("cep_m", pa.float64()),
            ("world", pa.string()),
            ("layout_seed", pa.int64()),
            ("flight_time_s", pa.float64()),
            ("success", pa.bool_()),
            ("served", pa.int64()),
            ("energy_j", pa.float64()),
            ("failed_attempts", pa.int64()),
            ("boundary_hits", pa.int64()),
            ("reward", pa.float64()),
            ("lower_bound_s", pa.float64()),
        ]
    ),
    nonfinite_ok=["lower_bound_s"],  # inf: some user of the layout can never be served
)


def load_policy(folder: Path, expected_obs: int):
    """An SB3 PPO model and its observation transform; refuses a foreign or mismatched policy."""
    from stable_baselines3 import PPO

    info_path = folder / "policy.json"
    if not info_path.exists() or not (folder / "model.zip").exists():
        raise ArtifactError(f"no trained policy in {folder} (run `ckmtool train-policy` first)")
    info = json.loads(info_path.read_text())
    if info.get("observation_size") != expected_obs:
        raise ArtifactError(
            f"policy {folder} was trained for {info.get('observation_size')} observations, "
            f"the environment has {expected_obs}"
        )
    model = PPO.load(folder / "model.zip", device="cpu")
    try:  # the training wrapper stack: users re-ordered first, then VecNormalize
        transforms = [observation_transform(info.get("user_order", "index"))]
    except ValueError as exc:
        raise ArtifactError(f"policy {folder}: {exc}") from None
    if info.get("vecnormalize") and (folder / "vecnormalize.pkl").exists():
        import pickle

        with open(folder / "vecnormalize.pkl", "rb") as fh:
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


def is_planner(name: str) -> bool:
    """A non-learned reference: ``planner``, ``greedy`` or ``<reference>-<knowledge>-cep<k>``."""
    return any(name == ref or name.startswith(ref + "-") for ref in REFERENCES)


def planner_spec(name: str) -> tuple[str, float]:
    """``planner`` / ``greedy`` -> ("oracle", 0); ``planner-<knowledge>-cep<k>`` -> the planner that
    plans from that knowledge at the reported positions (CEP k); ``greedy-<knowledge>-cep<k>`` -> the
    greedy policy flying on that knowledge's association (CEP k)."""
    if name in REFERENCES:
        return "oracle", 0.0
    try:
        _, knowledge, cep = name.split("-")
        if not cep.startswith("cep"):
            raise ValueError
        return knowledge, float(cep[3:])
    except ValueError:
        raise ArtifactError(
            f"reference name {name!r} must look like planner-<knowledge>-cep<k> or greedy-<knowledge>-cep<k>"
        ) from None


def reference_policy(name: str):
    """The non-learned policy object of a reference name (see :func:`planner_spec`)."""
    if name.startswith(GREEDY):
        return GreedyPolicy()
    return OraclePlanner(use_belief=name != PLANNER)


def _ratio_to_bound(eps: pd.DataFrame) -> float:
    """Mean flight time / lower bound over the successful episodes (NaN without any)."""
    ok = eps[eps.success & np.isfinite(eps.lower_bound_s)]
    return float((ok.flight_time_s / ok.lower_bound_s).mean()) if len(ok) else float("nan")


def write_report(
    out: Path, folder: Path, summary: pd.DataFrame, paired: pd.DataFrame, *, params_profile
) -> Path:
    """``summary.md``: the policy table and the paper's claims, from the tables only."""
    from ckmtool.artifacts import atomic_write_bytes, read_table
    from ckmtool.report import summary_markdown

    sweep_path = out / "ckm_eval" / "cep_sweep.parquet"
    sweep = read_table(sweep_path, schema="cep_sweep")[0] if sweep_path.exists() else None
    convergence = None
    for run_name in ("pec-cep5", "oracle-cep0"):
        log = out / "policy" / run_name / "episodes.parquet"
        if log.exists():
            convergence = read_table(log, schema="policy_episodes")[0]
            break
    text = summary_markdown(
        summary,
        paired,
        sweep,
        convergence,
        profile=params_profile or "paper",
        provenance=f"artifacts under {out}",
    )
    return atomic_write_bytes(folder / "summary.md", lambda tmp: tmp.write_text(text))


def run(
    base: BaseParams,
    params: EvaluateParams,
    out: Path,
    *,
    policy_params: TrainPolicyParams,
    profile: str | None = None,
) -> dict[str, Path]:
    from ckmtool.env.core import make_config

    folder = ensure_writable(out / "eval")
    scene = mission_scene(base, out)
    t_max_s = base.kinematics.t_max_slots * base.kinematics.slot_s

    def layouts_in(sc):
        return make_layouts(
            sc,
            params.n_episodes,
            params.layout_seed,
            n_users=base.scenario.n_users,
            height_m=base.scenario.user_height_m,
        )

    def policy_info(run_name):
        info_path = out / "policy" / run_name / "policy.json"
        if not info_path.exists():
            raise ArtifactError(f"no trained policy in {info_path.parent} (run `ckmtool train-policy` first)")
        return json.loads(info_path.read_text())

    def knowledge_of(run_name) -> tuple[str, float]:
        """Knowledge and CEP of a planner name or a trained policy run."""
        if is_planner(run_name):
            return planner_spec(run_name)
        info = policy_info(run_name)
        return info["knowledge"], float(info["cep_m"])

    def run_params(run_name):
        knowledge, cep_m = knowledge_of(run_name)
        return dataclasses.replace(policy_params, knowledge=knowledge, cep_m=cep_m)

    # (name, policy run, world, env keyword arguments)
    jobs = [
        (name, name, "original", env_kwargs_for(base, run_params(name), out, scene=scene))
        for name in params.policies
    ]
    damaged_path = out / "data" / "scene_damaged.parquet"
    if params.dynamic and damaged_path.exists() and (out / params.updated_ckm / "ckm.json").exists():
        damaged = read_scene(damaged_path)
        for name, run_name, ckm_folder, belief in (
            ("pec-damaged", params.dynamic_pec, out / params.updated_ckm, damaged),
            ("os-damaged", params.dynamic_os, None, scene),  # the stale map believes in the old city
        ):
            kwargs = env_kwargs_for(base, run_params(run_name), out, scene=belief, ckm_folder=ckm_folder)
            kwargs.update(scene=damaged, belief_scene=belief)
            jobs.append((name, run_name, "damaged", kwargs))
    layouts = {"original": layouts_in(scene)}
    lays_scene = {"original": scene}
    if any(world == "damaged" for *_, world, _ in jobs):
        lays_scene["damaged"] = jobs[-1][3]["scene"]
        layouts["damaged"] = layouts_in(lays_scene["damaged"])
    bounds = {}
    for world, lays in layouts.items():
        cfg = make_config(
            knowledge="oracle",
            **{k: v for k, v in jobs[0][3].items() if k in BOUND_KEYS},
            scene=lays_scene[world],
        )
        with progress_bar(f"lower bounds ({world} city)", len(lays)) as update:
            bounds[world] = {}
            for i, lay in enumerate(lays):
                bounds[world][lay.seed] = lower_bound_s(cfg, lay.true_m)
                update(i + 1)
    frames, trajectories, summary = [], [], []
    for name, run_name, world, kwargs in jobs:
        config = make_config(**kwargs)
        knowledge, cep_m = knowledge_of(run_name)
        info = {"knowledge": knowledge, "cep_m": cep_m}
        if is_planner(run_name):
            model, transform = reference_policy(run_name), None
        else:
            model, transform, _ = load_policy(out / "policy" / run_name, config.observation_space().shape[0])
        lays = layouts[world]
        with progress_bar(f"evaluating {name}", len(lays)) as update:
            eps, traj = rollout(
                model,
                config,
                lays,
                batch=params.batch,
                obs_transform=transform,
                record={lay.seed for lay in lays},
                on_progress=update,
            )
        eps["lower_bound_s"] = eps.layout_seed.map(bounds[world]).astype(float)
        eps.insert(0, "world", world)
        eps.insert(0, "cep_m", float(info["cep_m"]))
        eps.insert(0, "knowledge", info["knowledge"])
        eps.insert(0, "policy", name)
        frames.append(eps)
        trajectories.append(traj.assign(policy=name))
        summary.append(
            {
                "policy": name,
                "knowledge": info["knowledge"],
                "cep_m": float(info["cep_m"]),
                **summarize(eps, t_max_s),
                "flight_time_over_bound": _ratio_to_bound(eps),
            }
        )
    episodes = pd.concat(frames, ignore_index=True)
    all_params = {"base": to_dict(base), "evaluate": to_dict(params)}
    meta = provenance(stage=STAGE, schema="eval_episodes", params=all_params, seed=params.layout_seed)
    written = {
        "episodes": write_table(episodes, folder / "episodes.parquet", schema="eval_episodes", meta=meta)
    }
    written["trajectories"] = write_table(
        pd.concat(trajectories, ignore_index=True),
        folder / "trajectories.parquet",
        schema="eval_trajectories",
        meta=meta,
    )
    summary_df = pd.DataFrame(summary)
    meta = {**meta, "schema": "eval_summary"}
    written["summary"] = write_table(summary_df, folder / "summary.parquet", schema="eval_summary", meta=meta)
    # pairs only within one world: the layouts of the damaged city are other users
    paired = pd.concat(
        [paired_differences(g, t_max_s) for _, g in episodes.groupby("world", sort=False)], ignore_index=True
    )
    users = pd.concat(
        [
            pd.DataFrame(
                {
                    "policy": name,
                    "layout_seed": np.repeat([lay.seed for lay in layouts[world]], base.scenario.n_users),
                    **{
                        f"gu_{axis}_m": np.concatenate([lay.true_m[:, k] for lay in layouts[world]])
                        for k, axis in enumerate("xyz")
                    },
                }
            )
            for name, _, world, _ in jobs
        ],
        ignore_index=True,
    )
    written["users"] = write_table(users, folder / "users.parquet", schema="eval_users", meta=meta)
    written["paired"] = write_table(paired, folder / "paired.parquet", schema="eval_paired", meta=meta)
    written["report"] = write_report(out, folder, summary_df, paired, params_profile=profile)
    written["metrics"] = write_json(
        {
            r["policy"]: {
                k: (round(v, 4) if isinstance(v, float) and np.isfinite(v) else v)
                for k, v in r.items()
                if k != "policy"
            }
            for r in summary
        },
        folder / "metrics.json",
    )
    return written


@report_errors
def command(
    params: ParamsOpt = Path("params.yaml"),
    profile: ProfileOpt = None,
    out: OutOpt = Path("artifacts"),
    seed: SeedOpt = None,
    policies: Annotated[
        str | None, typer.Option(help="Comma-separated policy runs, e.g. 'pec-cep5,os-cep5'.")
    ] = None,
    n_episodes: Annotated[int | None, typer.Option(help="Layouts per policy. [count]")] = None,
    dynamic: Annotated[
        bool | None,
        typer.Option(
            "--dynamic/--no-dynamic", help="Also fly the damaged city (pec updated map vs os stale map)."
        ),
    ] = None,
    dynamic_pec: Annotated[
        str | None, typer.Option(help="Run flown as pec-damaged (a policy run or planner-pec-cep<k>).")
    ] = None,
    dynamic_os: Annotated[
        str | None, typer.Option(help="Run flown as os-damaged (a policy run or planner-os-cep<k>).")
    ] = None,
    threads: Annotated[int, typer.Option(help="torch CPU threads. [count]")] = 1,
) -> None:
    """Evaluate trained policies on the same seeded layouts (mean and 95 % CI)."""
    import torch

    torch.set_num_threads(threads)
    overrides = {
        "base.seed": seed,
        "evaluate.policies": [p.strip() for p in policies.split(",") if p.strip()] if policies else None,
        "evaluate.n_episodes": n_episodes,
        "evaluate.dynamic": dynamic,
        "evaluate.dynamic_pec": dynamic_pec,
        "evaluate.dynamic_os": dynamic_os,
    }
    base, stage = load_params(params, "evaluate", profile=profile, overrides=overrides)
    _, policy_params = load_params(params, "train_policy", profile=profile, overrides={})
    written = run(base, stage, out, policy_params=policy_params, profile=profile)
    for name, path in written.items():
        typer.echo(f"wrote {name}: {path}")
    typer.echo(
        pd.read_parquet(written["summary"])[
            ["policy", "n", "success_rate", "flight_time_success_s", "flight_time_capped_s", "energy_j"]
        ].to_string(index=False)
    )
