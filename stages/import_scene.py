"""Command ``import-scene``: a real city as a scene file (not a DVC stage of the paper's pipeline).

Input: a GeoJSON FeatureCollection of building footprints, a Sionna RT scene's XML, or
``sionna:<name>`` (a scene shipped with the installed ``sionna-rt``: munich, etoile, florence,
san_francisco, simple_street_canyon, ...). Output: ``--out`` (``.parquet`` or ``.yaml``), the scene
file ``gen-data --scene`` takes. Rules (crop, holes, overlaps, approximations): :mod:`ckmtool.scene_import`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from stages.common import echo_written, progress_bars, split_list, stage


@stage(artifacts=None)
def command(
    source: Annotated[
        str, typer.Argument(help="GeoJSON file (.geojson/.json), a Sionna scene .xml, or sionna:<name>.")
    ],
    out: Annotated[
        Path, typer.Option("--out", help="Scene file to write (.parquet or .yaml).", dir_okay=False)
    ],
    crop: Annotated[
        str | None,
        typer.Option(
            help="Crop window x0,y0,x1,y1 in the source's metric frame [m]; it becomes the scene "
            "[0, x1-x0] x [0, y1-y0]. Default: all buildings."
        ),
    ] = None,
    size_z: Annotated[float, typer.Option("--size-z", help="Height of the scene's cuboid. [m]")] = 750.0,
    seed: Annotated[int, typer.Option(help="Seed of the scene's shadowing field.")] = 0,
    crs: Annotated[
        str, typer.Option(help="GeoJSON coordinates: wgs84 (lon/lat, RFC 7946) or metres.")
    ] = "wgs84",
    storey: Annotated[float, typer.Option(help="Height per building:levels in GeoJSON. [m]")] = 3.0,
    default_height: Annotated[
        float | None, typer.Option(help="Height of GeoJSON footprints without one (default: dropped). [m]")
    ] = None,
    roof: Annotated[
        str,
        typer.Option(
            help="Sionna meshes' roofs: levels (the roof faces cut into levels of --roof-band from "
            "the top, one prism per level at its highest point) or highest (one prism per building, "
            "at its highest point)."
        ),
    ] = "levels",
    roof_band: Annotated[
        float | None,
        typer.Option(
            "--roof-band",
            help="Height band of one roof level with --roof levels: no prism stands more than this "
            "above the sloped roof it replaces (default: ckmtool.scene_import.LEVEL_BAND_M). [m]",
        ),
    ] = None,
) -> None:
    """Import a real city (GeoJSON footprints or a Sionna RT scene) as a scene file for gen-data --scene."""
    from ckmtool.pipeline import import_scene

    window = split_list(crop, float) if crop is not None else None
    written, report = import_scene.run(
        source,
        out,
        progress=progress_bars,
        crop=window,
        size_z_m=size_z,
        seed=seed,
        crs=crs,
        storey_m=storey,
        default_height_m=default_height,
        roof=roof,
        **({} if roof_band is None else {"band_m": roof_band}),
    )
    typer.echo(report.summary())
    for note in report.notes:
        typer.echo(f"note: {note}")
    echo_written(written)
    x0, y0, x1, y1 = report.crop_m
    typer.echo(
        f"use it: --profile city --set base.scenario.scene_file={out} "
        f"--set 'base.scenario.size_m=[{x1 - x0:g},{y1 - y0:g},{size_z:g}]'"
    )
