"""What every stage shares: parameter resolution, output checks, progress bars, error reporting."""

from __future__ import annotations

import functools
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from ckmtool.artifacts import ArtifactError
from ckmtool.config import ConfigError, read_params_file, resolve

# ------------------------------------------------------------------------------------------ options
ParamsOpt = Annotated[
    Path,
    typer.Option("--params", help="Parameter file (YAML, sections base/<stage>/profiles).", dir_okay=False),
]
ProfileOpt = Annotated[
    str | None,
    typer.Option("--profile", help="Overlay a profile from params.yaml (e.g. 'small' for demo/CI)."),
]
OutOpt = Annotated[Path, typer.Option("--out", help="Artifacts root folder; the stage writes a sub-folder.")]
SeedOpt = Annotated[int | None, typer.Option("--seed", help="Master seed (base.seed).")]


def load_params(params_path: Path, section: str, *, profile: str | None, overrides: dict):
    """Typed ``(base, stage)`` parameters and the raw merged dict for provenance."""
    raw = read_params_file(params_path)
    return resolve(raw, section, profile=profile, overrides=overrides)


def stream_rng(seed: int, stream: int) -> np.random.Generator:
    """Independent generator number ``stream`` of a master seed (no hidden global state)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(stream,)))


def ensure_writable(folder: Path) -> Path:
    """Create ``folder`` and check that files can be written there, before any long work."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".probe")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OSError(f"output folder {folder} is not writable ({exc.strerror or exc})") from None
    return folder


@contextmanager
def progress_bar(description: str, total: int) -> Iterator[Callable[[int, int], None]]:
    """A rich progress bar; yields ``update(done, total)`` for the library's progress callbacks."""
    with progress_bars((description, total)) as (update,):
        yield update


@contextmanager
def progress_bars(*tasks: tuple[str, int]) -> Iterator[list[Callable[[int, int], None]]]:
    """Several bars in one rich display (one live display at a time); yields one ``update`` per task."""
    disable = os.environ.get("CKMTOOL_NO_PROGRESS") == "1"
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    with Progress(*columns, transient=False, disable=disable) as progress:
        updates = []
        for description, total in tasks:
            task = progress.add_task(description, total=total)

            def update(done: int, new_total: int | None = None, task=task, total=total) -> None:
                progress.update(task, completed=done, total=new_total or total)

            updates.append(update)
        yield updates


def report_errors(func):
    """Turn expected failures into one ``error: ...`` line on stderr and exit code 2."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except (ConfigError, ArtifactError, ValueError, FileNotFoundError, OSError) as exc:
            message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            typer.echo(f"error: {message}", err=True)
            raise typer.Exit(code=2) from None

    return wrapper


def scene_path_for(data_path: Path) -> Path:
    """``pathloss<suffix>.parquet`` -> ``scene<suffix>.parquet`` in the same folder."""
    name = data_path.name
    suffix = name[len("pathloss") :] if name.startswith("pathloss") else ".parquet"
    return data_path.with_name("scene" + suffix)


def load_dataset(data_path: Path, scene_path: Path | None = None):
    """A ``pathloss`` table and the scene it was simulated in; refuses a mismatched pair."""
    from ckmtool.artifacts import read_scene, read_table

    df, meta = read_table(data_path, schema="pathloss")
    scene_path = scene_path or scene_path_for(data_path)
    scene = read_scene(scene_path)
    ids = set(df["scene_id"].unique())
    if ids != {scene.scene_id}:
        raise ArtifactError(
            f"{data_path} was simulated in scene(s) {sorted(ids)}, but {scene_path} is scene {scene.scene_id}"
        )
    if len(df) == 0:
        raise ArtifactError(f"{data_path} has no rows")
    return df, scene, meta
