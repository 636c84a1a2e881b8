"""Step ``evaluate``: every policy of ``evaluate.policies`` on the same seeded layouts (paired comparison).

Writes ``eval/episodes.parquet`` (one row per episode), ``trajectories.parquet`` (per slot),
``summary.parquet`` (mean and 95 % CIs per policy, over layouts and over training seeds),
``users.parquet``, ``paired.parquet``, ``summary.md`` and ``metrics.json``, as one set: the folder is filled aside and swapped in, and the
five tables share one ``run_id`` (``figures`` refuses tables of different runs).

A trained run flies with the CEP convention and home radius recorded in its ``policy.json``; the
references (``planner``, ``greedy``, ...) with those of the ``train_policy`` parameters given.

Training seeds (``evaluate.policy_seeds``): every trained run is flown as itself (seed 0) and as each
replicate ``policy/<run>-seed<s>`` on the same layouts, under the same job name with its seed in the
``training_seed`` column; the references are flown once (seed 0). Trajectories and user positions
are recorded for seed 0 only (the figures' example flights).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ckmtool.artifacts import (
    ArtifactError,
    atomic_folder,
    atomic_write_bytes,
    provenance,
    read_table,
    run_id,
    staged,
    write_json,
    write_table,
)
from ckmtool.config import BaseParams, to_dict
from ckmtool.evaluation import EvaluateParams, Layout, make_layouts, paired_differences, rollout, seed_summary
from ckmtool.invocation import hint
from ckmtool.knowledge import ORACLE, PEC, damaged_city_pair
from ckmtool.layout import CKM_INFO, POLICY_EPISODES, POLICY_INFO, ArtifactLayout
from ckmtool.pipeline.inputs import mission_scene
from ckmtool.pipeline.mission import env_kwargs_for
from ckmtool.pipeline.support import Progress, check_memory, ensure_writable, one_bar
from ckmtool.policy_io import load_policy, read_verified_info
from ckmtool.runs import DAMAGED, GREEDY, ORIGINAL, TOUR, RunName
from ckmtool.scene import read_scene

STAGE = "evaluate"
BOUND_KEYS = (
    "n_users",
    "home_radius_m",
    "scenario",
    "radio",
    "kinematics",
    "channel_options",
    "channel_params",
)
"""Mission settings of the lower bound (taken from the first job)."""
COMPENSATED = "offset"
"""Compensation of the second flight of ``evaluate.compensated`` runs (job name ``<run>+offset``)."""
CONVERGENCE_RUNS = (RunName.policy(PEC.name, 5.0), RunName.policy(ORACLE.name, 0.0))
"""Training logs checked by the report's convergence claim: of the first run that is trained, the logs of
every training seed (``evaluate.policy_seeds``) that exists."""


@dataclass(frozen=True)
class EvalJob:
    """One row group of the evaluation: a policy flown on one world's layouts."""

    name: str
    """Name in the tables' ``policy`` column (the run's name, or ``<knowledge>-damaged`` of the
    damaged-city pair, ``pec-damaged`` / ``os-damaged``)."""
    run: RunName
    """The run flown: a trained policy folder or a non-learned reference."""
    world: str
    """``original`` or ``damaged`` (the city flown in)."""
    knowledge: str
    """Channel knowledge of the run."""
    cep_m: float
    """CEP of the run's reported positions. [m]"""
    env_kwargs: dict
    """Keyword arguments of ``ckmtool.env.core.make_config`` (the mission)."""
    training_seed: int = 0
    """``train_policy.seed`` of the folder flown (``policy/<run>-seed<s>``; 0 for the references)."""
    teacher: str = ""
    """The reference the run was warm-started from (:func:`_teacher`), '' for none."""


