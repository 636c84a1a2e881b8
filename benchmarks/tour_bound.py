"""Cost of the tour-aware completion-time lower bound per layout, next to the per-user bound.

For ``--layouts`` random layouts of the default city it times :func:`ckmtool.bounds.lower_bound`
and :func:`ckmtool.bounds.tour_bound` (the default 25 m x 50 m grid; the tour bound makes the same
world call and adds the region distances and the Held-Karp search over the users) and prints one
JSON line per layout with both costs and both bounds (null: some user is never covered), then one
summary line. ``--p-min-dbm`` raises
the link threshold to shrink the coverage regions (where the tour matters more).

    .venv/bin/python benchmarks/tour_bound.py [--layouts 5] [--seed 77] [--p-min-dbm -70]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np


def _finite(x: float) -> float | None:
    """``x``, or None (JSON null) when it is not finite (a user that no grid node covers)."""
    return float(x) if np.isfinite(x) else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layouts", type=int, default=5, help="random layouts of the default city")
    parser.add_argument("--seed", type=int, default=77, help="seed of the first layout")
    parser.add_argument("--users", type=int, default=15, help="users per layout")
    parser.add_argument("--p-min-dbm", type=float, default=-70.0, help="received-power threshold [dBm]")
    args = parser.parse_args()

    from ckmtool.bounds import lower_bound, tour_bound
    from ckmtool.config import Radio
    from ckmtool.env.core import default_scene, make_config
    from ckmtool.evaluation import make_layouts

    scene = default_scene()
    cfg = make_config("oracle", scene=scene, n_users=args.users, radio=Radio(p_min_dbm=args.p_min_dbm))
    layouts = make_layouts(scene, args.layouts, args.seed, n_users=args.users)
    lower_bound(cfg, layouts[0].true_m)  # warm-up: shadowing table, imports
    old_s, new_s = [], []
    for lay in layouts:
        start = time.perf_counter()
        old = lower_bound(cfg, lay.true_m)
        mid = time.perf_counter()
        new = tour_bound(cfg, lay.true_m)
        end = time.perf_counter()
        old_s.append(mid - start)
        new_s.append(end - mid)
        row = {
            "layout_seed": lay.seed,
            "users": args.users,
            "p_min_dbm": args.p_min_dbm,
            "lower_bound_s": _finite(old.time_s),
            "tour_bound_s": _finite(new.time_s),
            "tour_m": _finite(round(new.tour_m, 1)),
            "lower_bound_cost_s": round(mid - start, 4),
            "tour_bound_cost_s": round(end - mid, 4),
        }
        print(json.dumps(row), flush=True)
    summary = {
        "layouts": len(layouts),
        "median_lower_bound_cost_s": round(float(np.median(old_s)), 4),
        "median_tour_bound_cost_s": round(float(np.median(new_s)), 4),
        "machine": platform.machine(),
        "python": platform.python_version(),
    }
    print(json.dumps(summary), flush=True)


if __name__ == "__main__":
    main()
