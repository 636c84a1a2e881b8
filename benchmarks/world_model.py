"""Throughput of the world channel model (``ckmtool.channel.World.terms``).

Prints one JSON object per line: pairs per second for 1e5 and 1e6 (UAV, user) pairs on a random
60-building, 40-plant city (``Scene.random(SceneParams(n_buildings=60, n_plants=40), rng(0))``), UAVs
uniform in [0, 1000]^2 x [250, 750] m, users from ``scene.sample_ground_users`` at the paper's
heights (0-250 m) and at street level (1.5 m), for 1 worker thread (the default) and for one thread
per CPU (``ChannelParams(workers=None)``), for ``World``'s own defaults (``"world": "bare"``), the
knife-edge world (``"knife"``: ground ray, wall reflections, Deygout) and the project's world of
``base.channel`` (``"project"``: the same with the single-edge UTD rays, ``diffraction: utd``).

    python benchmarks/world_model.py [--repeats 3] [--sizes 100000 1000000] [--no-components]

It also prints the cost of one mission-step call (``"benchmark": "world_model_call"``: one UAV
position, 15 users, project world, one thread) and where the project world's time goes
(``"benchmark": "world_model_components"``, one thread, the smallest size): the direct path (LoS
test, knife edges, foliage, shadowing and FSPL: ``ckmtool.channel._kernel._evaluate``), the single-edge UTD search of the NLoS links, the ground ray
and the wall reflections, each timed alone (best of ``--repeats``), in seconds per 10^5 pairs.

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
    "bare": {"ground_reflection": False, "wall_reflections": False, "diffraction": "epstein"},
    "knife": {"ground_reflection": True, "wall_reflections": True, "diffraction": "deygout"},
    "project": {"ground_reflection": True, "wall_reflections": True, "diffraction": "utd"},
}
"""World variants measured (fields of ``ChannelOptions``): the bare knife-edge world (no reflections,
Epstein, ``KNIFE_EDGE``), the knife edges with the ground ray, wall reflections and Deygout, and the
project's world (``base.channel``, ``ChannelOptions()``: the same with the single-edge UTD rays)."""


def _pairs(scene: Scene, n: int, rng: np.random.Generator, user_height_m: tuple[float, float]):
    uav = np.column_stack([rng.uniform(0, 1000, n), rng.uniform(0, 1000, n), rng.uniform(250, 750, n)])
    gu = scene.sample_ground_users(n, rng, height_m=user_height_m)
    return uav, gu


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-components", action="store_true", help="skip the project world's time split")
    args = ap.parse_args(argv)

    scene = Scene.random(SceneParams(n_buildings=60, n_plants=40), np.random.default_rng(0))
    t0 = time.perf_counter()
    World(scene).terms([500.0, 500.0, 500.0], [10.0, 10.0, 1.5])
    cold = time.perf_counter() - t0
    info = {
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "numpy": np.__version__,
        "buildings": scene.n_buildings,
        "plants": len(scene.plants),
    }
    print(json.dumps({"benchmark": "world_model_cold_start", "cold_start_s": round(cold, 4), **info}))
    for users, height in (("paper_0-250m", (0.0, 250.0)), ("street_1.5m", (1.5, 1.5))):
        for n in args.sizes:
            uav, gu = _pairs(scene, n, np.random.default_rng(1), height)
            for (variant, options), workers in itertools.product(VARIANTS.items(), (1, None)):
                world = World(scene, params=ChannelParams(workers=workers)).with_options(**options)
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
        print(
            json.dumps({"benchmark": "world_model_call", "users": users, **_one_step(scene, height), **info})
        )
        if not args.no_components:
            n = min(args.sizes)
            uav, gu = _pairs(scene, n, np.random.default_rng(1), height)
            print(
                json.dumps(
                    {
                        "benchmark": "world_model_components",
                        "users": users,
                        **_components(scene, uav, gu, args.repeats),
                        **info,
                    }
                ),
                flush=True,
            )


def _one_step(scene: Scene, user_height_m: tuple[float, float], calls: int = 2000) -> dict:
    """Microseconds per call of one UAV position against 15 users (what a mission step asks), project
    world, one thread: the fixed cost of a call, which the pairs/s rows do not show."""
    rng = np.random.default_rng(2)
    uav, gu = _pairs(scene, calls * 15, rng, user_height_m)
    world = World(scene, params=ChannelParams(workers=1)).with_options(**VARIANTS["project"])
    world.terms(uav[0], gu[:15])
    best = np.inf
    for _ in range(3):
        t = time.perf_counter()
        for c in range(calls):
            world.terms(uav[c], gu[15 * c : 15 * c + 15])
        best = min(best, time.perf_counter() - t)
    return {"users_per_call": 15, "calls": calls, "us_per_call": round(best / calls * 1e6, 1)}


def _components(scene: Scene, uav: np.ndarray, gu: np.ndarray, repeats: int) -> dict:
    """Seconds per 10^5 pairs of each part of the project world (one thread), timed alone."""
    from ckmtool.channel import _kernel

    params = ChannelParams(workers=1)
    world = World(scene, params=params).with_options(**VARIANTS["project"])
    terms = world.terms(uav, gu)  # warm (compiled loops, shadowing table)
    model = _kernel._model_for(scene, float(world.frequency_hz), params, True)
    out = _kernel._outputs(len(uav), vegetation=True, shadowing=True)
    nlos = np.flatnonzero(~terms.los)
    f = float(world.frequency_hz)
    parts = {
        "total": lambda: world.terms(uav, gu),
        "direct": lambda: _kernel._evaluate(
            model, uav, gu, out, vegetation=True, shadowing=True, frequency_hz=f, deygout=True
        ),
        "utd_edges": lambda: _kernel._utd_edge_power(model, uav, gu, nlos),
        "ground_ray": lambda: _kernel._reflection_db(model, uav, gu, terms.los, f),
        "wall_rays": lambda: _kernel._wall_power(model, uav, gu, f),
    }
    scale = 1e5 / len(uav)
    row = {"n_pairs": len(uav), "nlos_fraction": round(len(nlos) / len(uav), 4)}
    for name, fn in parts.items():
        best = np.inf
        for _ in range(repeats):
            t = time.perf_counter()
            fn()
            best = min(best, time.perf_counter() - t)
        row[f"{name}_s_per_1e5"] = round(best * scale, 4)
    row["utd_us_per_nlos_link"] = round(row["utd_edges_s_per_1e5"] / scale / max(len(nlos), 1) * 1e6, 2)
    return row


if __name__ == "__main__":
    main()
