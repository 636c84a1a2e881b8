"""Step ``validate-world``: the embedded world model against Sionna RT (:mod:`ckmtool.world_validation`).

Writes ``validate_world/pairs.parquet`` (schema ``world_validation``), ``summary.md`` (the README
table), ``comparison.png`` and ``worst_pairs.png`` (each city with its worst NLoS pairs drawn); Sionna traces are cached in ``validate_world/cache/`` (keyed by scene,
pairs and settings), so a rerun recomputes only the embedded worlds.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd

from ckmtool.artifacts import atomic_write_bytes, provenance, write_table
from ckmtool.channel import World
from ckmtool.config import BaseParams, to_dict
from ckmtool.layout import ArtifactLayout
from ckmtool.pipeline.support import (
    Progress,
    Stream,
    ensure_writable,
    one_bar,
    sionna_source,
    sionna_trace,
    stream_rng,
)
from ckmtool.scene import Scene
from ckmtool.world_validation import (
    ValidateWorldParams,
    compare,
    draw_pairs,
    figure,
    markdown_table,
    summary,
    worst_pairs_figure,
)

STAGE = "validate-world"


def run(
    base: BaseParams,
    params: ValidateWorldParams,
    layout: ArtifactLayout | Path,
    *,
    progress: Progress | None = None,
):
    """Trace, compare and write; returns the written paths by name."""
    from ckmtool.channel import sionna_backend
    from ckmtool.world_validation import settings_of

    layout = ArtifactLayout.of(layout)
    out = layout.output(layout.validate_world_dir, key="validate-world output folder")
    ensure_writable(layout.root)
    ground, walls = sionna_backend.itu_materials(base.channel_model)
    settings = dataclasses.replace(settings_of(params), wall_material=walls)
    rng = stream_rng(base.seed, Stream.VALIDATE_WORLD)
    scene_params = dataclasses.replace(base.scene, n_plants=0)  # Sionna has no foliage
    # base.channel's switches, without the two that Sionna cannot trace (off in both worlds)
    traceable = dataclasses.replace(base.channel, shadowing=False, vegetation=False)
    default = {k: v for k, v in dataclasses.asdict(traceable).items() if k not in ("shadowing", "vegetation")}
    options = dataclasses.replace(traceable, **params.option_switches())
    frames, drawn = [], []
    files = list(params.scene_files)
    scenes = [_without_plants(Scene.from_file(p)) for p in files]  # read (and checked) before tracing
    sources = [sionna_source(p) if params.trace_source else None for p in files]
    n_cities = len(scenes) if files else params.n_cities
    with one_bar(progress, "Sionna RT: UAV positions", n_cities * params.n_uavs) as update:
        for city in range(n_cities):
            scene = scenes[city] if files else Scene.random(scene_params, rng)
            f, constants = base.radio.frequency_hz, base.channel_model
            worlds = {
                "default": World(scene, f, traceable, constants),
                "options": World(scene, f, options, constants),
            }
            uav, gu = draw_pairs(scene, params, base.scenario.altitude_m, rng, worlds["default"])
            done = city * params.n_uavs
            traced = sionna_trace(
                base,
                scene,
                uav,
                gu,
                ground=ground,
                settings=settings,
                cache_dir=out / "cache",
                progress=lambda k, _n, done=done: update(done + k),
                source=sources[city] if files else None,
            )
            frames.append(compare(scene, uav, gu, traced, worlds, city))
            drawn.append(scene)
    table = pd.concat(frames, ignore_index=True)
    stats = summary(table)
    meta = provenance(
        stage=STAGE,
        schema="world_validation",
        seed=base.seed,
        params={"base": to_dict(base), "validate_world": to_dict(params)},
    )
    meta["sionna"] = {
        "version": sionna_backend.SIONNA_VERSION,
        **dataclasses.asdict(settings),
        "ground": ground,
    }
    written = {"pairs": write_table(table, out / "pairs.parquet", schema="world_validation", meta=meta)}
    text = markdown_table(stats, params.option_switches(), default) + "\n"
    written["summary"] = atomic_write_bytes(out / "summary.md", lambda tmp: tmp.write_text(text))
    written["figure"] = atomic_write_bytes(out / "comparison.png", lambda tmp: figure(table, tmp))
    written["worst_pairs"] = atomic_write_bytes(
        out / "worst_pairs.png", lambda tmp: worst_pairs_figure(drawn, table, tmp)
    )
    return written


def _without_plants(scene: Scene) -> Scene:
    """``scene`` without its plants (Sionna RT has no foliage), buildings unchanged."""
    if not len(scene.plants):
        return scene
    buildings = scene.buildings if scene.is_boxes else scene.to_dict()["buildings"]
    return scene.with_buildings(buildings, plants=np.zeros((0, 5)))
