"""Stage ``eval-ckm``: CEP sweep of the CKMs and the KNN / ANN / LoS-probability baselines.

Inputs: ``<out>/data/pathloss.parquet`` + ``scene.parquet``, the CKM folders named in
``eval_ckm.robust_ckm`` / ``plain_ckm`` and their training-seed replicates ``<map>-seed<s>``
(``eval_ckm.replicate_seeds``).
Outputs (``<out>/ckm_eval/``): ``cep_sweep.parquet`` (tidy: method, cep_m, convention, metrics, n,
reference: the ``ref-*`` floors that query the world model),
``predictions.parquet`` (per-sample predictions for Fig. 7), ``seeds.parquet`` (RMSE over the
training seeds with intervals, and the paired robust - plain difference) and ``metrics.json`` (for
``dvc metrics``).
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
    SeedOpt,
    SetOpt,
    echo_written,
    flag_overrides,
    load_params,
    progress_bars,
    set_threads,
    split_list,
    stage,
)

SECTIONS = ("base", "eval_ckm")
EvalCkmSetOpt = SetOpt(*SECTIONS)
FLAGS = {
    "seed": "base.seed",
    "ceps": "eval_ckm.ceps_m",
    "convention": "eval_ckm.convention",
    "methods": "eval_ckm.methods",
    "references": "eval_ckm.references",
}
"""Each flag's params.yaml key (shown with its effective default in --help)."""


@stage(FLAGS, sections=SECTIONS)
def command(
    params: ParamsOpt = Path("params.yaml"),
    profile: ProfileOpt = None,
    out: OutOpt = Path("artifacts"),
    seed: SeedOpt = None,
    ceps: Annotated[
        str | None, typer.Option("--ceps", help="Comma-separated CEP values of the sweep, e.g. '0,5,10'. [m]")
    ] = None,
    convention: Annotated[
        str | None, typer.Option(help="CEP convention (README, Positioning error).")
    ] = None,
    methods: Annotated[
        str | None,
        typer.Option(help="Comma-separated methods, e.g. 'robust,plain,knn'."),
    ] = None,
    references: Annotated[
        str | None,
        typer.Option(
            help="Comma-separated world-model reference rows: ref-geometry, ref-kriging, "
            "ref-kriging-posterior ('' for none)."
        ),
    ] = None,
    data: Annotated[
        Path | None,
        typer.Option(help="pathloss table (default <out>/data/pathloss.parquet).", dir_okay=False),
    ] = None,
    threads: Annotated[int, typer.Option(help="torch CPU threads. [count]")] = 1,
    sets: EvalCkmSetOpt = None,
    help_keys: HelpKeysOpt = False,
) -> None:
    """Score every gain predictor against the truth for a sweep of positioning errors (CEP)."""
    set_threads(threads)
    from ckmtool.artifacts import read_table
    from ckmtool.pipeline import eval_ckm

    ceps, methods, references = split_list(ceps, float), split_list(methods), split_list(references)
    overrides = flag_overrides(FLAGS, locals())
    base, section = load_params(params, "eval_ckm", profile=profile, overrides=overrides, sets=sets)
    written = eval_ckm.run(base, section, out, data_path=data, progress=progress_bars)
    echo_written(written)
    sweep, _ = read_table(written["cep_sweep"], schema="cep_sweep")
    typer.echo("RMSE [dB] of the predicted gain vs CEP:")
    typer.echo(eval_ckm.format_table(sweep))
