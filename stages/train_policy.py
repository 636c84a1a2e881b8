"""Stage ``train-policy``: PPO flies the mission with one kind of channel knowledge.

Inputs: ``params.yaml`` (``base``, ``train_policy``), ``<out>/data/scene.parquet`` (a random city
from ``base.seed`` when absent and no CKM is needed), the CKM the knowledge needs (``ckm``: plain,
``pec``/``os``: robust). Outputs (``<out>/policy/<knowledge>-cep<k>/``, ``-seed<s>`` added for
``--train-seed s`` > 0): ``policy.pt``, ``vecnormalize.npz``, ``episodes.parquet`` (Fig. 9) and
``policy.json`` (see :mod:`ckmtool.policy_io`; no pickle). Checkpoints under
``<out>/.checkpoints/`` let a killed run resume exactly. Logic: :mod:`ckmtool.pipeline.train_policy`.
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

SECTIONS = ("base", "train_policy")
TrainPolicySetOpt = SetOpt(*SECTIONS)


@stage("train_policy", sections=SECTIONS, after="run")
def command(
    params: ParamsOpt = Path("params.yaml"),
    profile: ProfileOpt = None,
    out: OutOpt = Path("artifacts"),
    run: Annotated[
        str | None, typer.Option(help="The run <knowledge>-cep<k> (or --knowledge, --cep).")
    ] = None,
    threads: Annotated[
        int, typer.Option(help="torch CPU threads (1 is fastest on 2 busy cores). [count]")
    ] = 1,
    tensorboard: Annotated[
        Path | None, typer.Option(help="Also write a TensorBoard log to this folder (needs `tensorboard`).")
    ] = None,
    sets: TrainPolicySetOpt = None,
    help_keys: HelpKeysOpt = False,
    *,
    overrides: dict,
) -> None:
    """Train a PPO policy (stable-baselines3) for the flight-time-minimisation mission."""
    set_threads(threads)
    from ckmtool.layout import POLICY_EPISODES
    from ckmtool.pipeline import train_policy

    knowledge, cep = train_policy.run_flags(
        run, overrides.get("train_policy.knowledge"), overrides.get("train_policy.cep_m")
    )
    overrides = {**overrides, "train_policy.knowledge": knowledge, "train_policy.cep_m": cep}
    base, section = load_params(params, "train_policy", profile=profile, overrides=overrides, sets=sets)
    tb = str(tensorboard) if tensorboard else None
    folder = train_policy.run(base, section, out, profile=profile, tensorboard_log=tb, progress=progress_bars)
    typer.echo(f"wrote policy: {folder}")
    typer.echo(f"training log: {folder / POLICY_EPISODES}")
