"""Stage ``validate-world``: compare the embedded world model with Sionna RT on random cities.

Inputs: ``params.yaml`` sections ``base`` and ``validate_world``; needs the optional extra
``ckmtool[sionna]`` (``make sionna``). Outputs (under ``<out>/validate_world/``): ``pairs.parquet``,
``summary.md`` (the README table), ``comparison.png`` and the Sionna trace cache ``cache/``.
Logic: :mod:`ckmtool.pipeline.validate_world`.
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

SECTIONS = ("base", "validate_world")
ValidateSetOpt = SetOpt(*SECTIONS)
FLAGS = {
    "seed": "base.seed",
    "n_cities": "validate_world.n_cities",
    "n_pairs": "validate_world.n_pairs",
    "nlos_fraction": "validate_world.nlos_fraction",
}
"""Each flag's params.yaml key (shown with its effective default in --help)."""


@stage(FLAGS, sections=SECTIONS)
def command(
    params: ParamsOpt = Path("params.yaml"),
    profile: ProfileOpt = None,
    out: OutOpt = Path("artifacts"),
    seed: SeedOpt = None,
    n_cities: Annotated[int | None, typer.Option(help="Random cities. [count]")] = None,
    n_pairs: Annotated[int | None, typer.Option(help="(UAV, user) pairs per city. [count]")] = None,
    nlos_fraction: Annotated[float | None, typer.Option(help="Share of NLoS pairs. [0-1]")] = None,
    sets: ValidateSetOpt = None,
    help_keys: HelpKeysOpt = False,
) -> None:
    """Compare the embedded world (base.channel, and with the validate_world.options_*) with Sionna RT."""
    from ckmtool.pipeline import validate_world

    overrides = flag_overrides(FLAGS, locals())
    base, section = load_params(params, "validate_world", profile=profile, overrides=overrides, sets=sets)
    echo_written(validate_world.run(base, section, out, progress=progress_bars))
