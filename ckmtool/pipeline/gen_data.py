"""Step ``gen-data``: simulate the measurement campaign in the world channel model.

Writes ``data/scene.parquet`` and ``data/pathloss.parquet`` and, with ``gen_data.damaged``, the
``_damaged`` pair (see :class:`~ckmtool.layout.ArtifactLayout`), as one set: the folder is
filled aside and swapped in (the tables share one ``run_id``; a run without ``--damaged`` removes an
older damaged pair). Other files in ``data/`` are kept.

``gen_data.backend: sionna`` relabels the rows with Sionna RT's traced path gain
(:func:`ckmtool.datagen.with_traced_gain`); the traces are cached in ``<out>/cache/sionna/`` (keyed
by scene, pairs and solver settings), so a rerun traces nothing again.
"""

from __future__ import annotations

from pathlib import Path

from ckmtool.artifacts import atomic_folder, provenance, run_id, staged, write_table
from ckmtool.config import BaseParams, GenDataParams, to_dict
from ckmtool.datagen import collect_pathloss, with_traced_gain
from ckmtool.layout import DAMAGED_SUFFIX, ArtifactLayout
from ckmtool.pipeline import support
from ckmtool.pipeline.inputs import build_scene
from ckmtool.pipeline.support import (
    Progress,
    Stream,
    ensure_writable,
    one_bar,
    sionna_source,
    sionna_trace,
    stream_rng,
)
from ckmtool.scene import write_scene

STAGE = "gen-data"
DAMAGED_GU_ID_OFFSET = 10_000_000
"""Added to the user ids of the damaged-city campaign (they are other users)."""


BYTES_PER_ROW = 512
"""Peak memory per pathloss row while simulating (17 float64/int64 columns, the chunks of the terms
and the concatenation copies), a conservative estimate. [byte]"""


def check_memory(rows: int, available_bytes: int | None = None) -> None:
    """Refuse a campaign whose tables would not fit in memory, before any work (one clear line)."""
    what = f"gen_data: {rows:,} pathloss rows (gen_data.n_uav_positions x users_per_batch)"
    support.check_memory(rows * BYTES_PER_ROW, what, available_bytes)


def run(
    base: BaseParams,
    params: GenDataParams,
    layout: ArtifactLayout | Path,
    *,
    progress: Progress | None = None,
) -> dict[str, Path]:
    """Simulate and write the data set(s); returns the written paths by name.

    Names: ``scene``, ``pathloss`` and, with ``params.damaged``, ``scene_damaged``, ``pathloss_damaged``.
    """
    layout = ArtifactLayout.of(layout)
    layout.output(layout.data_dir, key="gen-data output folder")  # before any work
    ensure_writable(layout.root)
    if params.backend == "sionna":
        from ckmtool.channel import sionna_backend

        sionna_backend.require()  # before any work: one clear line when Sionna RT is missing
    scene = build_scene(base)
    all_params = {"base": to_dict(base), "gen_data": to_dict(params)}
    inputs = [base.scenario.scene_file] if base.scenario.scene_file else []
    jobs = [(False, scene, params.n_uav_positions, Stream.CAMPAIGN, 0)]
    if params.damaged:
        damaged = scene.damaged(params.damaged_fraction, stream_rng(base.seed, Stream.DAMAGE))
        jobs.append(
            (True, damaged, params.damaged_n_uav_positions, Stream.DAMAGED_CAMPAIGN, DAMAGED_GU_ID_OFFSET)
        )
    check_memory(sum(n_pos for _, _, n_pos, _, _ in jobs) * params.users_per_batch)
    results, traced_source = [], None
    for is_damaged, sc, n_pos, stream, offset in jobs:
        rows = n_pos * params.users_per_batch
        label = "simulating channel" + (" (damaged city)" if is_damaged else "")
        with one_bar(progress, label, rows) as update:
            df = collect_pathloss(
                sc,
                n_uav_positions=n_pos,
                trajectory_steps=params.trajectory_steps,
                users_per_batch=params.users_per_batch,
                scenario=base.scenario,
                kinematics=base.kinematics,
                radio=base.radio,
                channel=base.channel,
                channel_params=base.channel_model,
                rng=stream_rng(base.seed, stream),
                gu_id_offset=offset,
                on_progress=update,
            )
        if params.backend == "sionna":
            source = None
            if params.sionna_trace_source and base.scenario.scene_file and not is_damaged:
                source = traced_source = sionna_source(base.scenario.scene_file)
            df = _relabel_sionna(df, sc, base, params, layout, progress, damaged=is_damaged, source=source)
        results.append((is_damaged, sc, df))
    meta = provenance(stage=STAGE, schema="pathloss", params=all_params, seed=base.seed, inputs=inputs)
    meta["backend"] = _backend_meta(base, params)
    if traced_source is not None:  # the city traced from its own meshes, the damaged city from its prisms
        meta["backend"]["traced_source"] = {
            "scene": traced_source.scene,
            "offset_m": list(traced_source.offset_m),
        }
    meta["run_id"] = run_id(meta, [f for _, sc, df in results for f in (sc.to_frame(), df)])
    written: dict[str, Path] = {}
    # Everything is computed before the first write, so a failure above leaves no artifact.
    target = layout.data_dir
    with atomic_folder(target, owned=lambda name: name in layout.data_file_names) as tmp:
        for is_damaged, sc, df in results:
            suffix = DAMAGED_SUFFIX if is_damaged else ""
            scene_path, data_path = layout.scene(is_damaged), layout.pathloss(is_damaged)
            write_scene(sc, staged(scene_path, tmp, target), meta=meta)
            write_table(
                df, staged(data_path, tmp, target), schema="pathloss", meta={**meta, "scene": sc.metadata()}
            )
            written[f"scene{suffix}"], written[f"pathloss{suffix}"] = scene_path, data_path
    return written