# ------------------------------------------------------------------------------------------ the plan
def _run_params(
    run: RunName,
    policy_params,
    layout: ArtifactLayout,
    params: EvaluateParams,
    compensation: str | None = None,
    seed: int = 0,
):
    """``TrainPolicyParams`` a run flies with: knowledge and CEP of the run; a trained run also takes
    its convention, home radius and link feedback from its ``policy.json`` (a policy recorded before
    the feedback existed flies without); ``evaluate.truth``, ``evaluate.truth_ckm`` and
    ``evaluate.compensation`` (``params``; ``compensation`` when given) decide delivery and the belief
    correction of every run."""
    policy_params = dataclasses.replace(
        policy_params,
        truth=params.truth,
        truth_ckm=params.truth_ckm,
        compensation=params.compensation if compensation is None else compensation,
    )
    if run.is_reference:
        knowledge, cep_m = run.spec
        return dataclasses.replace(policy_params, knowledge=knowledge, cep_m=cep_m)
    info = read_verified_info(layout.policy(run, seed))
    recorded = (info.get("params") or {}).get("train_policy") or {}
    return dataclasses.replace(
        policy_params,
        knowledge=info["knowledge"],
        cep_m=float(info["cep_m"]),
        convention=info.get("convention", policy_params.convention),
        home_radius_m=float(recorded.get("home_radius_m", policy_params.home_radius_m)),
        link_feedback=bool(info.get("link_feedback", recorded.get("link_feedback", False))),
    )


def _teacher(run: RunName, layout: ArtifactLayout) -> str:
    """The non-learned reference a trained run was warm-started from: its recorded
    ``train_policy.imitation_expert`` flown with the run's knowledge and CEP (``greedy-los-cep5``), ''
    for a reference or a run trained without a warm start (``imitation_missions`` 0, the paper)."""
    if run.is_reference:
        return ""
    info = read_verified_info(layout.policy(run))
    recorded = (info.get("params") or {}).get("train_policy") or {}
    if int(recorded.get("imitation_missions") or 0) <= 0:
        return ""
    expert = str(recorded.get("imitation_expert") or GREEDY)
    return str(RunName.reference(expert, info["knowledge"], float(info["cep_m"])))


def check_trained(params: EvaluateParams, layout: ArtifactLayout, *, dynamic: bool) -> None:
    """Refuse, in one line, runs of ``params`` that have no trained folder, naming all of them and
    how to leave them out (``--policies`` without them, ``--no-dynamic`` for the damaged-city pair)."""
    used = {name: [] for name in params.policies}
    for name in (params.dynamic_pec, params.dynamic_os) if dynamic else ():
        used.setdefault(name, []).append("dynamic")
    missing = [
        name
        for name in used
        if not RunName.parse(name).is_reference and not (layout.policy(name) / POLICY_INFO).exists()
    ]
    if not missing:
        return
    keep = [name for name in params.policies if name not in missing]
    how = f"--policies {','.join(keep)}" if keep else "--policies planner,greedy"
    if any("dynamic" in used[name] for name in missing):
        how += " --no-dynamic"
    first = RunName.parse(missing[0])
    them = "it" if len(missing) == 1 else "them"
    raise ArtifactError(
        f"no trained policy for {', '.join(missing)} under {layout.root / 'policy'}: train {them} "
        f"({hint('train-policy', '--knowledge', first.knowledge, '--cep', f'{first.cep_m:g}')} for {first}) "
        f"or leave {them} out: {how}"
    )


def _trained_runs(params: EvaluateParams, *, dynamic: bool) -> list[str]:
    """The trained runs the jobs fly (``policies`` and, with ``dynamic``, the damaged-city pair)."""
    names = list(params.policies) + ([params.dynamic_pec, params.dynamic_os] if dynamic else [])
    return [n for n in dict.fromkeys(names) if not RunName.parse(n).is_reference]


