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
    SetOpt,
    echo_written,
    load_params,
    progress_bars,
    set_threads,
    stage,
)

SECTIONS = ("base", "evaluate", "train_policy")
EvaluateSetOpt = SetOpt(*SECTIONS)
SUMMARY_COLUMNS = ["policy", "n", "success_rate", "flight_time_success_s", "flight_time_capped_s", "energy_j"]
"""Columns of the summary printed after the run."""


@stage("evaluate", sections=SECTIONS)
def command(
    params: ParamsOpt = Path("params.yaml"),
    profile: ProfileOpt = None,
    out: OutOpt = Path("artifacts"),
    threads: Annotated[int, typer.Option(help="torch CPU threads. [count]")] = 1,
    sets: EvaluateSetOpt = None,
    help_keys: HelpKeysOpt = False,
    *,
    overrides: dict,
) -> None:
    """Evaluate trained policies on the same seeded layouts (mean and 95 % CI)."""
    set_threads(threads)
    import pandas as pd

    from ckmtool.pipeline import evaluate

    common = dict(profile=profile, sets=sets, set_sections=SECTIONS)
    base, stage = load_params(params, "evaluate", overrides=overrides, **common)
    _, policy_params = load_params(params, "train_policy", overrides={}, **common)
    written = evaluate.run(
        base, stage, out, policy_params=policy_params, profile=profile, progress=progress_bars
    )
    echo_written(written)
    typer.echo(pd.read_parquet(written["summary"])[SUMMARY_COLUMNS].to_string(index=False))
