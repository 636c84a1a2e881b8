"""Step ``figures``: every figure from the Parquet artifacts that exist (PNG + SVG).

Inputs: ``ckm_eval/cep_sweep.parquet`` and ``predictions.parquet``, ``policy/*/episodes.parquet`` (a
run and its training-seed replicates ``<run>-seed<s>`` in one Fig. 9: PPO's training roll-outs, with
sampled actions, beside the run's deterministic result from ``eval/summary.parquet`` when evaluated),
``eval/{episodes,trajectories,summary,users}.parquet`` and the scenes ``data/scene.parquet`` /
``scene_damaged.parquet`` (each figure when its inputs exist). Writes ``figures/*.png|svg`` as one
set (the folder is filled aside and swapped in; other files there are kept). Nothing is recomputed:
a figure is a view of a table. T_max and the home point are read from the parameters recorded in
the evaluation tables. Tables of one stage that come from different runs (``run_id``) are refused
before anything is drawn.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

from ckmtool.artifacts import atomic_folder, check_one_run, read_meta, read_table
from ckmtool.knowledge import CKM, LOS, OS, PEC
from ckmtool.layout import EVAL_TABLES, POLICY_INFO, ArtifactLayout
from ckmtool.pipeline.support import ensure_writable
from ckmtool.runs import RunName
from ckmtool.scene import read_scene

FIG6_POLICIES = tuple(str(RunName.policy(CKM.name, c)) for c in (0, 1, 5, 10))
"""Fig. 6: CKM-PPO under CEP = 0, 1, 5, 10 m."""
FIG77_POLICIES = tuple(str(RunName.policy(k.name, 5)) for k in (PEC, CKM, LOS))
"""Fig. "77": PEC-, CKM- and LoS-PPO under CEP = 5 m."""
FIG10_POLICIES = tuple(str(RunName.policy(k.name, 5)) for k in (OS, PEC))
"""Fig. 10: power and payload of OS- and PEC-PPO under CEP = 5 m."""
FIG10_REFERENCE = str(RunName.policy(PEC.name, 5))
"""The policy whose median layout Fig. 10 draws (when evaluated)."""
FIG7_CEPS_M = (5.0, 10.0)
"""CEPs of the prediction scatter (Fig. 7). [m]"""


def mission_settings(meta: dict) -> dict:
    """``t_max_s``, ``home_m`` and the truth label of the missions, from a table's recorded parameters."""
    from ckmtool.config import TRUTH_LABELS, BaseParams, build

    params = meta.get("params") or {}
    base = build(BaseParams, params.get("base"), "base")
    truth = (params.get("evaluate") or {}).get("truth", "world")
    return {
        "t_max_s": base.kinematics.t_max_slots * base.kinematics.slot_s,
        "home_m": (0.0, 0.0, float(base.scenario.altitude_m[0])),
        "truth": TRUTH_LABELS.get(truth, f"truth: {truth}"),
    }


def run(layout: ArtifactLayout | Path, *, evaluation: str | None = None) -> list[Path]:
    """Draw every figure whose inputs exist; returns the written files.

    ``evaluation`` names the evaluation folder drawn (``evaluate.folder``; default ``eval``); the
    figures of another one go to ``figures-<evaluation>/``.

    Uses the current matplotlib backend (the ``figures`` stage selects Agg, files only).
    """
    layout = ArtifactLayout.of(layout)
    if evaluation is not None:
        layout = dataclasses.replace(layout, evaluation=evaluation)
    check_input_sets(layout)
    layout.output(layout.figures_dir, key="figures output folder")
    ensure_writable(layout.root)
    target = layout.figures_dir
    with atomic_folder(target, owned=lambda name: name.endswith((".png", ".svg"))) as tmp:
        written = _draw(layout, tmp)
    return [target / p.relative_to(tmp) for p in written]


def check_input_sets(layout: ArtifactLayout) -> None:
    """Refuse input tables of one stage that come from different runs (their ``run_id``)."""
    sets = {
        "gen-data": [layout.scene(False), layout.scene(True)],
        "eval-ckm": [layout.cep_sweep, layout.ckm_predictions, layout.ckm_seeds],
        "evaluate": [layout.eval_table(name) for name in EVAL_TABLES],
    }
    for stage, paths in sets.items():
        check_one_run({p: read_meta(p) for p in paths if p.exists()}, stage=stage)


