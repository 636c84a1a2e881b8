"""Throughput of the CKM: ``predict_gain_db`` rows/s per batch size, ``gain_interval`` and training.

Prints one JSON object per line. Uses a random city (``Scene.random``), an untrained CKM of the
default size and synthetic labels (FSPL), so it needs no artifacts::

    python benchmarks/ckm_inference.py [--threads 1] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np
import pandas as pd
import torch

from ckmtool.ckm import Ckm, CkmTrainConfig, gain_interval, train_ckm
from ckmtool.knowledge import QueryContext
from ckmtool.scene import Scene
from ckmtool.units import free_space_path_loss_db


def _positions(scene: Scene, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    lx, ly, _ = scene.size_m
    uav = np.column_stack([rng.uniform(0, lx, n), rng.uniform(0, ly, n), rng.uniform(250, 750, n)])
    gu = np.column_stack([rng.uniform(0, lx, n), rng.uniform(0, ly, n), rng.uniform(0, 250, n)])
    return uav, gu


def _best_seconds(fn, repeats: int, min_seconds: float = 0.2) -> float:
    """Best of ``repeats`` timings of ``fn``, each looping until ``min_seconds`` have passed."""
    best = np.inf
    for _ in range(repeats):
        calls, t0 = 0, time.perf_counter()
        while True:
            fn()
            calls += 1
            elapsed = time.perf_counter() - t0
            if elapsed >= min_seconds:
                break
        best = min(best, elapsed / calls)
    return best


def _frame(scene: Scene, n: int, rng: np.random.Generator) -> pd.DataFrame:
    uav, gu = _positions(scene, n, rng)
    gain = -free_space_path_loss_db(np.linalg.norm(uav - gu, axis=1), 2e9)
    cols = ["uav_x_m", "uav_y_m", "uav_z_m", "gu_x_m", "gu_y_m", "gu_z_m"]
    df = pd.DataFrame(np.column_stack([uav, gu]), columns=cols)
    return df.assign(gain_db=gain, gu_id=np.arange(n, dtype=np.int64), scene_id=scene.scene_id)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--repeats", type=int, default=5, help="timings per measurement (best is kept)")
    parser.add_argument("--train-rows", type=int, default=20_000, help="rows per training epoch")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    scene = Scene.random(rng=np.random.default_rng(0))
    ckm = Ckm()  # default architecture, untrained
    common = {
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
    }
    params = sum(p.numel() for p in ckm.model.parameters())
    ctx = QueryContext(scene=scene, cep_m=5.0)  # reported positions (noise flag of a robust map)

    for n in (15, 120, 1920, 100_000):
        uav, gu = _positions(scene, n, rng)
        ckm.predict_gain_db(uav, gu, ctx=ctx)  # warm-up (and scene-encoding cache)
        sec = _best_seconds(lambda u=uav, g=gu: ckm.predict_gain_db(u, g, ctx=ctx), args.repeats)
        print(
            json.dumps(
                {
                    "bench": "predict_gain_db",
                    "rows": n,
                    "rows_per_s": n / sec,
                    "ms_per_call": 1e3 * sec,
                    "parameters": params,
                    **common,
                }
            )
        )

    uav, gu = _positions(scene, 15, rng)
    irng = np.random.default_rng(1)
    sec = _best_seconds(
        lambda: gain_interval(ckm, uav[0], gu, scene, cep_m=5.0, convention="paper", k=32, rng=irng),
        args.repeats,
    )
    print(json.dumps({"bench": "gain_interval", "users": 15, "k": 32, "ms_per_call": 1e3 * sec, **common}))

    train_df, val_df = _frame(scene, args.train_rows, rng), _frame(scene, 2048, rng)
    for kind in ("robust", "plain"):
        cfg = CkmTrainConfig(kind=kind, epochs=2, patience=5)
        _, log = train_ckm(train_df, val_df, {scene.scene_id: scene}, cfg, seed=0)
        sec = float(log["seconds"].min())  # one epoch, including its two validation passes
        print(
            json.dumps(
                {
                    "bench": "train_ckm",
                    "kind": kind,
                    "rows_per_epoch": len(train_df),
                    "val_rows": len(val_df),
                    "samples_per_s": len(train_df) / sec,
                    "batch_size": cfg.batch_size,
                    **common,
                }
            )
        )


if __name__ == "__main__":
    main()
