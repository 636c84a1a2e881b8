"""Throughput of the UAV mission environment: environment steps per second per knowledge variant.

For each variant (oracle, los, ckm, pec, os) it times random-action roll-outs of

* ``UavCommEnv`` (1 environment),
* ``UavCommVecEnv`` (8 missions batched: one world call and one CKM call per step),
* SB3 ``DummyVecEnv`` of 8 ``UavCommEnv`` (the unbatched reference),

and prints one JSON line each. CKM variants use an untrained CKM of each architecture of ``--archs``
(``paper``: the residual MLP; ``field``: city features + learned grids, the default; the cost of a
forward pass does not depend on the weights) that predicts no link anywhere, so every user stays
active and every step evaluates all pairs: the environment only queries users with payload left, and
a policy that serves users makes later steps cheaper.

    .venv/bin/python benchmarks/env_step.py [--steps 200] [--cep 5] [--torch-threads 1] [--archs paper,field]

``--scene scene.parquet`` flies an imported city instead (e.g. ``ckmtool import-scene sionna:munich``),
with ``--user-height`` (street level: 1.5) and ``--double-walls`` (the ``city`` profile's world).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np


def _ckm_for(kind: str, arch: str, scene, frequency_hz: float):
    from ckmtool.ckm.field import FieldArchitecture
    from ckmtool.ckm.model import Ckm, CkmArchitecture

    # label mean -300 dB: the map predicts no link anywhere, so no user is ever served and every step
    # evaluates all users (x k samples for pec): the worst case, independent of the random actions.
    shape = {"paper": CkmArchitecture(), "field": FieldArchitecture()}[arch]
    return Ckm(
        shape, kind=kind, label_mean_db=-300.0, scene_sizes_m=[scene.size_m], frequency_hz=frequency_hz
    )


def _time(step, reset, n_envs: int, steps: int, rng: np.random.Generator) -> float:
    reset()
    for _ in range(5):  # warm-up: shadowing table, scene encoding, allocator
        step(rng.uniform(-1, 1, (n_envs, 4)).astype(np.float32))
    start = time.perf_counter()
    for _ in range(steps):
        step(rng.uniform(-1, 1, (n_envs, 4)).astype(np.float32))
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--steps", type=int, default=200, help="timed steps per case (vector steps for N > 1)"
    )
    parser.add_argument("--cep", type=float, default=5.0, help="CEP of the reported positions [m]")
    parser.add_argument("--n-envs", type=int, default=8, help="missions of the vectorised cases")
    parser.add_argument("--torch-threads", type=int, default=1)
    parser.add_argument("--variants", default="oracle,los,ckm,pec,os")
    parser.add_argument("--archs", default="paper,field", help="CKM architectures of the map variants")
    parser.add_argument(
        "--scene", default=None, help="a scene file (scene.parquet); default the default city"
    )
    parser.add_argument(
        "--user-height", type=float, default=None, help="users' height [m] (default the scenario's)"
    )
    parser.add_argument("--double-walls", action="store_true", help="the world's two-wall rays on")
    args = parser.parse_args()

    import torch
    from stable_baselines3.common.vec_env import DummyVecEnv

    from ckmtool.env import UavCommEnv, UavCommVecEnv
    from ckmtool.env.core import make_config
    from ckmtool.knowledge import required_ckm_kind

    torch.set_num_threads(args.torch_threads)
    import dataclasses

    from ckmtool.channel.params import ChannelOptions
    from ckmtool.config import Scenario
    from ckmtool.scene import read_scene

    where = {}
    if args.scene is not None:
        scene = read_scene(args.scene)
        scenario = dataclasses.replace(Scenario(), size_m=tuple(float(v) for v in scene.size_m))
        if args.user_height is not None:
            scenario = dataclasses.replace(scenario, user_height_m=(args.user_height, args.user_height))
        where = {"scene": scene, "scenario": scenario}
    if args.double_walls:
        where["channel_options"] = ChannelOptions(double_wall_reflections=True)
    default = make_config("oracle", **where)  # the city and radio every case flies in
    runs = []
    for knowledge in args.variants.split(","):
        kind = required_ckm_kind(knowledge)
        for arch in args.archs.split(",") if kind is not None else [None]:
            runs.append((knowledge, kind, arch))
    for knowledge, kind, arch in runs:
        kw = {"knowledge": knowledge, "cep_m": args.cep, **where}
        if kind is not None:
            kw["ckm"] = _ckm_for(kind, arch, default.scene, default.radio.frequency_hz)
        cases = []
        env = UavCommEnv(**kw)

        def single_step(a, env=env):
            _, _, terminated, truncated, _ = env.step(a[0])
            if terminated or truncated:
                env.reset()

        cases.append(("UavCommEnv", 1, single_step, lambda env=env: env.reset(seed=0)))
        vec = UavCommVecEnv(args.n_envs, **kw)
        cases.append(("UavCommVecEnv", args.n_envs, vec.step, vec.reset))
        dummy = DummyVecEnv([lambda kw=kw: UavCommEnv(**kw)] * args.n_envs)
        cases.append(("DummyVecEnv", args.n_envs, dummy.step, dummy.reset))
        for impl, n_envs, step, reset in cases:
            seconds = _time(step, reset, n_envs, args.steps, np.random.default_rng(0))
            rate = n_envs * args.steps / seconds
            row = {
                "benchmark": "env_step",
                "knowledge": knowledge,
                "arch": arch,
                "impl": impl,
                "n_envs": n_envs,
                "cep_m": args.cep,
                "uncertainty_k": 16 if knowledge == "pec" else None,
                "scene": Path(args.scene).name if args.scene else "default",
                "steps": args.steps,
                "env_steps_per_s": round(rate, 1),
                "ms_per_env_step": round(1e3 / rate, 3),
                "torch_threads": args.torch_threads,
                "cpu_count": os.cpu_count(),
                "machine": platform.machine(),
            }
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
