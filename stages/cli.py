"""The ``ckmtool`` command line: one sub-command per pipeline stage.

Every stage reads ``params.yaml`` (``--params`` for another file, ``--profile small`` for the small
profile), lets single keys be overridden by flags, and writes Parquet artifacts under ``--out``
(default ``artifacts/``).
"""

from __future__ import annotations

from typing import Annotated

import typer

from ckmtool import __version__
from stages import eval_ckm, evaluate, export_sb3, figures, gen_data, train_ckm, train_policy

app = typer.Typer(
    name="ckmtool",
    help=(
        "Channel Knowledge Map experiments for UAV communication missions under GPS positioning error. "
        "Stages: gen-data -> train-ckm -> eval-ckm -> train-policy -> evaluate -> figures. "
        "Tools: export-sb3 (a trained policy as SB3 files). Units: metres, seconds, dB/dBm."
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


app.command("gen-data")(gen_data.command)
app.command("train-ckm")(train_ckm.command)
app.command("eval-ckm")(eval_ckm.command)
app.command("train-policy")(train_policy.command)
app.command("evaluate")(evaluate.command)
app.command("figures")(figures.command)
app.command("export-sb3")(export_sb3.command)

if __name__ == "__main__":
    app()
