"""Stage ``train-ckm``: train a robust or plain CKM, or update one on data from a changed scene.

Inputs: ``<out>/data/pathloss.parquet`` and ``scene.parquet`` (or ``--data``/``--scene``); with
``--init-from``, a saved CKM.
Outputs (``<out>/ckm/<name>/``): ``model.pt`` + ``ckm.json`` (the CKM), ``log.parquet`` (one row
per epoch), ``metrics.json`` (test-user RMSE, clean and at the training CEP; for an update also the
error on the new scene before/after and on the old scene after). The whole folder is written to a
temporary sibling and renamed into place; checkpoints live in ``<out>/.checkpoints/`` until the run
finishes, so a killed run resumes where it stopped. Logic: :mod:`ckmtool.pipeline.train_ckm`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ckmtool.pipeline.layout import CKM_METRICS
from stages.common import (
    OutOpt,
    ParamsOpt,
    ProfileOpt,
    SeedOpt,
    SetOpt,
    load_params,
    progress_bars,
    report_errors,
    set_threads,
)

SECTIONS = ("base", "train_ckm")
TrainCkmSetOpt = SetOpt(*SECTIONS)
FileOpt = dict(dir_okay=False)


@report_errors
def command(
    params: ParamsOpt = Path("params.yaml"),
    profile: ProfileOpt = None,
    out: OutOpt = Path("artifacts"),
    seed: SeedOpt = None,
    kind: Annotated[
        str | None, typer.Option(help="'robust' (CEP noise on half of each batch, flag 1) or 'plain'.")
    ] = None,
    cep: Annotated[float | None, typer.Option("--cep", help="CEP of the training noise. [m]")] = None,
    convention: Annotated[
        str | None, typer.Option(help="CEP convention: paper, circular or spherical.")
    ] = None,
    epochs: Annotated[int | None, typer.Option(help="Maximum epochs. [count]")] = None,
    batch_size: Annotated[int | None, typer.Option(help="Rows per optimiser step. [count]")] = None,
    lr: Annotated[float | None, typer.Option(help="Learning rate of AdamW. [1]")] = None,
    data: Annotated[
        Path | None, typer.Option(help="pathloss table (default <out>/data/pathloss.parquet).", **FileOpt)
    ] = None,
    scene: Annotated[
        Path | None, typer.Option(help="Scene of --data (default: scene*.parquet beside it).", **FileOpt)
    ] = None,
    init_from: Annotated[
        Path | None, typer.Option(help="Saved CKM folder to continue training from (incremental update).")
    ] = None,
    reference_data: Annotated[
        Path | None,
        typer.Option(help="With --init-from: the old scene's table, scored after the update.", **FileOpt),
    ] = None,
    name: Annotated[
        str | None, typer.Option(help="Output folder name under <out>/ckm/ (default robust-cep<k> or plain).")
    ] = None,
    threads: Annotated[int, typer.Option(help="torch CPU threads. [count]")] = 1,
    sets: TrainCkmSetOpt = None,
) -> None:
    """Train the channel knowledge map (residual MLP) on the simulated data."""
    set_threads(threads)
    from ckmtool.pipeline import train_ckm

    overrides = {
        "base.seed": seed,
        "train_ckm.model.kind": kind,
        "train_ckm.model.cep_m": cep,
        "train_ckm.model.convention": convention,
        "train_ckm.model.epochs": epochs,
        "train_ckm.model.batch_size": batch_size,
        "train_ckm.model.lr": lr,
    }
    base, stage = load_params(params, "train_ckm", profile=profile, overrides=overrides, sets=sets)
    folder = train_ckm.run(
        base,
        stage,
        out,
        data_path=data,
        scene_path=scene,
        init_from=init_from,
        reference_data=reference_data,
        name=name,
        progress=progress_bars,
    )
    typer.echo(f"wrote CKM: {folder}")
    typer.echo((folder / CKM_METRICS).read_text().strip())
