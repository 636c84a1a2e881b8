"""Parquet artifacts: schemas, provenance metadata and atomic writes.

Every table written by a stage carries key-value metadata under the key ``ckmtool``: a JSON object
with the ckmtool version, the git commit (if known), the stage, the schema name, the full
parameters, the seed, SHA-256 hashes of the stage's input files and the ``run_id`` of the stage run
(:func:`run_id`: the same for every table of one run, so readers can refuse a mixed set with
:func:`check_one_run`). Every reader checks that object's shape first (:func:`read_meta`,
:data:`META_ENTRIES`): metadata that is not an object, or an entry of the wrong type, is one
:class:`ArtifactError` naming the file and the entry; so is a table whose rows repeat
(:func:`check_duplicates`).

Atomicity, two levels: a file is written to a temporary file beside it and renamed into place
(:func:`atomic_write_bytes`); a stage's whole output folder is filled as a temporary sibling
``.<name>.tmp-XXXXXXXX`` and swapped in by one rename (:func:`atomic_folder`), so a killed stage
leaves either the previous output set or the new one, never a mix. Temporaries a killed run left
are removed by the next run that writes the same target (:func:`remove_stale_temps`).
"""

from __future__ import annotations

import ctypes
import errno
import functools
import hashlib
import json
import math
import os
import re
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from ckmtool import __version__
from ckmtool.errors import UserError
from ckmtool.schemas import SCENE_COLUMNS, stage_schema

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


@functools.cache
def git_commit() -> str | None:
    """Commit of the ckmtool source tree when this process first asks, if it is a git checkout
    (else None). A stage asks at its start (:func:`stages.common.report_errors`), so that a commit
    made while it runs is not recorded as the code that ran."""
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
        h.update(pd.util.hash_pandas_object(_hashable(df), index=False).to_numpy().tobytes())
    return h.hexdigest()[:16]


