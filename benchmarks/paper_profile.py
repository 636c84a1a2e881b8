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

``--split`` trains each variant once more with timers on its parts and adds milliseconds per
episode of each: the world model, the belief (the map), the rest of the environment step (physics,
observations, infos), SB3's side of the roll-outs (policy forward pass, buffer, callbacks), the PPO
update, and set-up and logging (the rest).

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
    ap.add_argument(
        "--split",
        action="store_true",
        help="also time one more run per variant with timers on its parts (env, map, forward, update)",
    )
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


class _Split:
    """Wall seconds spent inside a few methods during a training run (each wrapped while it runs):
    the world model, the map/belief, the whole environment step, the PPO update, the roll-outs.
    The roll-outs minus the environment are SB3's side of them: the policy's forward pass, the
    buffer and the callbacks."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self._undo = []

    def wrap(self, owner, name: str, label: str) -> None:
        original = getattr(owner, name)

        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                self.seconds[label] = self.seconds.get(label, 0.0) + time.perf_counter() - t0

        setattr(owner, name, timed)
        self._undo.append((owner, name, original))

    def undo(self) -> None:
        for owner, name, original in reversed(self._undo):
            setattr(owner, name, original)
        self._undo.clear()


def _split_training(kwargs, params) -> dict[str, float]:
    """One training run with :class:`_Split`'s timers: milliseconds per episode of each part."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

    from ckmtool.env import UavCommVecEnv
    from ckmtool.policy import train_ppo

    split = _Split()
    split.wrap(OnPolicyAlgorithm, "collect_rollouts", "rollouts")
    split.wrap(PPO, "train", "ppo_update")
    split.wrap(UavCommVecEnv, "step_wait", "env_step")
    world_cls, belief_cls = _world_and_belief_classes(kwargs)
    split.wrap(world_cls, "gain_db", "world_model")
    if belief_cls is not world_cls:
        split.wrap(belief_cls, "predict_gain_db", "belief")
    try:
        t0 = time.perf_counter()
        _, _, episodes, *_ = train_ppo(kwargs, params, seed=0)
        total = time.perf_counter() - t0
    finally:
        split.undo()
    sec = split.seconds
    parts = {
        "world_model": sec.get("world_model", 0.0),
        "belief_map": sec.get("belief", 0.0),
        "env_other": sec.get("env_step", 0.0) - sec.get("world_model", 0.0) - sec.get("belief", 0.0),
        "policy_forward_buffer_callbacks": sec.get("rollouts", 0.0) - sec.get("env_step", 0.0),
        "ppo_update": sec.get("ppo_update", 0.0),
    }
    parts["setup_and_logging"] = total - sum(parts.values())
    return {f"{k}_ms_per_episode": round(v / len(episodes) * 1e3, 2) for k, v in parts.items()}


def _world_and_belief_classes(kwargs):
    """The classes of the world model and of the belief the environment builds from ``kwargs``
    (their methods are timed on the class: the environment builds its own instances)."""
    from ckmtool.env.core import make_config

    config = make_config(**kwargs)
    return type(config.world), type(config.predictor)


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

        split = _split_training(kwargs, params) if args.split else {}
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
                    **split,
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
