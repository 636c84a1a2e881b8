"""GreedyPolicy with and without link feedback under a fixed per-user map error.

On ``--n`` layouts of the default city, the UAV's belief is the exact world gain at the true
position plus a fixed per-user offset of ``sigma`` dB (drawn once per layout and user from
``N(0, sigma^2)``: ``sigma * z`` with ``z`` from ``default_rng([seed, layout])``, so every sigma
sees the same error directions); CEP 0, so belief and truth differ only by that offset. The world
decides delivery. Prints one JSON line per (sigma, feedback[, compensation]): success rate and mean
flight time of the successes. ``--compensation`` adds the online positioning-error compensation
(``ckmtool.compensation``): a constant per-user error is its most favourable case. ``--planner`` also flies the OraclePlanner in belief mode (planning from the same
belief), which cannot livelock but with feedback leaves a silent hover sooner.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from ckmtool.env.core import make_config
from ckmtool.evaluation import make_layouts, rollout
from ckmtool.knowledge import DEFAULT_CONTEXT, QueryContext
from ckmtool.planners import GreedyPolicy, OraclePlanner

SIGMAS_DB = (0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0)


class OffsetTruth:
    """Belief = ``ctx.truth_db`` + a fixed offset per user, looked up by the user's (exact) position."""

    name = "truth+offset"

    def __init__(self, positions_m: np.ndarray, offsets_db: np.ndarray):
        self._offset = {
            tuple(p): float(o)
            for p, o in zip(positions_m.reshape(-1, 3), offsets_db.reshape(-1), strict=True)
        }

    def predict_gain_db(self, uav_m, gu_m, *, ctx: QueryContext = DEFAULT_CONTEXT) -> np.ndarray:
        gu = np.asarray(gu_m, dtype=float).reshape(-1, 3)
        return np.asarray(ctx.truth_db, dtype=float) + np.array([self._offset[tuple(g)] for g in gu])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100, help="layouts (default 100)")
    ap.add_argument("--seed", type=int, default=2024, help="seed of the layouts and offsets")
    ap.add_argument("--sigmas", type=float, nargs="*", default=SIGMAS_DB, help="map errors [dB]")
    ap.add_argument("--planner", action="store_true", help="also fly OraclePlanner(use_belief=True)")
    ap.add_argument(
        "--compensation",
        action="store_true",
        help="also fly each case with the online compensation (ckmtool.compensation, 'offset')",
    )
    args = ap.parse_args()

    base = make_config("oracle")
    layouts = make_layouts(
        base.scene, args.n, args.seed, n_users=base.n_users, height_m=base.scenario.user_height_m
    )
    true = np.stack([lay.true_m for lay in layouts])
    z = np.stack([np.random.default_rng([args.seed, k]).standard_normal(base.n_users) for k in range(args.n)])
    for sigma in args.sigmas:
        predictor = OffsetTruth(true, sigma * z)
        policies = ("greedy", "planner") if args.planner else ("greedy",)
        comps = ("none", "offset") if args.compensation else ("none",)
        cases = ((p, f, c) for p in policies for c in comps for f in (False, True))
        for name, feedback, comp in cases:
            config = make_config("oracle", predictor=predictor, link_feedback=feedback, compensation=comp)
            policy = GreedyPolicy(config) if name == "greedy" else OraclePlanner(use_belief=True)
            t0 = time.perf_counter()
            eps, _ = rollout(policy, config, layouts, batch=50)
            ok = eps[eps.success]
            print(
                json.dumps(
                    {
                        "benchmark": "greedy_feedback",
                        "policy": name,
                        "sigma_db": sigma,
                        "link_feedback": feedback,
                        "compensation": comp,
                        "n": len(eps),
                        "success_rate": round(float(eps.success.mean()), 3),
                        "flight_time_success_s": round(float(ok.flight_time_s.mean()), 2)
                        if len(ok)
                        else None,
                        "failed_attempts": round(float(eps.failed_attempts.mean()), 1),
                        "wall_s": round(time.perf_counter() - t0, 1),
                    }
                ),
                flush=True,
            )


if __name__ == "__main__":
    main()
