"""Command ``sweep``: a grid of trials (train-policy + evaluate, or train-ckm + eval-ckm) on one engine.

Input: a spec (a YAML file, or a ``sweeps:`` entry of ``--params``; README "Sweeps"), the parameter
file and the spec's base artifacts (``data/``, ``ckm/``). Outputs (``--out``, default
``<artifacts>/sweeps/<spec name>/``): ``trials/<trial_id>/`` (each trial's artifacts root),
``results/<trial_id>.parquet`` (written as each trial ends), ``summary.parquet`` and ``summary.md``.
Not a DVC stage. Logic: :mod:`ckmtool.sweep`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages.common import ParamsOpt, echo_written, progress_bars, stage


@stage()
def command(
    spec: Annotated[
        str,
        typer.Argument(
            help="Sweep spec: a YAML file, or the name of an entry of the parameter file's sweeps: section."
        ),
    ],
    params: ParamsOpt = Path("params.yaml"),
    engine: Annotated[
        str,
        typer.Option(
            help="Where the trials run: local (processes of this machine) or ray (Ray core tasks; "
            "needs ckmtool[ray]). Choices: local, ray."
        ),
    ] = "local",
    jobs: Annotated[
        int | None,
        typer.Option(
            help="Trials at a time: local processes (default 1: in this process), or the CPUs of a "
            "local Ray instance (default: all). Not with --address. [count]"
        ),
    ] = None,
    address: Annotated[
        str | None,
        typer.Option(
            help="Ray cluster to run on, e.g. 10.0.0.5:6379 or ray://head:10001 (default: RAY_ADDRESS; "
            "unset: a new local instance on loopback)."
        ),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Sweep folder (default <artifacts of the spec>/sweeps/<spec name>)."),
    ] = None,
    resume: Annotated[
        bool, typer.Option(help="Keep the trials whose result file is valid; run only the others.")
    ] = False,
    max_trials: Annotated[
        int,
        typer.Option(
            help="Refuse a grid of more trials than this, before any trial is made (the trial count "
            "is the product of the axis lengths). [count]"
        ),
    ] = 10_000,
) -> None:
    """Run a grid of trials (knowledge, CEP, seeds, any parameter key) and summarise it over seeds."""
    from contextlib import contextmanager

    from ckmtool.pipeline import sweep_spec  # light: the count and the bar come before the library

    spec_ = sweep_spec.parse_spec(*sweep_spec.read_spec(spec, params))
    n = sweep_spec.check_trials(spec_, max_trials)  # a huge grid stops here, before any trial is made
    with progress_bars((f"sweep {spec_.name}: checking {n:,} trials", n)) as (update,):

        @contextmanager
        def checking(*_tasks):  # expand's bar is the one already shown
            yield [update]

        from ckmtool import sweep
        from ckmtool.config import read_params_file
        from ckmtool.layout import SweepLayout

        raw = read_params_file(params)
        engine_ = sweep.make_engine(engine, jobs=jobs, address=address)
        out = out or SweepLayout.default_root(Path(spec_.artifacts), spec_.name)
        trials = sweep.expand(spec_, raw, out, max_trials=max_trials, progress=checking)
    typer.echo(f"sweep {spec_.name}: {len(trials)} {spec_.kind} trial(s) on engine {engine} -> {out}")
    result = sweep.run_sweep(spec_, trials, engine_, out, resume=resume, progress=progress_bars)
    typer.echo(f"ran {len(result.ran)} trial(s), kept {len(result.skipped)} finished one(s)")
    typer.echo(f"results: {SweepLayout(out).results_dir}")
    echo_written(result.written)
    typer.echo(Path(result.written["report"]).read_text().strip())
