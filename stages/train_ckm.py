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

from stages.common import (
    HelpKeysOpt,
    OutOpt,
    ParamsOpt,
    ProfileOpt,
    SetOpt,
    load_params,
    progress_bars,
    set_threads,
    stage,
)

SECTIONS = ("base", "train_ckm")
TrainCkmSetOpt = SetOpt(*SECTIONS)
FileOpt = dict(dir_okay=False)


@stage("train_ckm", sections=SECTIONS)
def command(
    params: ParamsOpt = Path("params.yaml"),
    profile: ProfileOpt = None,
    out: OutOpt = Path("artifacts"),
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
    help_keys: HelpKeysOpt = False,
    *,
    overrides: dict,
) -> None:
    """Train a channel knowledge map on the simulated data (--arch: field grids + MLP, or the paper's MLP)."""
    set_threads(threads)
    from ckmtool.layout import CKM_METRICS
    from ckmtool.pipeline import train_ckm

    base, section = load_params(params, "train_ckm", profile=profile, overrides=overrides, sets=sets)
    folder = train_ckm.run(
        base,
        section,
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
