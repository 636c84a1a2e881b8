"""Reading a step's inputs, with the checks that they belong together (scene, data set, CKM)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ckmtool.artifacts import ArtifactError, check_one_run, read_meta, read_row_count, read_table
from ckmtool.channel import World
from ckmtool.config import BaseParams, ConfigError, build
from ckmtool.layout import ArtifactLayout, scene_path_for
from ckmtool.pipeline.support import Stream, check_memory, stream_rng
from ckmtool.scene import Scene, read_scene
from ckmtool.schemas import GU_COLUMNS, UAV_COLUMNS

LOAD_BYTES_PER_ROW = 1024
"""Peak memory per pathloss row while a step reads and prepares a data set (the Arrow table, its
pandas copy, the split copies and the model features of the row), a conservative estimate. [byte]"""


def check_pathloss_physics(df, scene: Scene, source) -> None:
    """Refuse a pathloss table with physically impossible rows, naming the column and the first row.

    A passive channel has a gain below 0 dB (free-space loss alone is 38 dB at 1 m and 2 GHz), and
    every UAV and user position lies inside the scene's cuboid ``[0, Lx] x [0, Ly] x [0, Lz]``.
    NaN and infinite values are refused by :func:`ckmtool.artifacts.read_table` already.
    """
    gain = df["gain_db"].to_numpy()
    bad = np.flatnonzero(gain > 0.0)
    if bad.size:
        row = int(bad[0])
        raise ArtifactError(
            f"{source}: column gain_db row {row} is {gain[row]:+g} dB ({bad.size} row(s) above 0 dB): "
            "a passive channel cannot gain power"
        )
    tol = 1e-6  # [m] float round-off of positions written as float64
    for columns in (UAV_COLUMNS, GU_COLUMNS):
        for column, extent in zip(columns, scene.size_m, strict=True):
            x = df[column].to_numpy()
            bad = np.flatnonzero((x < -tol) | (x > extent + tol))
            if bad.size:
                row = int(bad[0])
                raise ArtifactError(
                    f"{source}: column {column} row {row} is {x[row]:g} m, outside the scene "
                    f"[0, {extent:g}] m ({bad.size} row(s))"
                )


def load_dataset(data_path: Path, scene_path: Path | None = None, *, base: BaseParams | None = None):
    """A ``pathloss`` table and the scene it was simulated in; refuses a mismatched pair (another
    scene, or, for the scene beside the data, another gen-data run), a table
    too large for the memory, physically impossible rows (:func:`check_pathloss_physics`) and, given
    ``base``, a table of another master seed (:func:`check_data_seed`) and a scene the mission cannot
    fly in (:func:`check_scene_fits`).

    Returns ``(df, scene, meta)``.
    """
    rows = read_row_count(data_path)
    check_memory(rows * LOAD_BYTES_PER_ROW, f"{data_path}: {rows:,} rows")
    df, meta = read_table(data_path, schema="pathloss")
    if base is not None:
        check_data_seed(meta, base, data_path)
    beside = scene_path is None  # the pair gen-data wrote; a scene given explicitly may come from elsewhere
    scene_path = scene_path or scene_path_for(data_path)
    scene = read_scene(scene_path)
    if base is not None:
        check_scene_fits(scene, base, scene_path)
    ids = set(df["scene_id"].unique())
    if ids != {scene.scene_id}:
        seeds = (meta.get("seed"), read_meta(scene_path).get("seed"))
        named = f" (data: base.seed {seeds[0]}; scene: base.seed {seeds[1]})" if None not in seeds else ""
        raise ArtifactError(
            f"{data_path} was simulated in scene(s) {sorted(ids)}, but {scene_path} is scene "
            f"{scene.scene_id}{named}"
        )
    if beside:
        check_one_run({data_path: meta, scene_path: read_meta(scene_path)}, stage="gen-data")
    if len(df) == 0:
        raise ArtifactError(f"{data_path} has no rows")
    check_pathloss_physics(df, scene, data_path)
    return df, scene, meta


def check_data_seed(meta: dict, base: BaseParams, data_path) -> None:
    """Refuse a data set that gen-data simulated with another master seed than the run's
    ``base.seed`` (``meta``: the table's provenance), in one line naming both seeds: its city,
    campaign and user split are not the run's (e.g. ``gen-data --seed 7``, then ``train-ckm``
    without it)."""
    recorded = meta.get("seed")
    if isinstance(recorded, int) and recorded != base.seed:
        other = "another campaign" if base.scenario.scene_file else "another city"
        raise ConfigError(
            f"{data_path} was generated with base.seed {recorded} ({other}), but this run has "
            f"base.seed {base.seed}: run it with --seed {recorded} (a training seed is --train-seed), "
            f"or generate the data again with --seed {base.seed}"
        )


def check_scene_fits(scene: Scene, base: BaseParams, source) -> Scene:
    """``scene`` when the mission can fly in it, else a :class:`ConfigError` naming ``source``.

    The scene must have the mission's extent (``base.scenario.size_m``), and every building must be
    lower than the UAV's minimum altitude ``base.scenario.altitude_m[0]``: the UAV flies and its home
    lies at that altitude or above, so a taller building would hold UAV positions (and perhaps home).
    """
    if tuple(scene.size_m) != tuple(base.scenario.size_m):
        raise ConfigError(
            f"scene file {source} has size_m {list(scene.size_m)}, "
            f"but base.scenario.size_m is {list(base.scenario.size_m)}"
        )
    h_min = base.scenario.altitude_m[0]
    tall = np.flatnonzero(scene.tops_m >= h_min)
    if tall.size:
        row = int(tall[0])
        raise ConfigError(
            f"{source}: buildings row {row} is {scene.tops_m[row]:g} m tall, not below the UAV's "
            f"minimum altitude base.scenario.altitude_m[0] = {h_min:g} m (UAV positions would lie inside it)"
        )
    return scene


def dataset_base(meta: dict, data_path: Path) -> BaseParams:
    """The ``base`` parameters a data set was simulated with (its provenance, written by gen-data)."""
    recorded = (meta.get("params") or {}).get("base")
    if not isinstance(recorded, dict):
        raise ArtifactError(f"{data_path}: its provenance records no base parameters (not from gen-data?)")
    return build(BaseParams, recorded, "base")


def dataset_world(meta: dict, scene: Scene, data_path: Path) -> tuple[World, BaseParams]:
    """The world model a data set was simulated in: its scene, radio, channel switches and constants.

    Returns ``(world, base)``, ``base`` the recorded :class:`~ckmtool.config.BaseParams` (e.g. the
    users' height range ``base.scenario.user_height_m``).
    """
    base = dataset_base(meta, data_path)
    return World.from_config(scene, base.radio, base.channel, base.channel_model), base


def build_scene(base: BaseParams) -> Scene:
    """The scene a run uses: the user's scene file, or a random city drawn from ``base.seed``."""
    if base.scenario.scene_file:
        scene = Scene.from_file(base.scenario.scene_file)
        return check_scene_fits(scene, base, base.scenario.scene_file)
    return Scene.random(base.scene, stream_rng(base.seed, Stream.SCENE))


def mission_scene(base: BaseParams, layout: ArtifactLayout | Path):
    """The city of the mission: the one gen-data simulated (and the CKMs learnt), else the random one."""
    path = ArtifactLayout.of(layout).scene()
    return check_scene_fits(read_scene(path), base, path) if path.exists() else build_scene(base)
