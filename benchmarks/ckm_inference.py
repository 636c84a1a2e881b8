"""Throughput of the CKM: ``predict_gain_db`` rows/s per batch size, ``gain_interval`` and training.

Both architectures (``paper``: residual MLP; ``field``: city and ray features + the kriged field,
``field-grids``: the same read through its learned grids, ``field-rays-200m``: its edge rays searched
within 200 m down to 1e-6 and priced on a perfectly conducting wedge, ``field-city-only``: without the ray
features and with the paper's noise flag, and ``field-exact-average``: the default map at a CEP its
exact-position part serves, i.e. that network read at the error's Gauss-Hermite nodes) in the same run;
the field CKM's rows/s include its feature computation. Prints one JSON object per line
(``arch`` names the architecture). Uses a random city (``Scene.random``), untrained CKMs of the
default size and synthetic labels (FSPL), so it needs no artifacts::

    python benchmarks/ckm_inference.py [--threads 1] [--repeats 5] [--scene scene.parquet]

``--scene`` takes an imported scene instead (e.g. ``ckmtool import-scene sionna:munich``) with the
users at street level (``--user-height``, outside buildings) and the UAV at 250-750 m (the field
architectures only when the paper network cannot encode its buildings).

``cpu_ms_per_call`` is the process CPU time per call (``time.process_time``): on a shared machine it
is a better estimate of one core's speed than the wall clock (``ms_per_call``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from ckmtool.ckm import Ckm, CkmTrainConfig, gain_interval, train_ckm
from ckmtool.ckm.field import FieldArchitecture
from ckmtool.ckm.model import CkmArchitecture
from ckmtool.knowledge import QueryContext
from ckmtool.scene import Scene, read_scene
from ckmtool.units import free_space_path_loss_db

FREQUENCY_HZ = 2e9


def _positions(scene: Scene, n: int, rng: np.random.Generator, user_height_m: float | None = None):
    """``n`` UAV positions (250-750 m) and users: at ``user_height_m`` outside buildings, or (None)
    anywhere at 0-250 m. [m]"""
    lx, ly, _ = scene.size_m
    uav = np.column_stack([rng.uniform(0, lx, n), rng.uniform(0, ly, n), rng.uniform(250, 750, n)])
    if user_height_m is None:
        gu = np.column_stack([rng.uniform(0, lx, n), rng.uniform(0, ly, n), rng.uniform(0, 250, n)])
        return uav, gu
    return uav, scene.sample_ground_users(n, rng, height_m=(user_height_m, user_height_m))


def _best_seconds(fn, repeats: int, min_seconds: float = 0.2) -> tuple[float, float]:
    """Best of ``repeats`` timings of ``fn`` (wall, CPU) [s/call], each looping for ``min_seconds``."""
    best, best_cpu = np.inf, np.inf
    for _ in range(repeats):
        calls, t0, c0 = 0, time.perf_counter(), time.process_time()
        while True:
            fn()
            calls += 1
            elapsed = time.perf_counter() - t0
            if elapsed >= min_seconds:
                break
        best = min(best, elapsed / calls)
        best_cpu = min(best_cpu, (time.process_time() - c0) / calls)
    return best, best_cpu


def _frame(scene: Scene, n: int, rng: np.random.Generator, user_height_m: float | None) -> pd.DataFrame:
    uav, gu = _positions(scene, n, rng, user_height_m)
    gain = -free_space_path_loss_db(np.linalg.norm(uav - gu, axis=1), FREQUENCY_HZ)
    cols = ["uav_x_m", "uav_y_m", "uav_z_m", "gu_x_m", "gu_y_m", "gu_z_m"]
    df = pd.DataFrame(np.column_stack([uav, gu]), columns=cols)
    return df.assign(gain_db=gain, gu_id=np.arange(n, dtype=np.int64), scene_id=scene.scene_id)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--repeats", type=int, default=5, help="timings per measurement (best is kept)")
    parser.add_argument("--train-rows", type=int, default=20_000, help="rows per training epoch")
    parser.add_argument("--scene", default=None, help="a scene file (scene.parquet) instead of a random city")
    parser.add_argument("--user-height", type=float, default=1.5, help="with --scene: users' height [m]")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    if args.scene is None:
        scene = Scene.random(rng=np.random.default_rng(0))
    else:
        scene = read_scene(args.scene)
    height = None if args.scene is None else args.user_height
    common = {
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "scene": Path(args.scene).name if args.scene else "random",
        "buildings": len(scene.footprints),
    }
    ctx = QueryContext(scene=scene, cep_m=5.0)  # reported positions (noise flag of a robust map)
    archs = {
        "paper": CkmArchitecture(),
        "field": FieldArchitecture(),
        # the same map read through its learned grids (the field before the kriged lattice)
        "field-grids": FieldArchitecture(kriged_field=False),
        # the same map with the edge rays searched as before the material wedge (200 m, 1e-6, pec)
        "field-rays-200m": FieldArchitecture(ray_wedge="pec", ray_search_m=200.0, ray_min_power=1e-6),
        # the field map before the ray features and the CEP input, for the ratio in one run
        "field-city-only": FieldArchitecture(
            rays=False, error_input="flag", kriged_field=False, exact_average=False
        ),
        # the default map at a CEP its exact part serves: that network averaged over the error's nodes
        "field-exact-average": FieldArchitecture(),
    }
    if len(scene.footprints) > archs["paper"].max_buildings:  # the paper network cannot encode it
        del archs["paper"]
    for arch_name, arch in archs.items():  # default architectures, untrained
        ckm = Ckm(arch, kind="robust", scene_sizes_m=[scene.size_m], frequency_hz=FREQUENCY_HZ)
        if getattr(ckm.model, "kriged", False):  # read the kriged lattice, as a trained map does
            ckm.model.kriged_ready.fill_(1.0)
            if hasattr(ckm.model, "exact"):
                ckm.model.exact.kriged_ready.fill_(1.0)
        if arch_name == "field-exact-average":  # its validation users chose to serve CEP 5 with it
            ckm.model.exact_max_cep_m.fill_(ctx.cep_m)
        params = sum(p.numel() for p in ckm.model.parameters())
        for n in (15, 120, 1920, 100_000):
            uav, gu = _positions(scene, n, rng, height)
            ckm.predict_gain_db(uav, gu, ctx=ctx)  # warm-up (and scene cache)
            sec, cpu = _best_seconds(
                lambda u=uav, g=gu, c=ckm: c.predict_gain_db(u, g, ctx=ctx), args.repeats
            )
            row = {"bench": "predict_gain_db", "arch": arch_name, "rows": n, "rows_per_s": n / sec}
            row |= {"cpu_rows_per_s": n / cpu, "ms_per_call": 1e3 * sec, "cpu_ms_per_call": 1e3 * cpu}
            print(json.dumps(row | {"parameters": params, **common}))

        uav, gu = _positions(scene, 15, rng, height)
        irng = np.random.default_rng(1)
        sec, cpu = _best_seconds(
            lambda c=ckm, u=uav[0], g=gu, r=irng: gain_interval(
                c, u, g, scene, cep_m=5.0, convention="paper", k=32, rng=r
            ),
            args.repeats,
        )
        row = {"bench": "gain_interval", "arch": arch_name, "users": 15, "k": 32}
        print(json.dumps(row | {"ms_per_call": 1e3 * sec, "cpu_ms_per_call": 1e3 * cpu, **common}))

    train_df, val_df = _frame(scene, args.train_rows, rng, height), _frame(scene, 2048, rng, height)
    for arch_name in [a for a in archs if a in ("paper", "field")]:  # the trainable names
        for kind in ("robust", "plain"):
            cfg = CkmTrainConfig(kind=kind, epochs=2, patience=5, arch=arch_name)
            c0 = time.process_time()
            _, log = train_ckm(
                train_df, val_df, {scene.scene_id: scene}, cfg, seed=0, frequency_hz=FREQUENCY_HZ
            )
            cpu = (time.process_time() - c0) / len(log)
            sec = float(log["seconds"].min())  # one epoch, including its two validation passes
            row = {"bench": "train_ckm", "arch": arch_name, "kind": kind, "rows_per_epoch": len(train_df)}
            row |= {"val_rows": len(val_df), "samples_per_s": len(train_df) / sec}
            row |= {"cpu_samples_per_s": len(train_df) / cpu, "batch_size": cfg.batch_size}
            print(json.dumps(row | common))


if __name__ == "__main__":
    main()
