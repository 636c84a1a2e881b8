"""Parquet artifacts: schemas, provenance metadata and atomic writes.

Every table written by a stage carries key-value metadata under the key ``ckmtool``: a JSON object
with the ckmtool version, the git commit (if known), the stage, the schema name, the full
parameters, the seed, SHA-256 hashes of the stage's input files and the ``run_id`` of the stage run
(:func:`run_id`: the same for every table of one run, so readers can refuse a mixed set with
:func:`check_one_run`).

Atomicity, two levels: a file is written to a temporary file beside it and renamed into place
(:func:`atomic_write_bytes`); a stage's whole output folder is filled as a temporary sibling
``.<name>.tmp-XXXXXXXX`` and swapped in by one rename (:func:`atomic_folder`), so a killed stage
leaves either the previous output set or the new one, never a mix. Temporaries a killed run left
are removed by the next run that writes the same target (:func:`remove_stale_temps`).
"""

from __future__ import annotations

import ctypes
import errno
import hashlib
import json
import os
import re
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping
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


def run_id(meta: dict, frames: Iterable[pd.DataFrame] = ()) -> str:
    """The identity of one stage run's output set, stored as ``run_id`` in each of its tables.

    SHA-256 (first 16 hex digits) of the provenance ``meta`` (its ``schema`` left out: one id for
    every table of the run) and of the content of ``frames``, the run's tables (column names, dtypes
    and :func:`pandas.util.hash_pandas_object` of the rows). Deterministic: the same run gives the
    same id (byte-reproducible artifacts); two runs whose tables differ get different ids, whatever
    their parameters say.
    """
    h = hashlib.sha256()
    common = {k: v for k, v in meta.items() if k not in ("schema", "run_id")}
    h.update(json.dumps(common, sort_keys=True, default=str).encode())
    for df in frames:
        h.update(json.dumps([[str(c), str(t)] for c, t in df.dtypes.items()]).encode())
        h.update(pd.util.hash_pandas_object(df, index=False).to_numpy().tobytes())
    return h.hexdigest()[:16]


def check_one_run(metas: Mapping[str | Path, dict], *, stage: str) -> str | None:
    """Refuse tables (``{path: metadata}``) that do not come from one run of ``stage``.

    Returns their common ``run_id`` (None when none of them has one: tables of an older ckmtool,
    which cannot be told apart). Raises :class:`ArtifactError` naming two files of different runs.
    """
    ids = {Path(p): m.get("run_id") for p, m in metas.items()}
    if len(set(ids.values())) <= 1:
        return next(iter(ids.values()), None)
    (a, ida), *rest = ids.items()
    b, idb = next((p, i) for p, i in rest if i != ida)
    raise ArtifactError(
        f"{a.parent}: {a.name} (run {ida or 'without id'}) and {b.name} (run {idb or 'without id'}) "
        f"come from different runs of `ckmtool {stage}`; rerun it"
    )


# ------------------------------------------------------------------------------------------ writing
TEST_PAUSE_ENV = "CKMTOOL_TEST_PAUSE_S"
"""Test hook only (the kill tests): seconds to sleep after each file written into a staging folder,
so that a test can SIGKILL a stage between two of its files. Unset in normal use."""

_FILE_TEMP = re.compile(r"\.(?P<name>.+)\.[a-z0-9_]{8}\.tmp")
"""``.<name>.XXXXXXXX.tmp``: a temporary file of :func:`atomic_write_bytes` (``tempfile.mkstemp``)."""
_FOLDER_TEMP = re.compile(r"\.(?P<name>.+)\.(tmp|old)-[a-z0-9_]{8}")
"""``.<name>.tmp-XXXXXXXX`` / ``.old-XXXXXXXX``: a staging folder of :func:`atomic_folder`."""


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def make_temp_dir(parent: Path, prefix: str) -> Path:
    """A temporary sibling folder (for whole-folder artifacts), with the usual permissions."""
    tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
    os.chmod(tmp, 0o777 & ~_umask())
    return tmp


def is_temp_name(name: str) -> bool:
    """Whether ``name`` is a temporary file or staging folder name of this module."""
    return bool(_FILE_TEMP.fullmatch(name) or _FOLDER_TEMP.fullmatch(name))


def remove_stale_temps(target: str | Path) -> list[Path]:
    """Remove what a killed run left while writing ``target``: its staging folders and temporary files.

    Only exact temporary names of ``target`` are removed (``.<name>.tmp-XXXXXXXX``,
    ``.<name>.old-XXXXXXXX``, ``.<name>.XXXXXXXX.tmp``), never another artifact. Returns the removed
    paths. Two runs writing the same target at the same time are not supported (the second removes
    the first's temporaries).
    """
    target = Path(target)
    removed = []
    if not target.parent.is_dir():
        return removed
    for entry in target.parent.iterdir():
        m = _FOLDER_TEMP.fullmatch(entry.name) or _FILE_TEMP.fullmatch(entry.name)
        if m is None or m.group("name") != target.name:
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry, ignore_errors=True)
        else:
            entry.unlink(missing_ok=True)
        removed.append(entry)
    return removed


