"""Command ``export-sb3``: a trained policy in stable-baselines3's own file formats (not a DVC stage).

Input: ``<artifacts>/policy/<run>/`` (``<run>-seed<s>/`` with ``--train-seed s``; ``policy.pt``, ``policy.json``, ``vecnormalize.npz``), checked
against the SHA-256 in its ``policy.json``. Output: ``--out FILE`` (``PPO.save``'s ``model.zip``) and,
when the policy used VecNormalize, ``<FILE stem>_vecnormalize.pkl`` (``VecNormalize.save``).
Those files are pickles: SB3's ``PPO.load`` / ``VecNormalize.load`` run whatever code they hold,
so load them only where you trust them; ckmtool itself never reads them.
Logic: :func:`ckmtool.pipeline.export_sb3.export_sb3`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages.common import echo_written, stage


@stage(artifacts="artifacts")  # its --out is the SB3 file; the artifacts root is --artifacts
def command(
    run: Annotated[
        str, typer.Argument(help="Trained policy run, e.g. 'pec-cep5' (a folder of <artifacts>/policy/).")
    ],
    out: Annotated[
        Path,
        typer.Option(
            "--out", help="SB3 model file to write (.zip); VecNormalize goes beside it.", dir_okay=False
        ),
    ],
    artifacts: Annotated[
        Path, typer.Option("--artifacts", help="Artifacts root holding policy/<run>/ (the stages' --out).")
    ] = Path("artifacts"),
    train_seed: Annotated[
        int,
        typer.Option("--train-seed", help="Training seed of the run: s > 0 exports policy/<run>-seed<s>."),
    ] = 0,
) -> None:
    """Export a trained policy as SB3 files (model.zip, + VecNormalize pickle): pickles, load only if trusted."""
    from ckmtool.layout import ArtifactLayout
    from ckmtool.pipeline.export_sb3 import export_sb3

    echo_written(export_sb3(ArtifactLayout(artifacts).policy(run, train_seed), out))