def check_replicates(params: EvaluateParams, layout: ArtifactLayout, *, dynamic: bool) -> None:
    """Refuse, in one line, a missing replicate ``policy/<run>-seed<s>`` of ``evaluate.policy_seeds``
    (naming the command that trains it) or one that is not its run retrained with
    ``train_policy.seed`` = s (other settings than ``policy/<run>``'s)."""

    def settings(info: dict) -> dict:
        recorded = dict(info.get("params") or {})
        recorded["train_policy"] = {
            k: v for k, v in (recorded.get("train_policy") or {}).items() if k != "seed"
        }
        return recorded

    for name in _trained_runs(params, dynamic=dynamic):
        run = RunName.parse(name)
        for s in params.policy_seeds:
            folder = layout.policy(run, s)
            if not (folder / POLICY_INFO).exists():
                raise ArtifactError(
                    f"evaluate.policy_seeds {list(params.policy_seeds)} needs {folder.name}: run "
                    f"{hint('train-policy', '--knowledge', run.knowledge, '--cep', f'{run.cep_m:g}', '--train-seed', s)} (with the "
                    f"options that trained {run}), or set evaluate.policy_seeds to [] (--policy-seeds '')"
                )
            info = read_verified_info(folder)
            recorded = ((info.get("params") or {}).get("train_policy") or {}).get("seed")
            same = settings(info) == settings(read_verified_info(layout.policy(run)))
            if recorded != s or not same:
                raise ArtifactError(
                    f"{folder.name} is not {run} retrained with train_policy.seed {s} (recorded seed "
                    f"{recorded}; same settings: {same}): retrain it with the settings of {run}"
                )


def check_policy_city(run: RunName, layout: ArtifactLayout, scene) -> None:
    """Refuse a trained run whose ``policy.json`` records another city than the evaluation's
    original city ``scene`` (the damaged-city jobs fly a policy of the original city by design)."""
    recorded = read_verified_info(layout.policy(run)).get("scene_id")
    if recorded is not None and recorded != scene.scene_id:
        raise ArtifactError(
            f"policy {run} was trained in scene {recorded}, but this evaluation's city is scene "
            f"{scene.scene_id} ({layout.scene()}): retrain it here, or evaluate the artifacts it came from"
        )


TRAJECTORY_BYTES_PER_SLOT = 1024
"""Peak memory of one recorded slot of one mission (a Python dict of eight values, then its table
row), a conservative estimate for :func:`ckmtool.pipeline.support.check_memory`. [byte]"""


def plan(
    base: BaseParams, params: EvaluateParams, layout: ArtifactLayout, *, policy_params, scene
) -> list[EvalJob]:
    """The jobs: every run of ``params.policies`` in the original city, each of ``params.compensated``
    again with the online compensation (``<run>+offset``), then (``params.dynamic``, when the damaged
    scene and the updated CKM exist) the damaged-city pair (:func:`ckmtool.knowledge.damaged_city_pair`):
    ``pec-damaged`` (``dynamic_pec`` with the updated map) and ``os-damaged`` (``dynamic_os`` with the
    stale map)."""

    def jobs_of(name, run_text, world, **kwargs) -> list[EvalJob]:
        """The job of a run, once per training seed (``evaluate.policy_seeds``) when it is trained."""
        seeds = (0,) if RunName.parse(run_text).is_reference else (0, *params.policy_seeds)
        return [job(name, run_text, world, seed=s, **kwargs) for s in seeds]

    def job(
        name, run_text, world, *, belief, ckm_folder=None, fly_in=None, compensation=None, seed=0
    ) -> EvalJob:
        run = RunName.parse(run_text)
        rp = _run_params(run, policy_params, layout, params, compensation, seed)
        if not run.is_reference:
            check_policy_city(run, layout, scene)
        kwargs = env_kwargs_for(
            base,
            rp,
            layout,
            scene=belief,
            ckm_folder=ckm_folder,
            truth_ckm_folder=None if fly_in is None else updated,  # the map updated on the city flown in
            truth_scene=fly_in,
        )
        if fly_in is not None:  # the mission flies in ``fly_in``; the knowledge believes in ``belief``
            kwargs.update(scene=fly_in, belief_scene=belief)
        # a teacher only where it can fly the same missions: the original city, no compensation
        plain = world == ORIGINAL and compensation is None
        teacher = _teacher(run, layout) if plain else ""
        return EvalJob(str(name), run, world, rp.knowledge, float(rp.cep_m), kwargs, seed, teacher)

    damaged_path = layout.scene(damaged=True)
    updated = layout.resolve(params.updated_ckm, key="evaluate.updated_ckm")
    dynamic = params.dynamic and damaged_path.exists() and (updated / CKM_INFO).exists()
    check_trained(params, layout, dynamic=dynamic)
    check_replicates(params, layout, dynamic=dynamic)
    jobs = [j for name in params.policies for j in jobs_of(name, name, ORIGINAL, belief=scene)]
    jobs += [
        j
        for name in params.compensated
        if name in params.policies
        for j in jobs_of(f"{name}+{COMPENSATED}", name, ORIGINAL, belief=scene, compensation=COMPENSATED)
    ]
    if dynamic:
        damaged = read_scene(damaged_path)
        with_update, without = (RunName.damaged(v.name) for v in damaged_city_pair())
        jobs += jobs_of(
            with_update, params.dynamic_pec, DAMAGED, belief=damaged, ckm_folder=updated, fly_in=damaged
        )
        jobs += jobs_of(without, params.dynamic_os, DAMAGED, belief=scene, fly_in=damaged)  # the stale map
    return jobs


