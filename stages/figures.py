"""Stage ``figures``: every figure from the Parquet artifacts that exist (PNG + SVG).

Inputs: ``<out>/ckm_eval/cep_sweep.parquet``, ``<out>/ckm_eval/predictions.parquet``,
``<out>/policy/*/episodes.parquet`` (Fig. 9: the training roll-outs, with sampled actions, and the
evaluation's deterministic result), ``<out>/eval/{episodes,trajectories,summary}.parquet`` and the
scenes ``<out>/data/scene.parquet`` / ``scene_damaged.parquet`` (each figure when its inputs exist).
Outputs: ``<out>/figures/*.png|svg`` (``--eval <folder>``: that evaluation, into ``figures-<folder>/``).
Nothing is recomputed here: a figure is a view of a table. Logic: :mod:`ckmtool.pipeline.figures`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages.common import OutOpt, echo_written, stage


@stage()
def command(
    out: OutOpt = Path("artifacts"),
    evaluation: Annotated[
        str,
        typer.Option(
            "--eval",
            help="Evaluation folder under --out to draw (evaluate.folder); not eval: figures-<folder>/.",
        ),
    ] = "eval",
) -> None:
    """Draw every paper figure whose input tables exist under --out (PNG and SVG)."""
    import matplotlib

    matplotlib.use("Agg")  # files only
    from ckmtool.pipeline import figures

    echo_written(figures.run(out, evaluation=evaluation), label="figure")
