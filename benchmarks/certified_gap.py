"""The certified gap to the optimum per layout: best planner's flight time over the tour-aware lower bound.

For ``--layouts`` evaluation layouts of a random city (the pipeline's city of ``base.seed =
--city-seed``, the evaluation layouts of ``evaluate.layout_seed``, the paper mission of params.yaml's
``base``) it computes :func:`ckmtool.bounds.lower_bound` (the per-user bound) and
:func:`ckmtool.bounds.tour_bound` (the tour-aware bound with service levels), flies
:class:`ckmtool.planners.OraclePlanner` and :class:`ckmtool.tour_planner.TourPlanner` through the env
(true channel, :func:`ckmtool.evaluation.rollout`), and prints one JSON line per layout (both bounds,
both flight times, the cost of the tour bound and of the tour planner's planning on one thread; the
layout's grid of received powers, which both read, is one world call, counted in the bound's cost) and a
summary line: median and 90th percentile of the certified gap (best successful planner / tour bound)
and of each planner over each bound, and the median costs.

    .venv/bin/python benchmarks/certified_gap.py [--layouts 500] [--city-seed 0] [--first 0]
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import time

import numpy as np


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
        ).stdout.strip()
    except OSError:
        return "unknown"


def _stats(values) -> dict:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    if not len(v):
        return {"n": 0}
    return {
        "n": int(len(v)),
        "median": round(float(np.median(v)), 4),
        "p90": round(float(np.percentile(v, 90)), 4),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layouts", type=int, default=500, help="evaluation layouts")
    parser.add_argument("--first", type=int, default=0, help="index of the first layout")
    parser.add_argument("--city-seed", type=int, default=0, help="base.seed of the random city")
    args = parser.parse_args()

    from ckmtool.bounds import lower_bound, tour_bound
    from ckmtool.config import BaseParams
    from ckmtool.env.core import make_config
    from ckmtool.evaluation import EvaluateParams, make_layouts, rollout
    from ckmtool.pipeline.inputs import build_scene
    from ckmtool.planners import OraclePlanner
    from ckmtool.tour_planner import TourPlanner

    base = BaseParams(seed=args.city_seed)
    scene = build_scene(base)
    cfg = make_config("oracle", scene=scene, n_users=base.scenario.n_users)
    layouts = make_layouts(
        scene,
        args.first + args.layouts,
        EvaluateParams().layout_seed,
        n_users=base.scenario.n_users,
        height_m=base.scenario.user_height_m,
    )[args.first :]
    lower_bound(cfg, layouts[0].true_m)  # warm-up: shadowing table, compiled kernels
    rows = []
    for lay in layouts:
        # the tour bound first: its cost includes the layout's grid world call, which the per-user
        # bound and the tour planner then read (ckmtool.bounds.grid_received_dbm)
        t1 = time.perf_counter()
        tb = tour_bound(cfg, lay.true_m)
        t2 = time.perf_counter()
        old = lower_bound(cfg, lay.true_m).time_s
        t3 = time.perf_counter()
        planner, _ = rollout(OraclePlanner(), cfg, [lay], batch=1)
        tour = TourPlanner()
        flown, _ = rollout(tour, cfg, [lay], batch=1)
        times = {
            "planner": float(planner.flight_time_s[0]) if planner.success[0] else np.inf,
            "tour": float(flown.flight_time_s[0]) if flown.success[0] else np.inf,
        }
        best = min(times.values())
        row = {
            "city_seed": args.city_seed,
            "layout_seed": lay.seed,
            "lower_bound_s": _finite(old),
            "tour_bound_s": _finite(tb.time_s),
            "planner_s": _finite(times["planner"]),
            "tour_planner_s": _finite(times["tour"]),
            "tour_planner_fallback": tour.plans[0] is None,
            "certified_gap": _finite(best / tb.time_s),
            "bound_cost_s": round(t2 - t1, 3),
            "old_bound_cost_s": round(t3 - t2, 3),
            "tour_planner_cost_s": round(tour.planning_s, 3),
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
    summary = {
        "benchmark": "certified_gap",
        "city_seed": args.city_seed,
        "layouts": len(rows),
        "certified_gap": _stats(r["certified_gap"] for r in rows),
        "planner_over_tour_bound": _stats(
            r["planner_s"] / r["tour_bound_s"] for r in rows if r["planner_s"] and r["tour_bound_s"]
        ),
        "tour_planner_over_tour_bound": _stats(
            r["tour_planner_s"] / r["tour_bound_s"] for r in rows if r["tour_planner_s"] and r["tour_bound_s"]
        ),
        "planner_over_lower_bound": _stats(
            r["planner_s"] / r["lower_bound_s"] for r in rows if r["planner_s"] and r["lower_bound_s"]
        ),
        "tour_planner_wins": int(sum((r["tour_planner_s"] or 1e9) < (r["planner_s"] or 1e9) for r in rows)),
        "tour_planner_fallbacks": int(sum(r["tour_planner_fallback"] for r in rows)),
        "median_bound_cost_s": round(float(np.median([r["bound_cost_s"] for r in rows])), 3),
        "median_tour_planner_cost_s": round(float(np.median([r["tour_planner_cost_s"] for r in rows])), 3),
        "median_total_cost_s": round(
            float(np.median([r["bound_cost_s"] + r["tour_planner_cost_s"] for r in rows])), 3
        ),
        "commit": _commit(),
        "machine": platform.machine(),
        "python": platform.python_version(),
    }
    print(json.dumps(summary), flush=True)


if __name__ == "__main__":
    main()
