"""The ``ckmtool`` command line: one sub-command per pipeline stage.

Every stage reads ``params.yaml`` (``--params`` for another file, ``--profile small`` for the small
profile), lets single keys be overridden by flags, and writes Parquet artifacts under ``--out``
(default ``artifacts/``).
"""

from __future__ import annotations

from typing import Annotated

import typer

from ckmtool import __version__
from stages import (
    eval_ckm,
    evaluate,
    export_sb3,
    figures,
    gen_data,
    import_scene,
    sweep,
    train_ckm,
    train_policy,
    validate_world,
)
from stages.common import StageCommand

app = typer.Typer(
    name="ckmtool",
    help=(
        "Channel Knowledge Map experiments for UAV communication missions under GPS positioning error. "
        "Stages: gen-data -> train-ckm -> eval-ckm -> train-policy -> evaluate -> figures. "
        "Tools: import-scene (a real city from GeoJSON or Sionna RT as a scene file), export-sb3 (a trained policy as SB3 files), sweep (a grid of trials over seeds and "
        "parameters, locally or on Ray). Units: metres, seconds, dB/dBm."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # option help shows units in brackets, e.g. [m]; no markup parsing
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"ckmtool {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    """ckmtool command line."""


# Every stage module is imported here (typer needs the signatures), so each imports only light modules
# at the top and the heavy ones (torch, pandas, scikit-learn, ...) inside its command: `ckmtool --help`,
# `--version` and every `<stage> --help` stay well under a second (benchmarks/cli_startup.py).
for _name, _module in (
    ("gen-data", gen_data),
    ("train-ckm", train_ckm),
    ("eval-ckm", eval_ckm),
    ("train-policy", train_policy),
    ("evaluate", evaluate),
    ("figures", figures),
    ("export-sb3", export_sb3),
    ("sweep", sweep),
    ("validate-world", validate_world),
    ("import-scene", import_scene),
):
    app.command(_name, cls=StageCommand)(_module.command)  # --help: effective defaults, choices

if __name__ == "__main__":
    app()