def _sionna_setup(base: BaseParams, params: GenDataParams):
    """``(ground ITU name, SionnaSettings)``: the solver settings with the walls of ``base.channel_model``."""
    import dataclasses

    from ckmtool.channel import sionna_backend

    ground, walls = sionna_backend.itu_materials(base.channel_model)
    return ground, dataclasses.replace(params.sionna_settings(), wall_material=walls)


def _backend_meta(base: BaseParams, params: GenDataParams) -> dict:
    """Who labelled the rows (provenance ``backend``): the embedded world, or Sionna RT and its settings."""
    if params.backend != "sionna":
        return {"name": "embedded"}
    import dataclasses

    from ckmtool.channel import sionna_backend

    ground, settings = _sionna_setup(base, params)
    return {
        "name": "sionna-rt",
        "sionna_version": sionna_backend.SIONNA_VERSION,
        **dataclasses.asdict(settings),
        "ground": ground,
        "plants": "not traced (Sionna RT has no foliage): the world's vegetation_db is added",
    }


def _relabel_sionna(
    df,
    scene,
    base: BaseParams,
    params: GenDataParams,
    layout: ArtifactLayout,
    progress,
    *,
    damaged,
    source=None,
):
    """``df`` relabelled by Sionna RT (one source per UAV position, cached traces; ``source``: the
    Sionna scene the scene was imported from, traced instead of its prisms)."""
    import numpy as np

    from ckmtool.schemas import GU_COLUMNS, UAV_COLUMNS

    ground, settings = _sionna_setup(base, params)
    uav, gu = df[list(UAV_COLUMNS)].to_numpy(), df[list(GU_COLUMNS)].to_numpy()
    n_sources = len(np.unique(uav, axis=0))
    label = "Sionna RT: UAV positions" + (" (damaged city)" if damaged else "")
    with one_bar(progress, label, n_sources) as update:
        traced = sionna_trace(
            base,
            scene,
            uav,
            gu,
            ground=ground,
            settings=settings,
            cache_dir=layout.sionna_cache_dir,
            progress=lambda done, _total: update(done),
            source=source,
        )
    return with_traced_gain(df, traced["gain_db"].to_numpy(), cap_db=base.channel_model.max_diffraction_db)
