"""Stage ``evaluate``: every trained policy on the same seeded layouts (paired comparison).

Inputs: ``<out>/policy/<run>/`` for each run in ``evaluate.policies`` and the CKMs they fly with.
With ``evaluate.policy_seeds`` also the replicates ``<run>-seed<s>`` (training seeds), same layouts.
Outputs (``<out>/eval/``, or ``evaluate.folder``): ``episodes.parquet`` (one row per episode), ``trajectories.parquet`` (per
slot), ``summary.parquet`` (mean and 95 % CIs per policy, over layouts and seeds) and ``metrics.json``.
Logic: :mod:`ckmtool.pipeline.evaluate`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages.common import (
    HelpKeysOpt,
    OutOpt,
    ParamsOpt,
    ProfileOpt,
    SeedOpt,
    SetOpt,
    TruthOpt,
    echo_written,
    flag_overrides,
    load_params,
    progress_bars,
    set_threads,
    split_list,
    stage,
)

SECTIONS = ("base", "evaluate", "train_policy")
EvaluateSetOpt = SetOpt(*SECTIONS)
_SAME_NAME = ("truth", "folder", "policies", "n_episodes", "dynamic", "dynamic_pec", "dynamic_os")
FLAGS = {"seed": "base.seed", **{k: f"evaluate.{k}" for k in (*_SAME_NAME, "policy_seeds")}}
"""Each flag's params.yaml key (shown with its effective default in --help)."""
SUMMARY_COLUMNS = ["policy", "n", "success_rate", "flight_time_success_s", "flight_time_capped_s", "energy_j"]
"""Columns of the summary printed after the run."""


@stage(FLAGS, sections=SECTIONS)
def command(
    params: ParamsOpt = Path("params.yaml"),
    profile: ProfileOpt = None,
    out: OutOpt = Path("artifacts"),
    seed: SeedOpt = None,
    policies: Annotated[
        str | None, typer.Option(help="Comma-separated policy runs, e.g. 'pec-cep5,os-cep5'.")
    ] = None,
    policy_seeds: Annotated[
        str | None,
        typer.Option(
            help="Comma-separated training seeds s > 0 flown beside each run (policy/<run>-seed<s>); '' none."
        ),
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
    truth: TruthOpt = None,
    folder: Annotated[
        str | None, typer.Option(help="Output folder under --out (default eval), e.g. eval-truth-ckm.")
    ] = None,
    threads: Annotated[int, typer.Option(help="torch CPU threads. [count]")] = 1,
    sets: EvaluateSetOpt = None,
    help_keys: HelpKeysOpt = False,
) -> None:
    """Evaluate trained policies on the same seeded layouts (mean and 95 % CI)."""
    set_threads(threads)
    import pandas as pd

    from ckmtool.pipeline import evaluate

    policies = split_list(policies) or None
    policy_seeds = split_list(policy_seeds, int)
    overrides = flag_overrides(FLAGS, locals())
    common = dict(profile=profile, sets=sets, set_sections=SECTIONS)
    base, stage = load_params(params, "evaluate", overrides=overrides, **common)
    _, policy_params = load_params(params, "train_policy", overrides={}, **common)
    written = evaluate.run(
        base, stage, out, policy_params=policy_params, profile=profile, progress=progress_bars
    )
    echo_written(written)
    typer.echo(pd.read_parquet(written["summary"])[SUMMARY_COLUMNS].to_string(index=False))
