"""Throughput of the world channel model (``ckmtool.channel.World.terms``).

Prints one JSON object per line: pairs per second for 1e5 and 1e6 (UAV, user) pairs on a random
60-building, 40-plant city (``Scene.random(SceneParams(n_buildings=60, n_plants=40), rng(0))``), UAVs
uniform in [0, 1000]^2 x [250, 750] m, users from ``scene.sample_ground_users`` at the paper's
heights (0-250 m) and at street level (1.5 m), for 1 worker thread (the default) and for one thread
per CPU (``ChannelParams(workers=None)``), for ``World``'s own defaults (``"world": "bare"``), the
knife-edge world (``"knife"``: ground ray, wall reflections, Deygout) and the project's world of
``base.channel`` (``"project"``: the same with the single-edge UTD rays, ``diffraction: utd``).

    python benchmarks/world_model.py [--repeats 3] [--sizes 100000 1000000]

Speed is measured here, never asserted in tests. The best of ``--repeats`` runs is reported; the
first call of a scene (shadowing table) is reported separately as ``cold_start_s``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import time

import numpy as np

from ckmtool.channel import ChannelParams, World
from ckmtool.scene import Scene, SceneParams

VARIANTS = {
    "bare": {},
    "knife": {"ground_reflection": True, "wall_reflections": True, "diffraction": "deygout"},
    "project": {"ground_reflection": True, "wall_reflections": True, "diffraction": "utd"},
}
"""World variants measured: ``World``'s own defaults (no reflections, Epstein), the knife-edge world
(ground ray, wall reflections, Deygout; the project's world until 2026-12-18) and the project's world
(``base.channel``: the same with the single-edge UTD rays)."""


def _pairs(scene: Scene, n: int, rng: np.random.Generator, user_height_m: tuple[float, float]):
    uav = np.column_stack([rng.uniform(0, 1000, n), rng.uniform(0, 1000, n), rng.uniform(250, 750, n)])
    gu = scene.sample_ground_users(n, rng, height_m=user_height_m)
    return uav, gu


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)

    scene = Scene.random(SceneParams(n_buildings=60, n_plants=40), np.random.default_rng(0))
    t0 = time.perf_counter()
    World(scene).terms([500.0, 500.0, 500.0], [10.0, 10.0, 1.5])
    cold = time.perf_counter() - t0
    info = {
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "numpy": np.__version__,
        "buildings": len(scene.buildings),
        "plants": len(scene.plants),
    }
    print(json.dumps({"benchmark": "world_model_cold_start", "cold_start_s": round(cold, 4), **info}))
    for users, height in (("paper_0-250m", (0.0, 250.0)), ("street_1.5m", (1.5, 1.5))):
        for n in args.sizes:
            uav, gu = _pairs(scene, n, np.random.default_rng(1), height)
            for (variant, options), workers in itertools.product(VARIANTS.items(), (1, None)):
                world = World(scene, params=ChannelParams(workers=workers), **options)
                world.terms(uav[:100], gu[:100])  # compiles the wall loops on a first run (numba cache)
                best = np.inf
                for _ in range(args.repeats):
                    t = time.perf_counter()
                    terms = world.terms(uav, gu)
                    best = min(best, time.perf_counter() - t)
                print(
                    json.dumps(
                        {
                            "benchmark": "world_model",
                            "world": variant,
                            "users": users,
                            "n_pairs": n,
                            "workers": workers if workers is not None else os.cpu_count(),
                            "seconds": round(best, 4),
                            "pairs_per_s": round(n / best),
                            "los_fraction": round(float(terms.los.mean()), 4),
                            "mean_diffraction_db": round(float(terms.diffraction_db.mean()), 3),
                            "foliage_fraction": round(float((terms.vegetation_db > 0).mean()), 4),
                            **info,
                        }
                    ),
                    flush=True,
                )


if __name__ == "__main__":
    main()