def _draw(layout: ArtifactLayout, folder: Path) -> list[Path]:
    """Every figure whose inputs exist, into ``folder``."""
    import pandas as pd

    from ckmtool import plotting

    written: list[Path] = []
    if layout.cep_sweep.exists():
        sweep, _ = read_table(layout.cep_sweep, schema="cep_sweep")
        seeds = read_table(layout.ckm_seeds, schema="ckm_seeds")[0] if layout.ckm_seeds.exists() else None
        fig = plotting.cep_sweep_figure(sweep, "rmse_db", seeds=seeds)
        written += plotting.save_figure(fig, folder / "ckm_rmse_vs_cep")
        fig = plotting.cep_sweep_figure(sweep, "decision_accuracy")
        written += plotting.save_figure(fig, folder / "ckm_decision_accuracy_vs_cep")
    if layout.ckm_predictions.exists():
        samples, _ = read_table(layout.ckm_predictions, schema="ckm_predictions")
        fig = plotting.fig7_predictions(samples, FIG7_CEPS_M)
        written += plotting.save_figure(fig, folder / "fig7_ckm_predictions")
    summary = _eval_summary(layout)
    for run_name, logs in _training_logs(layout).items():
        episodes = pd.concat(
            [read_table(log, schema="policy_episodes")[0].assign(training_seed=s) for s, log in logs.items()],
            ignore_index=True,
        )
        info = json.loads((logs[min(logs)].parent / POLICY_INFO).read_text())
        profile = info.get("profile", "?")
        profile = "paper" if profile == "default" else profile  # policy.json's name of the top level
        seeds = f"; {len(logs)} training seeds" if len(logs) > 1 else ""
        log_std = (info.get("architecture") or {}).get("log_std_init")
        fig = plotting.fig9_convergence(
            episodes,
            title=f"PPO convergence, {run_name} ({profile} profile{seeds}; paper Fig. 9)",
            evaluated=evaluated_row(summary, run_name),
            warm_start=warm_start_note(info.get("imitation") or []),
            action_std=math.exp(log_std) if isinstance(log_std, int | float) else None,
        )
        written += plotting.save_figure(fig, folder / f"fig9_convergence_{run_name}")
    written += _mission_figures(layout, folder)
    if not written:
        raise FileNotFoundError(f"no artifacts to draw under {layout.root} (run the pipeline stages first)")
    return written


def _eval_summary(layout: ArtifactLayout):
    """``(summary, meta)`` of the evaluation drawn, or None when it has none."""
    import pyarrow as pa

    from ckmtool.artifacts import table_schema

    path = layout.eval_table("summary")
    if not path.exists():
        return None
    floats = [f.name for f in table_schema("eval_summary")[0] if pa.types.is_floating(f.type)]
    return read_table(path, schema="eval_summary", allow_nan=floats)


def evaluated_row(summary, run_name: str) -> dict | None:
    """The evaluation's result of ``run_name`` for Fig. 9 (its ``eval/summary.parquet`` row, with the
    evaluation's ``truth`` label), or None when the run was not evaluated."""
    if summary is None:
        return None
    table, meta = summary
    rows = table[table.policy == run_name]
    if len(rows) != 1:
        return None
    settings = mission_settings(meta)
    return {**rows.iloc[0].to_dict(), "truth": settings["truth"], "t_max_s": settings["t_max_s"]}


def warm_start_note(imitation: list[dict]) -> str | None:
    """One line on the warm start that preceded PPO (``policy.json``'s ``imitation`` report), or None.

    The success of the kept actor is that of its own deterministic flights on training layouts (the
    next round's flights, when the report has them).
    """
    if not imitation:
        return None
    fits = [r for r in imitation if r.get("epochs")]
    dagger = max(0, len(fits) - 1)
    text = f"episode 0 starts from a warm start: behaviour cloning of {imitation[0].get('flown_by', '?')}"
    text += f" + {dagger} DAgger round{'s' if dagger != 1 else ''} (policy.json)"
    kept = next((i for i, r in enumerate(imitation) if r.get("kept")), None)
    if kept is not None and kept + 1 < len(imitation) and imitation[kept + 1].get("flown_by") == "actor":
        flights = imitation[kept + 1]
        text += (
            f"; the kept actor's own deterministic flights: success {float(flights['success']):.0%}"
            f" of {int(flights['missions'])} training layouts"
        )
    return text


