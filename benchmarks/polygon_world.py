"""Cost per pair of the world model on footprint polygons as the city grows, at equal area.

Prints one JSON object per line (``"benchmark": "polygon_world"``): pairs per second of
``World.terms`` on one thread for random cities of ``--buildings`` buildings on 1 km^2, each box of
``Scene.random`` (sides scaled by ``sqrt(60 / n)``, so the built fraction stays about 10 %) turned
by a random angle about its centre and shrunk to stay inside its box (so no two overlap), users at
street level (1.5 m), UAVs in [0, 1000]^2 x [250, 750] m (``--altitude``), for two worlds: ``"knife"`` (the direct
path with Deygout's knife edges, the ground ray, foliage, shadowing; ``--pairs`` pairs) and
``"project"`` (``base.channel``: with the wall rays and the single-edge UTD rays; ``--project-pairs``
pairs, fewer, because the box kernel's ray searches examine every wall and edge of the city) and
``"city"`` (``profiles.city``'s: the project world with the second-order wall rays; ``--project-pairs``
pairs, polygon kernel only unless ``--city-boxes``). Beside
each, the same cities unturned through the box kernel (``"kernel": "box"``), so that the two scale
in one run; with ``--exhaustive`` also the polygon kernel with its exhaustive ray searches (every wall
and edge, as before the pruning: ``"kernel": "polygon_exhaustive"``, project world only).
With ``--scene FILE ...`` (e.g. ``import-scene`` crops) those scenes are measured too, in turn. Each polygon city
of the project world also gets a ``"pattern": "mission"`` row: 120 users (8 missions of 15) asked
slot after slot from new UAV positions, as the env asks, so that each user's horizon is swept once
and kept (``ckmtool.horizon.HorizonCache``); the other rows draw a new user per pair
(``"pattern": "pairs"``).

    python benchmarks/polygon_world.py [--buildings 60 250 1000 2000] [--pairs 100000] [--project-pairs 5000] [--scene munich.parquet] [--exhaustive]

Speed is measured here, never asserted in tests; the best of ``--repeats`` runs is reported.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from ckmtool.channel import ChannelOptions, ChannelParams, World, _kernel
from ckmtool.scene import Scene, SceneParams

WORLDS = {
    "knife": ChannelOptions(diffraction="deygout", wall_reflections=False, ground_reflection=True),
    "project": ChannelOptions(),
    "city": ChannelOptions(double_wall_reflections=True),
}


def turned_city(n: int, seed: int = 0) -> tuple[Scene, Scene]:
    """``(boxes, turned)``: a random box city of ``n`` buildings and the same with every box turned
    (:meth:`ckmtool.scene.Scene.turned`)."""
    scale = math.sqrt(60.0 / n)
    params = SceneParams(n_buildings=n, building_side_m=(20.0 * scale, 60.0 * scale), keep_clear_m=50.0)
    boxes = Scene.random(params, np.random.default_rng(seed))
    return boxes, boxes.turned(np.random.default_rng(seed + 1))


def _rate(scene: Scene, options: ChannelOptions, uav, gu, repeats: int) -> tuple[float, float]:
    world = World(scene, options=options, params=ChannelParams(workers=1))
    world.terms(uav[:100], gu[:100])  # compiles on a first run (numba cache) and builds the model
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        terms = world.terms(uav, gu)
        best = min(best, time.perf_counter() - t)
    return len(uav) / best, float(terms.los.mean())


def _mission_rate(
    scene: Scene, options: ChannelOptions, rng, slots: int, repeats: int
) -> tuple[float, float]:
    """Pairs per second of ``slots`` calls of 120 fixed street-level users against new UAV positions."""
    lx, ly, _ = scene.size_m
    users = scene.sample_ground_users(120, rng, height_m=(1.5, 1.5))
    best, los = np.inf, 0.0
    for _ in range(repeats):
        world = World(Scene.from_dict(scene.to_dict()), options=options, params=ChannelParams(workers=1))
        world.terms(users[:2] + [0.0, 0.0, 250.0], users[:2])  # builds the model (compiled: numba cache)
        uav = np.column_stack([rng.uniform(0, lx, (slots * 120, 2)), rng.uniform(250, 750, slots * 120)])
        t = time.perf_counter()
        for s in range(slots):
            terms = world.terms(uav[s * 120 : (s + 1) * 120], users)
            los += float(terms.los.mean()) / slots / repeats
        best = min(best, time.perf_counter() - t)
    return slots * 120 / best, los


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--buildings", type=int, nargs="+", default=[60, 250, 1000, 2000])
    ap.add_argument("--pairs", type=int, default=100_000)
    ap.add_argument("--project-pairs", type=int, default=5_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--slots", type=int, default=40, help="calls of the mission pattern")
    ap.add_argument(
        "--scene", nargs="*", default=[], help="also measure these scene files (e.g. imported crops), in turn"
    )
    ap.add_argument(
        "--exhaustive",
        action="store_true",
        help="also the polygon kernel's exhaustive ray searches (project world)",
    )
    ap.add_argument("--city-boxes", action="store_true", help="the city world on the unturned boxes too")
    ap.add_argument("--worlds", nargs="+", default=list(WORLDS), choices=list(WORLDS))
    ap.add_argument(
        "--altitude",
        nargs=2,
        type=float,
        default=(250.0, 750.0),
        metavar=("LO", "HI"),
        help="the UAVs' altitude range of the pairs pattern [m]",
    )
    args = ap.parse_args(argv)
    cases = [(f"random_turned_{n}", *turned_city(n)) for n in args.buildings]
    for path in args.scene:
        cases.append((Path(path).name, None, Scene.from_file(path)))
    for name, boxes, scene in cases:
        rng = np.random.default_rng(1)
        lx, ly, _ = scene.size_m
        n = max(args.pairs, args.project_pairs)
        uav = np.column_stack([rng.uniform(0, lx, n), rng.uniform(0, ly, n), rng.uniform(*args.altitude, n)])
        gu = scene.sample_ground_users(n, rng, height_m=(1.5, 1.5))
        for world in args.worlds:
            options = WORLDS[world]
            m = args.pairs if world == "knife" else args.project_pairs
            with_boxes = boxes is not None and (world != "city" or args.city_boxes)
            rows = [("polygon", scene)] + ([("box", boxes)] if with_boxes else [])
            if args.exhaustive and world == "project":
                rows.append(("polygon_exhaustive", scene))
            if world == "project":
                rows.append(("polygon_mission", scene))
            for kernel, sc in rows:
                _kernel._EXHAUSTIVE = kernel == "polygon_exhaustive"
                try:
                    if kernel == "polygon_mission":
                        m = args.slots * 120
                        rate, los = _mission_rate(
                            sc, options, np.random.default_rng(2), args.slots, args.repeats
                        )
                    else:
                        rate, los = _rate(sc, options, uav[:m], gu[:m], args.repeats)
                finally:
                    _kernel._EXHAUSTIVE = False
                pattern = "mission" if kernel == "polygon_mission" else "pairs"
                print(
                    json.dumps(
                        {
                            "benchmark": "polygon_world",
                            "city": name,
                            "world": world,
                            "kernel": kernel.replace("_mission", ""),
                            "pattern": pattern,
                            "buildings": sc.n_buildings,
                            "area_km2": round(lx * ly / 1e6, 3),
                            "users": "street_1.5m",
                            "uav_m": "250-750"
                            if pattern == "mission"
                            else "{:g}-{:g}".format(*args.altitude),
                            "n_pairs": m,
                            "workers": 1,
                            "pairs_per_s": round(rate),
                            "us_per_pair": round(1e6 / rate, 3),
                            "los_fraction": round(los, 4),
                        }
                    ),
                    flush=True,
                )


if __name__ == "__main__":
    main()
