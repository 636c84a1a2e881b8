"""Parquet artifacts: schemas, provenance metadata and atomic writes.

Every table written by a stage carries key-value metadata under the key ``ckmtool``: a JSON object
with the ckmtool version, the git commit (if known), the stage, the schema name, the full
parameters, the seed and SHA-256 hashes of the stage's input files. Tables are written to a
temporary file in the destination folder and renamed into place, so a failed or interrupted stage
never leaves a half-written artifact.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import tempfile
from collections.abc import Iterable
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from ckmtool import __version__
from ckmtool.errors import UserError
from ckmtool.schemas import stage_schema

META_KEY = b"ckmtool"


class ArtifactError(UserError):
    """An artifact is missing, foreign, corrupt or has the wrong schema."""


# ------------------------------------------------------------------------------------------ schemas
def table_schema(name: str) -> tuple[pa.Schema, frozenset[str]]:
    """The Arrow schema of table ``name`` (:mod:`ckmtool.schemas`) and its columns where NaN / inf is legitimate."""
    try:
        found = stage_schema(name)
    except KeyError:
        raise ArtifactError(f"unknown table schema {name!r}") from None
    return found.schema, found.nonfinite_ok


# ------------------------------------------------------------------------------------------ provenance
def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def git_commit() -> str | None:
    """Commit of the ckmtool source tree, if it is a git checkout (else None)."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5, check=False
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def provenance(
    *, stage: str, schema: str, params: dict, seed: int | None, inputs: Iterable[str | Path] = ()
) -> dict:
    """The metadata object stored with every table."""
    return {
        "ckmtool_version": __version__,
        "git_commit": git_commit(),
        "stage": stage,
        "schema": schema,
        "params": params,
        "seed": seed,
        "inputs": {Path(p).name: file_sha256(p) for p in inputs},
    }


# ------------------------------------------------------------------------------------------ writing
def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def make_temp_dir(parent: Path, prefix: str) -> Path:
    """A temporary sibling folder (for whole-folder artifacts), with the usual permissions."""
    tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
    os.chmod(tmp, 0o777 & ~_umask())
    return tmp


@contextmanager
def atomic_folder(target: str | Path):
    """Yield a temporary sibling folder to fill; on success it replaces ``target`` in one rename.

    A failure inside the block removes the temporary folder and leaves ``target`` as it was, so a
    folder artifact (a CKM, a policy) is never half-written.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = make_temp_dir(target.parent, f".{target.name}.")
    try:
        yield tmp
        if target.exists():
            shutil.rmtree(target)
        tmp.rename(target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def atomic_write_bytes(path: str | Path, write) -> Path:
    """Call ``write(tmp_path)`` then rename the temporary file onto ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600 files; artifacts are ordinary files
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_table(df: pd.DataFrame, path: str | Path, *, schema: str, meta: dict) -> Path:
    """Write ``df`` as Parquet with schema ``schema`` (cast, column order enforced) and metadata."""
    sch, _ = table_schema(schema)
    missing = [n for n in sch.names if n not in df.columns]
    if missing:
        raise ArtifactError(f"table for schema {schema!r} needs columns {missing}")
    table = pa.Table.from_pandas(df[sch.names], schema=sch, preserve_index=False)
    table = table.replace_schema_metadata({META_KEY: json.dumps({**meta, "schema": schema}).encode()})
    return atomic_write_bytes(path, lambda tmp: pq.write_table(table, tmp))


def write_json(obj, path: str | Path) -> Path:
    text = json.dumps(obj, indent=2, sort_keys=True) + "\n"
    return atomic_write_bytes(path, lambda tmp: tmp.write_text(text))


# ------------------------------------------------------------------------------------------ reading
def read_meta(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ArtifactError(f"artifact not found: {path}")
    try:
        md = pq.read_schema(path).metadata or {}
    except (pa.ArrowInvalid, OSError) as exc:
        raise ArtifactError(f"{path} is not a readable Parquet file ({exc})") from None
    if META_KEY not in md:
        raise ArtifactError(f"{path} is not a ckmtool artifact (no ckmtool metadata)")
    try:
        return json.loads(md[META_KEY])
    except json.JSONDecodeError:
        raise ArtifactError(f"{path}: ckmtool metadata is corrupt") from None


def read_table(path: str | Path, *, schema: str, allow_nan: Iterable[str] = ()) -> tuple[pd.DataFrame, dict]:
    """Read a ckmtool table, checking provenance, schema and finiteness. Returns ``(df, meta)``."""
    path = Path(path)
    meta = read_meta(path)
    if meta.get("schema") != schema:
        raise ArtifactError(f"{path} holds a {meta.get('schema')!r} table, expected {schema!r}")
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as exc:
        raise ArtifactError(f"{path} is corrupt ({exc})") from None
    want, nonfinite_ok = table_schema(schema)
    defaults = dict(stage_schema(schema).defaults)
    names = table.schema.names
    missing = [f.name for f in want if f.name not in names and f.name not in defaults]
    if missing:
        raise ArtifactError(f"{path}: needs columns {missing}, found {names}")
    for f in want:
        if f.name not in names:
            # a column added after this file was written: its documented default, typed
            fill = pa.array([defaults[f.name]] * table.num_rows, type=f.type)
            table = table.add_column(min(want.get_field_index(f.name), table.num_columns), f.name, fill)
            continue
        got = table.schema.field(f.name).type
        if got != f.type and {got, f.type} != {pa.string(), pa.large_string()}:
            raise ArtifactError(f"{path}: column {f.name!r} has type {got}, expected {f.type}")
    df = table.to_pandas()
    skip = set(allow_nan) | nonfinite_ok
    for name in df.columns:
        if name in skip or not pd.api.types.is_float_dtype(df[name]):
            continue
        bad = ~np.isfinite(df[name].to_numpy())
        if bad.any():
            raise ArtifactError(f"{path}: column {name!r} has {int(bad.sum())} NaN/infinite value(s)")
    return df, meta


# ------------------------------------------------------------------------------------------ scenes
def write_scene(scene, path: str | Path, *, meta: dict) -> Path:
    """Write a :class:`~ckmtool.scene.Scene` as a ``scene`` table (size and seed in the metadata)."""
    return write_table(scene.to_frame(), path, schema="scene", meta={**meta, "scene": scene.metadata()})


def read_scene(path: str | Path):
    """Read a scene table back into a :class:`~ckmtool.scene.Scene` (checks its content hash)."""
    from ckmtool.scene import Scene

    df, meta = read_table(path, schema="scene")
    info = meta.get("scene") or {}
    try:
        scene = Scene.from_frame(df, size_m=info["size_m"], seed=info["seed"])
    except KeyError:
        raise ArtifactError(f"{path}: scene metadata lacks size_m/seed") from None
    if info.get("scene_id") and info["scene_id"] != scene.scene_id:
        raise ArtifactError(f"{path}: scene content does not match its recorded id (file altered?)")
    return scene
