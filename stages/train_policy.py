"""Stage ``train-policy``: PPO flies the mission with one kind of channel knowledge.

Inputs: ``params.yaml`` (``base``, ``train_policy``), ``<out>/data/scene.parquet`` (a random city
from ``base.seed`` when absent and no CKM is needed), the CKM the knowledge needs (``ckm``: plain,
``pec``/``os``: robust). Outputs (``<out>/policy/<knowledge>-cep<k>/``, ``-seed<s>`` added for
``--seed s`` > 0): ``policy.pt``, ``vecnormalize.npz``, ``episodes.parquet`` (Fig. 9) and
``policy.json`` (see :mod:`ckmtool.pipeline.policy_io`; no pickle). Checkpoints under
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
    TruthOpt,
    flag_overrides,
    load_params,
    progress_bars,
    set_threads,
    stage,
)

SECTIONS = ("base", "train_policy")
TrainPolicySetOpt = SetOpt(*SECTIONS)
_SAME_NAME = ("knowledge", "truth", "episodes", "n_envs", "learning_rate", "reward_shaping", "user_order")
FLAGS = {
    "seed": "train_policy.seed",
    "cep": "train_policy.cep_m",
    **{k: f"train_policy.{k}" for k in (*_SAME_NAME, "imitation_missions", "dagger_rounds")},
}
"""Each flag's params.yaml key (shown with its effective default in --help)."""
SEED_HELP = (
    "Training seed of the run (PPO, warm start, DAgger); the city and the CKMs stay on base.seed "
    "(--set base.seed=N). Seed s > 0 writes policy/<run>-seed<s>."
)


@stage(FLAGS, sections=SECTIONS)
def command(
    params: ParamsOpt = Path("params.yaml"),
    profile: ProfileOpt = None,
    out: OutOpt = Path("artifacts"),
    seed: Annotated[int | None, typer.Option("--seed", help=SEED_HELP)] = None,
    run: Annotated[
        str | None, typer.Option(help="The run <knowledge>-cep<k> (or --knowledge, --cep).")
    ] = None,
    knowledge: Annotated[
        str | None, typer.Option(help="Channel knowledge of the UAV (README, Knowledge variants).")
    ] = None,
    cep: Annotated[
        float | None, typer.Option("--cep", help="CEP of the reported user positions. [m]")
    ] = None,
    episodes: Annotated[int | None, typer.Option(help="Training episodes. [count]")] = None,
    n_envs: Annotated[int | None, typer.Option(help="Missions stepped in parallel. [count]")] = None,
    learning_rate: Annotated[float | None, typer.Option(help="Adam learning rate.")] = None,
    reward_shaping: Annotated[
        str | None, typer.Option(help="Reward shaping: none (the paper's reward) or potential-based.")
    ] = None,
    user_order: Annotated[
        str | None,
        typer.Option(
            help="Order of the users in the observation: index (fixed, the paper's) or priority (most urgent first)."
        ),
    ] = None,
    imitation_missions: Annotated[
        int | None,
        typer.Option(help="Warm start: planner missions cloned into the actor before PPO (0 = off). [count]"),
    ] = None,
    dagger_rounds: Annotated[
        int | None, typer.Option(help="DAgger rounds after the cloning (warm start only). [count]")
    ] = None,
    truth: TruthOpt = None,
    threads: Annotated[
        int, typer.Option(help="torch CPU threads (1 is fastest on 2 busy cores). [count]")
    ] = 1,
    tensorboard: Annotated[
        Path | None, typer.Option(help="Also write a TensorBoard log to this folder (needs `tensorboard`).")
    ] = None,
    sets: TrainPolicySetOpt = None,
    help_keys: HelpKeysOpt = False,
) -> None:
    """Train a PPO policy (stable-baselines3) for the flight-time-minimisation mission."""
    set_threads(threads)
    from ckmtool.pipeline import train_policy
    from ckmtool.pipeline.layout import POLICY_EPISODES

    knowledge, cep = train_policy.run_flags(run, knowledge, cep)
    overrides = flag_overrides(FLAGS, locals())
    base, section = load_params(params, "train_policy", profile=profile, overrides=overrides, sets=sets)
    tb = str(tensorboard) if tensorboard else None
    folder = train_policy.run(base, section, out, profile=profile, tensorboard_log=tb, progress=progress_bars)
    typer.echo(f"wrote policy: {folder}")
    typer.echo(f"training log: {folder / POLICY_EPISODES}")