def _world_layouts(base, params, scene, jobs) -> tuple[dict[str, list[Layout]], dict]:
    """Seeded layouts and the scene of each world flown."""
    scenes = {ORIGINAL: scene}
    damaged = [j for j in jobs if j.world == DAMAGED]
    if damaged:
        scenes[DAMAGED] = damaged[-1].env_kwargs["scene"]
    layouts = {
        world: make_layouts(
            sc,
            params.n_episodes,
            params.layout_seed,
            n_users=base.scenario.n_users,
            height_m=base.scenario.user_height_m,
        )
        for world, sc in scenes.items()
    }
    return layouts, scenes


def _lower_bounds(
    jobs, layouts, scenes, progress, limit: int = 0
) -> dict[str, dict[int, tuple[float, float]]]:
    """Per world, the flight-time lower bounds ``(per-user, tour)`` of each layout
    (:func:`ckmtool.bounds.tour_bound`, which gives both; the first job's mission settings), of the
    first ``limit`` layouts only when ``limit`` > 0 (NaN for the others). [s]"""
    from ckmtool.bounds import tour_bound
    from ckmtool.env.core import make_config

    bounds = {}
    if jobs[0].env_kwargs["truth"] != "world":  # a bound of the world model only
        nan = (float("nan"), float("nan"))
        return {world: {lay.seed: nan for lay in lays} for world, lays in layouts.items()}
    nan = (float("nan"), float("nan"))
    for world, lays in layouts.items():
        settings = {k: v for k, v in jobs[0].env_kwargs.items() if k in BOUND_KEYS}
        cfg = make_config(knowledge="oracle", **settings, scene=scenes[world])
        bounded = lays[:limit] if limit else lays
        bounds[world] = {lay.seed: nan for lay in lays}
        with one_bar(progress, f"lower bounds ({world} city)", len(bounded)) as update:
            for i, lay in enumerate(bounded):
                tb = tour_bound(cfg, lay.true_m)
                bounds[world][lay.seed] = (tb.per_user.time_s, tb.time_s)
                update(i + 1)
    return bounds


def reference_policy(run: RunName):
    """The non-learned policy object of a reference run."""
    from ckmtool.planners import GreedyPolicy, OraclePlanner
    from ckmtool.tour_planner import TourPlanner

    if run.kind == GREEDY:
        return GreedyPolicy()
    if run.kind == TOUR:
        return TourPlanner()
    return OraclePlanner(use_belief=run.knowledge is not None)


def _ratios_to_bound(eps: pd.DataFrame, column: str = "lower_bound_s") -> np.ndarray:
    """Flight time / the bound ``column`` of each successful episode with a finite bound."""
    ok = eps[eps.success & np.isfinite(eps[column])]
    return (ok.flight_time_s / ok[column]).to_numpy(dtype=float)


def _mean_over_seeds(eps: pd.DataFrame, column: str) -> float:
    """Mean over training seeds of each seed's mean flight time / bound (NaN without a success)."""
    means = [r.mean() for _, g in eps.groupby("training_seed") if len(r := _ratios_to_bound(g, column))]
    return float(np.mean(means)) if means else float("nan")