def _hashable(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` with its columns of lists (a scene's footprint vertices) as their JSON text, which
    :func:`pandas.util.hash_pandas_object` can hash (the other columns as they are)."""
    lists = [
        c
        for c in df.columns
        if df[c].dtype == object and len(df) and isinstance(df[c].iloc[0], list | np.ndarray)
    ]
    if not lists:
        return df
    return df.assign(**{c: [json.dumps(np.asarray(v).tolist()) for v in df[c]] for c in lists})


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


# ------------------------------------------------------------------------------------------ metadata shape
@dataclass(frozen=True)
class Shape:
    """What one JSON value must be: ``name`` (for the messages, "must be <name>") and its test."""

    name: str
    test: Callable[[object], bool]


def _is_integer(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value) -> bool:
    """A finite JSON number (``true`` / ``false`` are not numbers; JSON's NaN and Infinity are not
    finite, nor is an integer beyond any float)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def optional(shape: Shape) -> Shape:
    """``shape`` or JSON ``null``."""
    return Shape(f"{shape.name} or null", lambda v: v is None or shape.test(v))


TEXT = Shape("a string", lambda v: isinstance(v, str))
NUMBER = Shape("a finite number", _is_number)
OBJECT = Shape("an object", lambda v: isinstance(v, dict))
SEED = Shape("an integer in [0, 2^63)", lambda v: _is_integer(v) and 0 <= v < 2**63)
SIZE_M = Shape(
    "three positive lengths [x, y, z] in metres",
    lambda v: isinstance(v, list) and len(v) == 3 and all(_is_number(x) and x > 0 for x in v),
)
Entries = Mapping[str, "Shape | Entries"]
"""The entries a JSON object may hold: each a :class:`Shape`, or the entries of a nested object;
``"*"`` gives the shape of every entry not named (the sections of ``params``)."""

META_ENTRIES: Entries = {
    "ckmtool_version": TEXT,
    "git_commit": optional(TEXT),
    "stage": TEXT,
    "schema": TEXT,
    "params": {"*": OBJECT, "evaluate": {"truth": TEXT}},
    "seed": optional(SEED),
    "inputs": {"*": TEXT},
    "run_id": TEXT,
    "scene": {"size_m": SIZE_M, "seed": SEED, "scene_id": TEXT},
    "backend": {"name": TEXT},
    "trial": {"trial_id": TEXT, "overrides": OBJECT},
    "sionna": OBJECT,
}
"""Every entry a reader takes from a table's ckmtool metadata (:func:`provenance` and what the stages
add), with its shape. Each is checked where present (:func:`check_entries`); other entries are kept
unread. ``params`` holds one object per section (``base`` is checked key by key where it is read,
:func:`ckmtool.config.build`; the figures read ``evaluate.truth``). ``scene`` is the
:meth:`~ckmtool.scene.Scene.metadata` of a scene table (and of the data set's city), ``backend`` who
labelled a data set, ``trial`` a sweep trial, ``sionna`` validate-world's ray tracer."""


SCHEMA_ENTRIES: dict[str, Entries] = {"sionna_trace": {"backend": TEXT, "settings": OBJECT}}
"""Entries whose shape differs in one table's metadata: a Sionna trace cache names its ray tracer by a
string (``backend: "sionna-rt"``, :mod:`ckmtool.channel.sionna_backend`)."""


def meta_entries(schema) -> Entries:
    """The entries (:data:`META_ENTRIES`, with :data:`SCHEMA_ENTRIES`) of a ``schema`` table's metadata."""
    return {**META_ENTRIES, **SCHEMA_ENTRIES[schema]} if schema in SCHEMA_ENTRIES else META_ENTRIES


def _show(value) -> str:
    """A JSON value for a message: its JSON text, cut to 60 characters."""
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


_JSON_TYPES = {dict: "an object", list: "a list", str: "a string", bool: "a boolean", type(None): "null"}


def check_entries(obj, entries: Entries, *, where: str, what: str, required: Iterable[str] = ()) -> dict:
    """``obj`` when it is a JSON object whose entries have their shapes, else one :class:`ArtifactError`.

    ``entries`` gives the shape of each entry a reader may take (:data:`META_ENTRIES`; a nested
    mapping for an entry that is itself an object), checked where present; ``required`` names those
    that must be present (``a.b`` for entry ``b`` of entry ``a``). The message names ``where`` (the
    file), ``what`` (e.g. ``ckmtool metadata``) and the entry, e.g. ``<path>: ckmtool metadata entry
    'scene.seed' must be an integer in [0, 2^63), got "abc"``.
    """
    if not isinstance(obj, dict):
        kind = _JSON_TYPES.get(type(obj), "a number")
        raise ArtifactError(f"{where}: {what} must be a JSON object, got {kind} ({_show(obj)})")

    def walk(node: dict, spec: Entries, prefix: str) -> None:
        for key in node if "*" in spec else spec:
            shape = spec.get(key, spec.get("*"))
            if shape is None or key not in node:
                continue
            value, name = node[key], f"{prefix}{key}"
            if isinstance(shape, Shape):
                if not shape.test(value):
                    raise ArtifactError(
                        f"{where}: {what} entry {name!r} must be {shape.name}, got {_show(value)}"
                    )
            elif not isinstance(value, dict):
                raise ArtifactError(f"{where}: {what} entry {name!r} must be an object, got {_show(value)}")
            else:
                walk(value, shape, name + ".")

    walk(obj, entries, "")
    for name in required:
        node = obj
        for key in name.split("."):
            if not isinstance(node, dict) or key not in node:
                raise ArtifactError(f"{where}: {what} lacks the entry {name!r}")
            node = node[key]
    return obj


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


_RECORDERS: list[list[Path]] = []
"""The open :func:`record_created` blocks, innermost last: each collects the folders made meanwhile."""


@contextmanager
def record_created():
    """Collect the folders this process creates (through :func:`make_dirs` and :func:`make_temp_dir`)
    while the block runs; yields the list, in creation order.

    The stages' error handling (``stages.common.report_errors``) removes those of them left empty
    when a stage fails: what the stage made itself, never a folder that was there before or that
    another process made meanwhile.
    """
    created: list[Path] = []
    _RECORDERS.append(created)
    try:
        yield created
    finally:  # by identity: two open blocks may hold equal lists
        del _RECORDERS[next(i for i, r in enumerate(_RECORDERS) if r is created)]


def _record(folder: Path) -> None:
    for created in _RECORDERS:
        created.append(folder)


def make_dirs(folder: str | Path) -> Path:
    """``folder.mkdir(parents=True, exist_ok=True)``, recording (:func:`record_created`) each folder
    of the chain that this call created (not one that existed, nor one another process made first)."""
    folder = Path(folder)
    missing = []
    here = folder
    while not here.is_dir() and here != here.parent:
        missing.append(here)
        here = here.parent
    for path in reversed(missing):
        try:
            path.mkdir()
        except FileExistsError:
            if not path.is_dir():
                raise
            continue
        _record(path)
    return folder


def make_temp_dir(parent: Path, prefix: str) -> Path:
    """A temporary sibling folder (for whole-folder artifacts), with the usual permissions."""
    tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
    _record(tmp)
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


def refuse_link(target: str | Path, *, what: str | None = None) -> None:
    """Refuse (:class:`ArtifactError`) an output folder ``target`` that is a symbolic link: a stage
    replaces its folder whole, so writing through a link would replace the folder it points to (a
    sweep trial's ``data/`` is the base artifacts' data), and replacing the link would cut the tie."""
    target = Path(target)
    if target.is_symlink():
        raise ArtifactError(
            f"{what or 'output folder'} {target} is a symbolic link (to {os.readlink(target)}): a stage "
            "replaces its output folder whole and never writes through a link; remove the link or "
            "choose another --out"
        )


def swap_in(tmp: Path, target: Path) -> None:
    """Put the filled folder ``tmp`` at ``target``, replacing what was there, in one rename."""
    refuse_link(target)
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

    A ``target`` that is a symbolic link is refused before anything is made (:func:`refuse_link`).
    The folders made here (the missing parents, the temporary folder) are recorded for
    :func:`record_created`.
    """
    target = Path(target)
    refuse_link(target)  # before any work: nothing is made, nothing replaced
    make_dirs(target.parent)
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
    make_dirs(path.parent)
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
    table = table.replace_schema_metadata({META_KEY: _meta_bytes(meta, schema, path)})
    return atomic_write_bytes(path, lambda tmp: pq.write_table(table, tmp))


def write_frame(df: pd.DataFrame, path: str | Path, *, schema: str, meta: dict) -> Path:
    """Write ``df`` as Parquet with its own columns and the ckmtool metadata (atomically).

    For the tables whose columns depend on the run, so that :mod:`ckmtool.schemas` cannot fix them
    (a sweep's rows carry one column per parameter key of its grid); ``schema`` is recorded as the
    table's name and checked by :func:`read_frame`.
    """
    table = pa.Table.from_pandas(df, preserve_index=False)
    table = table.replace_schema_metadata({META_KEY: _meta_bytes(meta, schema, path)})
    return atomic_write_bytes(path, lambda tmp: pq.write_table(table, tmp))


def _meta_bytes(meta: dict, schema: str, path) -> bytes:
    """The metadata of a table as stored, after the shape every reader checks (:data:`META_ENTRIES`)."""
    text = json.dumps({**meta, "schema": schema})
    check_entries(json.loads(text), meta_entries(schema), where=str(path), what="ckmtool metadata")
    return text.encode()


def write_json(obj, path: str | Path) -> Path:
    text = json.dumps(obj, indent=2, sort_keys=True) + "\n"
    return atomic_write_bytes(path, lambda tmp: tmp.write_text(text))


# ------------------------------------------------------------------------------------------ reading
def read_meta(path: str | Path) -> dict:
    """The ckmtool metadata of a Parquet file: a JSON object with a ``schema``, each entry a reader
    takes in its shape (:data:`META_ENTRIES`, :func:`check_entries`), else one :class:`ArtifactError`."""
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
        meta = json.loads(md[META_KEY])
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):
        raise ArtifactError(f"{path}: ckmtool metadata is corrupt (not JSON)") from None
    schema = meta.get("schema") if isinstance(meta, dict) and isinstance(meta.get("schema"), str) else None
    entries = meta_entries(schema)
    return check_entries(meta, entries, where=str(path), what="ckmtool metadata", required=("schema",))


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
    """Read a ckmtool table, checking provenance (:func:`read_meta`), schema, finiteness and repeated
    rows (:func:`check_duplicates`, the key of :data:`TABLE_KEYS`). Returns ``(df, meta)``."""
    path = Path(path)
    meta = read_meta(path)
    if meta["schema"] != schema:
        raise ArtifactError(f"{path} holds a {meta['schema']!r} table, expected {schema!r}")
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
    check_duplicates(df, path, key=TABLE_KEYS.get(schema))
    return df, meta


def read_frame(path: str | Path, *, schema: str) -> tuple[pd.DataFrame, dict]:
    """Read a table of :func:`write_frame`, checking that it is a ckmtool ``schema`` table (and not
    one duplicated whole, :func:`check_duplicates`)."""
    path = Path(path)
    meta = read_meta(path)
    if meta["schema"] != schema:
        raise ArtifactError(f"{path} holds a {meta['schema']!r} table, expected {schema!r}")
    try:
        df = pq.read_table(path).to_pandas()
    except (pa.ArrowInvalid, OSError) as exc:
        raise ArtifactError(f"{path} is corrupt ({exc})") from None
    check_duplicates(df, path)
    return df, meta


TABLE_KEYS: dict[str, tuple[str, ...]] = {
    "scene": SCENE_COLUMNS,
    "pathloss": ("scene_id", "trajectory_id", "t_s", "gu_id"),
    "ckm_log": ("epoch",),
    "policy_episodes": ("episode",),
    "sionna_trace": (),
}
"""The columns that name one row of a table, where the producer writes each such row once: a box of
a scene (two equal boxes are one building counted twice), a (scene, trajectory, time, user) pair of a
data set, an epoch of a CKM's training log, an episode of a policy's. ``()``: rows are positional and
may repeat (a Sionna trace cache: one row per traced pair, in the pairs' order, without the pair).
A table of another schema has no declared key: only a table that is nothing but repeated rows is
refused (:func:`check_duplicates`)."""


def check_duplicates(df: pd.DataFrame, path, *, key: Iterable[str] | None = None) -> None:
    """Refuse a table whose rows repeat: with ``key``, any two rows with the same key values (an exact
    copy of a row, or two rows that contradict each other); without, a table of two or more rows in
    which every row has an exact copy (a table duplicated whole: the corrupt case; repeated rows
    among distinct ones may be legitimate in a table without a key). ``key=()``: rows may repeat."""
    if len(df) < 2 or (key is not None and not list(key)):
        return
    columns = list(key) if key is not None else list(df.columns)
    try:
        repeated = df.duplicated(subset=columns, keep=False).to_numpy()
    except TypeError:  # a column of lists or arrays (a frame of write_frame): not comparable row-wise
        return
    if key is not None and repeated.any():
        rows = np.flatnonzero(repeated)
        first = df.iloc[rows[0]][columns]
        same = rows[(df.iloc[rows][columns] == first).all(axis=1).to_numpy()]
        values = ", ".join(f"{c}={v.item() if isinstance(v, np.generic) else v!r}" for c, v in first.items())
        raise ArtifactError(
            f"{path}: rows {int(same[0])} and {int(same[1])} have the same {', '.join(columns)} ({values}); "
            f"{int(repeated.sum())} row(s) repeat a key that the table holds once (duplicated rows?)"
        )
    if key is None and repeated.all():
        distinct = len(df) - int(df.duplicated(keep="first").sum())
        raise ArtifactError(
            f"{path}: every one of its {len(df)} rows is repeated ({distinct} distinct): the table was "
            "duplicated"
        )


# ------------------------------------------------------------------------------------------ sealed folders
# A folder that a stage loads code-free and trusts (a policy, a CKM, a training checkpoint) is
# "sealed": its JSON info file records the SHA-256 of each other file and its own (info_sha256).
def info_digest(info: dict) -> str:
    """SHA-256 of an info file's object without its ``info_sha256`` (canonical JSON, sorted keys)."""
    rest = {k: v for k, v in info.items() if k != "info_sha256"}
    return hashlib.sha256(json.dumps(rest, sort_keys=True).encode()).hexdigest()


def seal(info: dict) -> dict:
    """``info`` in its JSON form plus ``info_sha256`` (:func:`info_digest`), ready to be written."""
    info = json.loads(json.dumps(info))  # the JSON form is what is hashed
    return {**info, "info_sha256": info_digest(info)}


def check_seal(info: dict, *, where: str, info_name: str) -> None:
    """Refuse an info file whose content does not match its ``info_sha256``."""
    if info.get("info_sha256") != info_digest(info):
        raise ArtifactError(f"{where}: {info_name} does not match its info_sha256 (modified?)")


def read_json_object(path: Path, *, where: str) -> dict:
    """A JSON object file (nothing else is executed or unpickled), or an :class:`ArtifactError`."""
    try:
        info = json.loads(Path(path).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise ArtifactError(f"{where}: {Path(path).name} is not a JSON file ({exc})") from None
    if not isinstance(info, dict):
        raise ArtifactError(f"{where}: {Path(path).name} is not a JSON object")
    return info


def refuse_linked_files(folder: str | Path, *, where: str) -> None:
    """Refuse a loaded folder holding a symbolic link: its files are checked against its info file and
    read as they are, never through a link to a file elsewhere (one :class:`ArtifactError` naming the
    first link). The folder itself may be a link."""
    folder = Path(folder)
    if not folder.is_dir():
        return
    links = sorted(entry for entry in folder.iterdir() if entry.is_symlink())
    if links:
        raise ArtifactError(
            f"{where}: {links[0].name} is a symbolic link (to {os.readlink(links[0])}); the files of this "
            "folder are read only as they are: replace the link by the file, or retrain"
        )


# ------------------------------------------------------------------------------------------ scenes
