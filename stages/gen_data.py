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
    SetOpt,
    echo_written,
    load_params,
    progress_bars,
    stage,
)

SECTIONS = ("base", "gen_data")
GenDataSetOpt = SetOpt(*SECTIONS)


@stage("gen_data", sections=SECTIONS, keyed={"scene": "base.scenario.scene_file"})
def command(
    params: ParamsOpt = Path("params.yaml"),
    profile: ProfileOpt = None,
    out: OutOpt = Path("artifacts"),
    scene: Annotated[
        Path | None,
        typer.Option(help="Scene file (YAML or scene.parquet) instead of a random city.", dir_okay=False),
    ] = None,
    sets: GenDataSetOpt = None,
    help_keys: HelpKeysOpt = False,
    *,
    overrides: dict,
) -> None:
    """Simulate the UAV-to-user channel along random flights (world model) and write Parquet tables."""
    from ckmtool.pipeline import gen_data

    base, section = load_params(params, "gen_data", profile=profile, overrides=overrides, sets=sets)
    echo_written(gen_data.run(base, section, out, progress=progress_bars))
