"""Throughput of the field map's ray features (``ckmtool.ckm.rays.ray_features``) alone.

Links from the UAV at 250-750 m to users at ``--user-height`` (outside buildings) over the whole
scene: a random city (``Scene.random``, seed 0) or an imported scene (``--scene scene.parquet``, e.g.
``ckmtool import-scene sionna:munich``), searched as a field map searches them (``--search-m``,
``--min-power``: ``FieldArchitecture``'s defaults). Only the links that a building blocks are
searched; the rows/s count every link, ``blocked_rows_per_s`` the searched ones. ``--pattern
mission``: the users stay and the UAVs move by a few metres between calls, as in a mission (the
first call is not timed). Prints one JSON object per scene; it calls only ``ray_features`` with
``search_m`` and ``min_power``, so ``tools/ab_bench.py --scripts-from new`` can time two revisions::

    python benchmarks/ckm_rays.py [--scene scene.parquet] [--links 3000] [--repeats 3] [--pattern mission]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from ckmtool.ckm.city import CityGeometry, city_features, lower_higher
from ckmtool.ckm.field import FieldArchitecture
from ckmtool.ckm.rays import RayGeometry, ray_features
from ckmtool.scene import Scene, read_scene
from ckmtool.units import wavelength_m

FREQUENCY_HZ = 2e9


def links(scene: Scene, n: int, user_height_m: float, rng: np.random.Generator):
    """``n`` UAV and user positions (users outside buildings). [m]"""
    lx, ly, _ = scene.size_m
    uav = np.column_stack([rng.uniform(0, lx, n), rng.uniform(0, ly, n), rng.uniform(250, 750, n)])
    return uav, scene.sample_ground_users(n, rng, height_m=(user_height_m, user_height_m))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default=None, help="a scene file (scene.parquet); default a random city")
    parser.add_argument("--links", type=int, default=3000, help="links per timing")
    parser.add_argument("--user-height", type=float, default=1.5, help="users' height [m]")
    parser.add_argument("--repeats", type=int, default=3, help="timings (the best is kept)")
    field = FieldArchitecture()
    parser.add_argument("--search-m", type=float, default=field.ray_search_m, help="search radius [m]")
    parser.add_argument("--min-power", type=float, default=field.ray_min_power, help="knife-edge power floor")
    parser.add_argument("--pattern", choices=("pairs", "mission"), default="pairs")
    args = parser.parse_args()
    scene = Scene.random(rng=np.random.default_rng(0)) if args.scene is None else read_scene(args.scene)
    uav, gu = links(scene, args.links, args.user_height, np.random.default_rng(1))
    lam = wavelength_m(FREQUENCY_HZ)
    city = CityGeometry.from_scene(scene)
    blocked = city_features(city, uav, gu, wavelength_m=lam)[:, 0] < 0.5
    lo, hi = lower_higher(gu, uav)
    geometry = RayGeometry.from_scene(scene, city)
    kw = {"wavelength_m": lam, "search_m": args.search_m, "min_power": args.min_power}
    ray_features(geometry, lo[:8], hi[:8], blocked[:8], **kw)  # compile / load
    if args.pattern == "mission":
        ray_features(geometry, lo, hi, blocked, **kw)  # the users' first call
    move = np.random.default_rng(2)
    best, best_cpu = np.inf, np.inf
    for _ in range(args.repeats):
        if args.pattern == "mission":  # the UAVs move a few metres, the users stay
            uav = uav + move.normal(0.0, 3.0, uav.shape)
            blocked = city_features(city, uav, gu, wavelength_m=lam)[:, 0] < 0.5
            lo, hi = lower_higher(gu, uav)
        t0, c0 = time.perf_counter(), time.process_time()
        ray_features(geometry, lo, hi, blocked, **kw)
        best, best_cpu = min(best, time.perf_counter() - t0), min(best_cpu, time.process_time() - c0)
    row = {
        "bench": "ray_features",
        "scene": Path(args.scene).name if args.scene else "random",
        "buildings": len(scene.footprints),
        "users": f"at {args.user_height:g} m",
        "links": args.links,
        "search_m": args.search_m,
        "min_power": args.min_power,
        "pattern": args.pattern,
        "blocked_share": round(float(blocked.mean()), 3),
        "rows_per_s": args.links / best,
        "cpu_rows_per_s": args.links / best_cpu,
        "blocked_rows_per_s": int(blocked.sum()) / best,
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
    }
    print(json.dumps(row))


if __name__ == "__main__":
    main()
