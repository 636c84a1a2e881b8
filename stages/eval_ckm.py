"""Stage ``eval-ckm``: CEP sweep of the CKMs and the KNN / ANN / LoS-probability baselines.

Inputs: ``<out>/data/pathloss.parquet`` + ``scene.parquet``, the CKM folders named in
``eval_ckm.robust_ckm`` / ``plain_ckm`` and their training-seed replicates ``<map>-seed<s>``
(``eval_ckm.replicate_seeds``).
Outputs (``<out>/ckm_eval/``): ``cep_sweep.parquet`` (tidy: method, cep_m, convention, metrics, n,
reference: the ``ref-*`` floors that query the world model),
``predictions.parquet`` (per-sample predictions for Fig. 7), ``seeds.parquet`` (RMSE over the
training seeds with intervals, and the paired robust - plain difference) and ``metrics.json`` (for
``dvc metrics``); with ``eval_ckm.sionna_positions`` also ``cep_sweep_sionna.parquet`` (the same
methods on test links that Sionna RT labels too, against both labels).
Logic: :mod:`ckmtool.pipeline.eval_ckm`.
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

SECTIONS = ("base", "eval_ckm")
EvalCkmSetOpt = SetOpt(*SECTIONS)


@stage("eval_ckm", sections=SECTIONS)
def command(
    params: ParamsOpt = Path("params.yaml"),
    profile: ProfileOpt = None,
    out: OutOpt = Path("artifacts"),
    data: Annotated[
        Path | None,
        typer.Option(help="pathloss table (default <out>/data/pathloss.parquet).", dir_okay=False),
    ] = None,
    threads: Annotated[int, typer.Option(help="torch CPU threads. [count]")] = 1,
    sets: EvalCkmSetOpt = None,
    help_keys: HelpKeysOpt = False,
    *,
    overrides: dict,
) -> None:
    """Score every gain predictor against the truth for a sweep of positioning errors (CEP)."""
    set_threads(threads)
    from ckmtool.artifacts import read_table
    from ckmtool.pipeline import eval_ckm

    base, section = load_params(params, "eval_ckm", profile=profile, overrides=overrides, sets=sets)
    written = eval_ckm.run(base, section, out, data_path=data, progress=progress_bars)
    echo_written(written)
    sweep, _ = read_table(written["cep_sweep"], schema="cep_sweep")
    typer.echo("RMSE [dB] of the predicted gain vs CEP:")
    typer.echo(eval_ckm.format_table(sweep))
    if "cep_sweep_sionna" in written:
        judged, _ = read_table(written["cep_sweep_sionna"], schema="cep_sweep_sionna")
        for labels in ("embedded", "sionna"):
            typer.echo(f"RMSE [dB] on the links Sionna RT labels too, against the {labels} labels:")
            typer.echo(eval_ckm.format_table(judged[judged.labels == labels].drop(columns="labels")))
