"""Stage ``validate-world``: compare the embedded world model with Sionna RT on random cities.

Inputs: ``params.yaml`` sections ``base`` and ``validate_world``; needs the optional extra
``ckmtool[sionna]`` (``make sionna``). Outputs (under ``<out>/validate_world/``): ``pairs.parquet``,
``summary.md`` (the README table), ``comparison.png`` and the Sionna trace cache ``cache/``.
Logic: :mod:`ckmtool.pipeline.validate_world`.
"""

from __future__ import annotations

from pathlib import Path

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

SECTIONS = ("base", "validate_world")
ValidateSetOpt = SetOpt(*SECTIONS)


@stage("validate_world", sections=SECTIONS)
def command(
    params: ParamsOpt = Path("params.yaml"),
    profile: ProfileOpt = None,
    out: OutOpt = Path("artifacts"),
    sets: ValidateSetOpt = None,
    help_keys: HelpKeysOpt = False,
    *,
    overrides: dict,
) -> None:
    """Compare the embedded world (base.channel, and with the validate_world.options_*) with Sionna RT."""
    from ckmtool.pipeline import validate_world

    base, section = load_params(params, "validate_world", profile=profile, overrides=overrides, sets=sets)
    echo_written(validate_world.run(base, section, out, progress=progress_bars))