def _training_logs(layout: ArtifactLayout) -> dict[str, dict[int, Path]]:
    """``{run: {training seed: episodes.parquet}}`` of every trained run with a seed-0 folder: the run
    and its replicates ``<run>-seed<s>`` (one Fig. 9 each, with a band over the seeds)."""
    out: dict[str, dict[int, Path]] = {}
    for log in layout.policy_logs():
        run, seed = ArtifactLayout.split_seed_name(log.parent.name)
        out.setdefault(run, {})[seed] = log
    return {run: dict(sorted(logs.items())) for run, logs in out.items() if 0 in logs}


def _mission_figures(layout: ArtifactLayout, folder: Path) -> list[Path]:
    """Figs. 6, "77", 8, 10 and flight time vs CEP from ``eval/`` (each when its inputs exist).

    A trajectory figure is drawn with those of its policies that were evaluated (the title names the
    missing ones) and skipped when none were. ``eval/users.parquet`` (the ``eval_users``
    table), when present, adds the true GU positions.
    """
    from ckmtool import plotting
    from ckmtool import plotting_mission as pm

    written: list[Path] = []
    loaded = _eval_summary(layout)
    if loaded is not None:
        summary, meta = loaded
        settings = mission_settings(meta)
        fig = pm.flight_time_vs_cep_figure(summary, t_max_s=settings["t_max_s"], subtitle=settings["truth"])
        written += plotting.save_figure(fig, folder / "flight_time_vs_cep")
    traj_path, episodes_path = layout.eval_table("trajectories"), layout.eval_table("episodes")
    if not (traj_path.exists() and episodes_path.exists()):
        return written
    traj, _ = read_table(traj_path, schema="eval_trajectories")
    episodes, meta = read_table(episodes_path, schema="eval_episodes")
    settings = mission_settings(meta)
    home_m = settings["home_m"]
    present = set(traj.policy) & set(episodes.policy)
    users_path = layout.eval_table("users")
    users = read_table(users_path, schema="eval_users")[0] if users_path.exists() else None

    def scene_at(damaged: bool):
        path = layout.scene(damaged)
        return read_scene(path) if path.exists() else None

    def title(base: str, wanted=()) -> str:
        missing = [p for p in wanted if p not in present]
        return (
            base + f" ({settings['truth']})" + (f"; not evaluated: {', '.join(missing)}" if missing else "")
        )

    def trajectories(policies, scene, pick, text):
        fig = pm.trajectories_figure(
            traj, scene, policies, pick=pick, episodes=episodes, users=users, title=text, home_m=home_m
        )
        return fig

    scene = scene_at(False)
    fig6 = [p for p in FIG6_POLICIES if p in present]
    if fig6:
        text = title("Trajectories of CKM-PPO under CEP = 0, 1, 5, 10 m (paper Fig. 6)", FIG6_POLICIES)
        for pick in pm.PICKS:
            fig = trajectories(fig6, scene, pick, text)
            written += plotting.save_figure(fig, folder / f"fig6_ckm_trajectories_{pick}")
    fig77 = [p for p in FIG77_POLICIES if p in present]
    if fig77:
        text = title(
            'Trajectories of PEC-, CKM- and LoS-PPO under CEP = 5 m (paper Fig. "77")', FIG77_POLICIES
        )
        written += plotting.save_figure(
            trajectories(fig77, scene, "shortest", text), folder / "fig77_pec_ckm_los"
        )
    fig8 = pm.damaged_policies(present)
    if fig8:
        text = title("Trajectories of PEC- and OS-PPO, tall buildings partly damaged (paper Fig. 8)")
        fig = trajectories(fig8, scene_at(True), "shortest", text)
        written += plotting.save_figure(fig, folder / "fig8_damaged_pec_os")
    fig10 = [p for p in FIG10_POLICIES if p in present]
    if fig10:
        common = set.intersection(*(set(traj.loc[traj.policy == p, "layout_seed"]) for p in fig10))
        if common:
            ref = FIG10_REFERENCE if FIG10_REFERENCE in fig10 else fig10[0]
            seed = int(pm.pick_episode(episodes, ref, "median", layouts=sorted(common)).layout_seed)
            fig = pm.power_payload_figure(
                traj,
                fig10,
                seed,
                title=title(
                    f"Transmit power and GU payload over time, {ref}'s median layout (paper Fig. 10)",
                    FIG10_POLICIES,
                ),
            )
            written += plotting.save_figure(fig, folder / "fig10_power_payload")
    return written
