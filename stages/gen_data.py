"""Stage ``gen-data``: simulate the measurement campaign in the world channel model.

Inputs: ``params.yaml`` sections ``base`` and ``gen_data``; optionally a scene file.
Outputs (under ``<out>/data/``): ``scene.parquet``, ``pathloss.parquet`` and, with ``--damaged``,
``scene_damaged.parquet`` and ``pathloss_damaged.parquet``. Logic: :mod:`ckmtool.pipeline.gen_data`.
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
    stage,
)

SECTIONS = ("base", "gen_data")
GenDataSetOpt = SetOpt(*SECTIONS)
FLAGS = {
    "seed": "base.seed",
    "scene": "base.scenario.scene_file",
    "n_uav_positions": "gen_data.n_uav_positions",
    "trajectory_steps": "gen_data.trajectory_steps",
    "users_per_batch": "gen_data.users_per_batch",
    "damaged": "gen_data.damaged",
    "damaged_fraction": "gen_data.damaged_fraction",
    "backend": "gen_data.backend",
}
"""Each flag's params.yaml key (shown with its effective default in --help)."""


@stage(FLAGS, sections=SECTIONS)
def command(
    params: ParamsOpt = Path("params.yaml"),
    profile: ProfileOpt = None,
    out: OutOpt = Path("artifacts"),
    seed: SeedOpt = None,
    n_uav_positions: Annotated[
        int | None, typer.Option(help="UAV positions in total; rows = this x users per batch. [count]")
    ] = None,
    trajectory_steps: Annotated[
        int | None, typer.Option(help="UAV positions (1 s slots) per trajectory. [count]")
    ] = None,
    users_per_batch: Annotated[
        int | None, typer.Option(help="Ground users drawn anew per trajectory. [count]")
    ] = None,
    scene: Annotated[
        Path | None,
        typer.Option(help="Scene file (YAML or scene.parquet) instead of a random city.", dir_okay=False),
    ] = None,
    damaged: Annotated[
        bool | None,
        typer.Option("--damaged/--no-damaged", help="Also simulate the damaged city (paper Fig. 8)."),
    ] = None,
    damaged_fraction: Annotated[
        float | None, typer.Option(help="Share of the tallest buildings damaged. [0-1]")
    ] = None,
    backend: Annotated[
        str | None,
        typer.Option(
            help="Who labels the links: embedded (world model) or sionna (Sionna RT, `make sionna`)."
        ),
    ] = None,
    sets: GenDataSetOpt = None,
    help_keys: HelpKeysOpt = False,
) -> None:
    """Simulate the UAV-to-user channel along random flights (world model) and write Parquet tables."""
    from ckmtool.pipeline import gen_data

    overrides = flag_overrides(FLAGS, locals())
    base, section = load_params(params, "gen_data", profile=profile, overrides=overrides, sets=sets)
    echo_written(gen_data.run(base, section, out, progress=progress_bars))
