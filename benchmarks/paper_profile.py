"""How long the paper profile's policy stages take on this machine, measured on short slices.

``make reproduce`` (``dvc repro`` on the paper profile) trains 8 PPO policies for 40 000 episodes each
and evaluates 9 policies on 500 layouts: days on 2 cores, too long to run for a timing. This script
times the same code at the paper's settings on a slice and scales linearly:

* ``train-policy``: ``ckmtool.policy.train_ppo`` with the paper profile's ``train_policy`` section
  (its ``n_envs``, ``n_steps``, ``batch_size`` and ``n_epochs``; only ``episodes`` is cut, to three
  roll-outs by default), per knowledge variant; seconds per episode x 40 000 x the number of runs of
  that variant in ``evaluate.policies``.
* ``evaluate``: ``ckmtool.evaluation.rollout`` of the trained-size actor (96-256-256-4) on the
  paper's 500 layouts, cut to ``--eval-episodes``, scaled to 500 per policy.

Linear scaling is exact for the environment and the PPO update (fixed work per episode); an
untrained policy flies every mission to ``T_max`` (160 slots), as PPO does early in training, so the
slice is a slight over-estimate once the policy succeeds earlier.

Run from the repository root after ``ckmtool gen-data`` and both ``train-ckm`` runs (the CKM
variants need the maps)::

    python benchmarks/paper_profile.py --out artifacts

Prints one JSON line per measurement and a final line with the totals.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("artifacts"), help="artifacts root with data/ and ckm/")
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="training episodes timed per variant (default: 3 roll-outs)",
    )
    ap.add_argument("--eval-episodes", type=int, default=50, help="evaluation layouts timed per variant")
    ap.add_argument("--knowledge", nargs="*", help="variants to time (default: all the paper evaluates)")
    ap.add_argument(
        "--also",
        nargs="*",
        default=[],
        metavar="N_ENVS,BATCH,EPOCHS",
        help="other PPO settings timed in the same run, for a ratio on this noisy machine (e.g. 8,256,10)",
    )
    ap.add_argument("--lanes", type=int, default=2, help="policies trained at a time (make reproduce: 2)")
    args = ap.parse_args()

    from ckmtool.config import read_params_file, resolve
    from ckmtool.runs import RunName

    torch.set_num_threads(1)
    raw = read_params_file(args.params)
    base, paper = resolve(raw, "train_policy")
    evaluate_params = resolve(raw, "evaluate")[1]
    # trained runs per knowledge variant: the evaluated policies (`<knowledge>-cep<k>`), references aside
    named = [RunName.parse(name) for name in evaluate_params.policies]
    runs = Counter(run.knowledge for run in named if not run.is_reference)
    settings = [(paper.n_envs, paper.batch_size, paper.n_epochs)]
    settings += [tuple(int(v) for v in text.split(",")) for text in args.also]
    for n_envs, batch_size, n_epochs in settings:
        _time(
            args,
            base,
            replace(paper, n_envs=n_envs, batch_size=batch_size, n_epochs=n_epochs),
            evaluate_params,
            runs,
        )


def _lanes_h(run_hours: list[float], lanes: int) -> float:
    """Wall hours of the runs on ``lanes`` lanes, longest first onto the least loaded lane (as
    ``tools/reproduce.py`` orders them)."""
    load = [0.0] * lanes
    for h in sorted(run_hours, reverse=True):
        load[load.index(min(load))] += h
    return max(load)


def _time(args, base, paper, evaluate_params, runs) -> None:
    from ckmtool.artifacts import ArtifactError
    from ckmtool.env.core import make_config
    from ckmtool.evaluation import make_layouts, rollout
    from ckmtool.pipeline.mission import env_kwargs_for
    from ckmtool.policy import train_ppo

    setting = {
        "n_envs": paper.n_envs,
        "n_steps": paper.n_steps,
        "batch_size": paper.batch_size,
        "n_epochs": paper.n_epochs,
    }
    total_train_s = total_eval_s = 0.0
    run_hours = []
    for knowledge in args.knowledge or list(runs):
        params = replace(
            paper,
            knowledge=knowledge,
            cep_m=0.0 if knowledge == "oracle" else 5.0,
            episodes=args.episodes or 3 * paper.n_envs,
            checkpoint_every_episodes=10**9,
        )
        try:
            kwargs = env_kwargs_for(base, params, args.out)
        except ArtifactError as exc:  # no CKM yet: say so instead of failing `make bench`
            print(json.dumps({"benchmark": "paper_profile", "knowledge": knowledge, "skipped": str(exc)}))
            continue
        t0 = time.perf_counter()
        model, _, episodes, *_ = train_ppo(kwargs, params, seed=0)
        train_s = (time.perf_counter() - t0) / len(episodes)
        projected_train_h = train_s * paper.episodes * runs[knowledge] / 3600

        config = make_config(**kwargs)
        layouts = make_layouts(
            config.scene, args.eval_episodes, evaluate_params.layout_seed, n_users=config.n_users
        )
        t0 = time.perf_counter()
        rollout(model, config, layouts, batch=evaluate_params.batch)
        eval_s = (time.perf_counter() - t0) / len(layouts)
        projected_eval_h = eval_s * evaluate_params.n_episodes * runs[knowledge] / 3600
        total_train_s += projected_train_h * 3600
        run_hours += [projected_train_h / runs[knowledge]] * runs[knowledge]
        total_eval_s += projected_eval_h * 3600
        print(
            json.dumps(
                {
                    "benchmark": "paper_profile",
                    **setting,
                    "knowledge": knowledge,
                    "runs": runs[knowledge],
                    "episodes_timed": len(episodes),
                    "train_s_per_episode": round(train_s, 4),
                    "train_h_projected": round(projected_train_h, 2),
                    "eval_episodes_timed": len(layouts),
                    "eval_s_per_episode": round(eval_s, 4),
                    "eval_h_projected": round(projected_eval_h, 3),
                    "torch_threads": torch.get_num_threads(),
                }
            ),
            flush=True,
        )
    print(
        json.dumps(
            {
                "benchmark": "paper_profile_total",
                **setting,
                "train_policy_h": round(total_train_s / 3600, 2),
                f"train_policy_h_{args.lanes}_lanes": round(_lanes_h(run_hours, args.lanes), 2),
                "evaluate_h": round(total_eval_s / 3600, 2),
                "episodes_per_policy": paper.episodes,
                "eval_episodes_per_policy": evaluate_params.n_episodes,
            }
        ),
        flush=True,
    )


if __name__ == "__main__":
    main()