def _fly(job: EvalJob, layout, lays, bounds, params, progress):
    """Roll a job out; returns its episodes and trajectories (recorded for training seed 0 only)."""
    from ckmtool.env.core import make_config

    config = make_config(**job.env_kwargs)
    if job.run.is_reference:
        model, transform = reference_policy(job.run), None
    else:
        folder = layout.policy(job.run, job.training_seed)
        from ckmtool.env.frames import framed

        model, transform, info = load_policy(folder, config.observation_space().shape[0])
        model = framed(model, info, config)
    label = job.name + (f" (training seed {job.training_seed})" if job.training_seed else "")
    with one_bar(progress, f"evaluating {label}", len(lays)) as update:
        eps, traj = rollout(
            model,
            config,
            lays,
            batch=params.batch,
            obs_transform=transform,
            record={lay.seed for lay in lays} if job.training_seed == 0 else set(),
            on_progress=update,
        )
    eps["lower_bound_s"] = eps.layout_seed.map({s: b[0] for s, b in bounds.items()}).astype(float)
    eps["tour_bound_s"] = eps.layout_seed.map({s: b[1] for s, b in bounds.items()}).astype(float)
    eps.insert(0, "truth", job.env_kwargs["truth"])
    eps.insert(0, "world", job.world)
    eps.insert(0, "cep_m", job.cep_m)
    eps.insert(0, "knowledge", job.knowledge)
    eps.insert(0, "training_seed", job.training_seed)
    eps.insert(0, "policy", job.name)
    return eps, traj.assign(policy=job.name)


def _summary_row(job: EvalJob, eps: pd.DataFrame, t_max_s: float) -> dict:
    """A job's summary row over its training seeds (:func:`ckmtool.evaluation.seed_summary`); the
    flight time over each bound is the mean over seeds of each seed's mean ratio, its median and
    90th percentile over every successful episode of every seed (the certified gap of a reference:
    its flight time is an upper bound of the optimum, the tour bound a lower one)."""
    tour = _ratios_to_bound(eps, "tour_bound_s")
    return {
        "policy": job.name,
        "knowledge": job.knowledge,
        "cep_m": job.cep_m,
        **seed_summary(eps, t_max_s, n_users=job.env_kwargs["n_users"]),
        "flight_time_over_bound": _mean_over_seeds(eps, "lower_bound_s"),
        "flight_time_over_tour_bound": _mean_over_seeds(eps, "tour_bound_s"),
        "flight_time_over_tour_bound_median": float(np.median(tour)) if len(tour) else float("nan"),
        "flight_time_over_tour_bound_p90": float(np.percentile(tour, 90)) if len(tour) else float("nan"),
        "teacher": job.teacher,
    }


def _users_table(jobs, layouts, n_users: int) -> pd.DataFrame:
    """True user positions of every job's layouts."""
    return pd.concat(
        [
            pd.DataFrame(
                {
                    "policy": job.name,
                    "layout_seed": np.repeat([lay.seed for lay in layouts[job.world]], n_users),
                    **{
                        f"gu_{axis}_m": np.concatenate([lay.true_m[:, k] for lay in layouts[job.world]])
                        for k, axis in enumerate("xyz")
                    },
                }
            )
            for job in jobs
            if job.training_seed == 0  # the replicates fly the same layouts
        ],
        ignore_index=True,
    )


def report_markdown(
    layout: ArtifactLayout,
    summary: pd.DataFrame,
    paired: pd.DataFrame,
    *,
    params_profile,
    truth="world",
    policy_seeds=(),
) -> str:
    """The text of ``summary.md``: the policy table and the paper's claims, from the tables only
    (no path or date in it: the same run gives the same bytes wherever the artifacts are)."""
    from ckmtool.report import summary_markdown

    sweep = read_table(layout.cep_sweep, schema="cep_sweep")[0] if layout.cep_sweep.exists() else None
    seeds = read_table(layout.ckm_seeds, schema="ckm_seeds")[0] if layout.ckm_seeds.exists() else None
    convergence = None
    for run in CONVERGENCE_RUNS:
        if (layout.policy(run) / POLICY_EPISODES).exists():  # every training seed's log of the run
            logs = [(s, layout.policy(run, s) / POLICY_EPISODES) for s in (0, *policy_seeds)]
            convergence = pd.concat(
                [
                    read_table(p, schema="policy_episodes")[0].assign(training_seed=s)
                    for s, p in logs
                    if p.exists()
                ],
                ignore_index=True,
            )
            break
    text = summary_markdown(
        summary,
        paired,
        sweep,
        convergence,
        profile=params_profile or "paper",
        provenance=f"from the tables in {layout.evaluation}/",
        truth=truth,
        seeds=seeds,
    )
    return text