_RENAME_EXCHANGE = 2  # linux/fs.h
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Swap two existing paths in one step (Linux ``renameat2(RENAME_EXCHANGE)``).

    False where the system or file system does not offer it (the caller falls back to two renames).
    """
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError, TypeError):  # no such call (macOS), no C library handle (Windows)
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EPERM):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _carry_over(old: Path, new: Path, owned: Callable[[str], bool]) -> None:
    """Hard-link (or copy) the entries of ``old`` the stage does not own into ``new``."""
    for entry in old.iterdir():
        if owned(entry.name) or is_temp_name(entry.name) or (new / entry.name).exists():
            continue

        def link(src, dst):
            try:
                os.link(src, dst)
            except OSError:
                shutil.copy2(src, dst)

        if entry.is_dir() and not entry.is_symlink():
            shutil.copytree(entry, new / entry.name, symlinks=True, copy_function=link)
        elif entry.is_symlink():
            os.symlink(os.readlink(entry), new / entry.name)
        else:
            link(entry, new / entry.name)


def swap_in(tmp: Path, target: Path) -> None:
    """Put the filled folder ``tmp`` at ``target``, replacing what was there, in one rename."""
    if not target.exists():
        tmp.rename(target)
        return
    if _exchange(tmp, target):  # target now holds the new set, tmp the old one
        shutil.rmtree(tmp)
        return
    # two renames: for an instant neither set is at target (never a mix); a kill in between
    # leaves the old set in .<name>.old-XXXXXXXX, removed by the next run
    old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
    old.rmdir()
    target.rename(old)
    tmp.rename(target)
    shutil.rmtree(old, ignore_errors=True)


@contextmanager
def atomic_folder(target: str | Path, *, owned: Callable[[str], bool] | None = None):
    """Yield a temporary sibling folder to fill; on success it replaces ``target`` in one rename.

    A failure inside the block removes the temporary folder and leaves ``target`` as it was, so a
    stage's output folder (a data set, a CKM, a policy, an evaluation, the figures) is never
    half-written and never mixes two runs. Temporaries of a killed earlier run are removed first.

    ``owned`` (a predicate on entry names) marks the folder as shared: the entries of the previous
    ``target`` that the stage does not own (a user's own file, another stage's output) are kept,
    hard-linked into the new folder before the swap. None: the folder is the stage's alone.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(target)
    tmp = make_temp_dir(target.parent, f".{target.name}.tmp-")
    try:
        yield tmp
        if owned is not None and target.is_dir():
            _carry_over(target, tmp, owned)
        swap_in(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def staged(path: Path, tmp: Path, target: Path) -> Path:
    """Where ``path``, a file of the final folder ``target``, is written while ``tmp`` is filled."""
    return tmp / Path(path).relative_to(target)


def _test_pause(path: Path) -> None:
    """The kill tests' hook (:data:`TEST_PAUSE_ENV`): sleep after a file written into a staging folder."""
    pause = os.environ.get(TEST_PAUSE_ENV)
    if pause and any(_FOLDER_TEMP.fullmatch(part) for part in path.parent.parts):
        time.sleep(float(pause))


def atomic_write_bytes(path: str | Path, write) -> Path:
    """Call ``write(tmp_path)`` then rename the temporary file onto ``path``.

    Temporary files of ``path`` left by a killed earlier write are removed first.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600 files; artifacts are ordinary files
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _test_pause(path)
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


def write_frame(df: pd.DataFrame, path: str | Path, *, schema: str, meta: dict) -> Path:
    """Write ``df`` as Parquet with its own columns and the ckmtool metadata (atomically).

    For the tables whose columns depend on the run, so that :mod:`ckmtool.schemas` cannot fix them
    (a sweep's rows carry one column per parameter key of its grid); ``schema`` is recorded as the
    table's name and checked by :func:`read_frame`.
    """
    table = pa.Table.from_pandas(df, preserve_index=False)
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


def read_row_count(path: str | Path) -> int:
    """Rows of a Parquet file, from its footer (nothing else is read)."""
    path = Path(path)
    if not path.is_file():
        raise ArtifactError(f"artifact not found: {path}")
    try:
        return int(pq.ParquetFile(path).metadata.num_rows)
    except (pa.ArrowInvalid, OSError) as exc:
        raise ArtifactError(f"{path} is not a readable Parquet file ({exc})") from None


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
            raise ArtifactError(
                f"{path}: column {name!r} has {int(bad.sum())} NaN/infinite value(s), "
                f"the first in row {int(np.flatnonzero(bad)[0])}"
            )
    return df, meta


def read_frame(path: str | Path, *, schema: str) -> tuple[pd.DataFrame, dict]:
    """Read a table of :func:`write_frame`, checking that it is a ckmtool ``schema`` table."""
    path = Path(path)
    meta = read_meta(path)
    if meta.get("schema") != schema:
        raise ArtifactError(f"{path} holds a {meta.get('schema')!r} table, expected {schema!r}")
    try:
        return pq.read_table(path).to_pandas(), meta
    except (pa.ArrowInvalid, OSError) as exc:
        raise ArtifactError(f"{path} is corrupt ({exc})") from None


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