def _metrics(summary_rows) -> dict:
    return {
        r["policy"]: {
            k: (round(v, 4) if isinstance(v, float) and np.isfinite(v) else v)
            for k, v in r.items()
            if k != "policy"
        }
        for r in summary_rows
    }


# ------------------------------------------------------------------------------------------ the step
def run(
    base: BaseParams,
    params: EvaluateParams,
    layout: ArtifactLayout | Path,
    *,
    policy_params,
    profile: str | None = None,
    progress: Progress | None = None,
) -> dict[str, Path]:
    """Evaluate every job of :func:`plan`; returns the written paths by name.

    ``policy_params`` (:class:`ckmtool.policy.TrainPolicyParams`) gives the CKM folders and the
    references' convention and home radius.
    """
    layout = dataclasses.replace(ArtifactLayout.of(layout), evaluation=params.folder)
    layout.output(layout.eval_dir, key="evaluate.folder")  # before any work
    ensure_writable(layout.root)
    scene = mission_scene(base, layout)
    t_max_s = base.kinematics.t_max_slots * base.kinematics.slot_s
    jobs = plan(base, params, layout, policy_params=policy_params, scene=scene)
    slots = len(jobs) * params.n_episodes * base.kinematics.t_max_slots
    what = (
        f"evaluate: {len(jobs)} run(s) x {params.n_episodes:,} episodes (evaluate.n_episodes) x T_max slots"
    )
    check_memory(slots * TRAJECTORY_BYTES_PER_SLOT, what)
    layouts, scenes = _world_layouts(base, params, scene, jobs)
    bounds = _lower_bounds(jobs, layouts, scenes, progress, params.bound_layouts)
    frames, trajectories = [], []
    for job in jobs:
        eps, traj = _fly(job, layout, layouts[job.world], bounds[job.world], params, progress)
        frames.append(eps)
        trajectories.append(traj)
    episodes = pd.concat(frames, ignore_index=True)
    summary = [
        _summary_row(job, episodes[episodes.policy == job.name], t_max_s)
        for job in jobs
        if job.training_seed == 0
    ]
    # pairs only within one world: the layouts of the damaged city are other users
    paired = pd.concat(
        [paired_differences(g, t_max_s) for _, g in episodes.groupby("world", sort=False)], ignore_index=True
    )
    tables = {
        "episodes": episodes,
        "trajectories": pd.concat(trajectories, ignore_index=True),
        "summary": pd.DataFrame(summary),
        "users": _users_table(jobs, layouts, base.scenario.n_users),
        "paired": paired,
    }
    all_params = {"base": to_dict(base), "evaluate": to_dict(params)}
    meta = provenance(stage=STAGE, schema="eval_episodes", params=all_params, seed=params.layout_seed)
    meta["run_id"] = run_id(meta, tables.values())
    text = report_markdown(
        layout,
        tables["summary"],
        paired,
        params_profile=profile,
        truth=params.truth,
        policy_seeds=params.policy_seeds,
    )
    written = {name: layout.eval_table(name) for name in tables}
    written |= {"report": layout.eval_report, "metrics": layout.eval_metrics}
    target = layout.eval_dir
    with atomic_folder(target, owned=lambda name: name in {p.name for p in written.values()}) as tmp:
        for name, df in tables.items():
            write_table(df, staged(written[name], tmp, target), schema=f"eval_{name}", meta=meta)
        atomic_write_bytes(staged(layout.eval_report, tmp, target), lambda path: path.write_text(text))
        write_json(_metrics(summary), staged(layout.eval_metrics, tmp, target))
    return written
