"""Malformed artifacts, one case each: every one gives one ``error:`` line, exit 2, and leaves no
empty output folder (the README's Reliability table lists :data:`CASES` after those of
``tests/test_reliability.py``).

The metadata of a Parquet table (its ``ckmtool`` key) that is not a JSON object, or whose entries
have the wrong type, is refused by :func:`ckmtool.artifacts.read_meta` through each kind of table a
stage reads: a data set and its scene (train-ckm), an evaluation and a CKM evaluation (figures), a
policy's training log (figures). A table whose rows repeat is refused, a CKM's ``ckm.json`` is sealed
and checked for physical sense, and a policy or CKM folder holding a symbolic link is refused.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from cli_args import ONE_SEED
from reliability_support import Cases, World, expect_error

from ckmtool.artifacts import META_KEY, provenance, seal, table_schema
from ckmtool.layout import ArtifactLayout

# fmt: off
CASES = [
    # ---------------------------------------------------------------- table metadata (the `ckmtool` key)
    ("meta-not-json", "a data set whose metadata is not UTF-8 JSON (bytes `ff fe`)", "`error: <path>: ckmtool metadata is corrupt (not JSON)`, exit 2; no output folder left"),
    ("meta-not-object", "a data set whose metadata is valid JSON but a list (`[1, 2]`)", "`error: <path>: ckmtool metadata must be a JSON object, got a list ([1, 2])`, exit 2; no output folder left"),
    ("meta-no-schema", "a data set whose metadata is an object without `schema`", "`error: <path>: ckmtool metadata lacks the entry 'schema'`, exit 2"),
    ("meta-pathloss-scene", "`train-ckm` on a data set whose metadata `scene` is a string", "`error: <path>: ckmtool metadata entry 'scene' must be an object, got \"city\"`, exit 2; no output folder left"),
    ("meta-pathloss-seed", "`train-ckm` on a data set whose metadata `seed` is `\"abc\"`", "`error: <path>: ckmtool metadata entry 'seed' must be an integer in [0, 2^63) or null, got \"abc\"`, exit 2; no output folder left"),
    ("meta-pathloss-params", "`train-ckm` on a data set whose metadata `params.base` is `5`", "`error: <path>: ckmtool metadata entry 'params.base' must be an object, got 5`, exit 2; no output folder left"),
    ("meta-scene-scene", "`train-ckm` with a scene table whose metadata `scene.size_m` is `\"1 km\"`", "`error: <scene.parquet>: ckmtool metadata entry 'scene.size_m' must be three positive lengths [x, y, z] in metres, got \"1 km\"`, exit 2"),
    ("meta-scene-seed", "`train-ckm` with a scene table whose metadata `seed` is `-1`", "`error: <scene.parquet>: ckmtool metadata entry 'seed' must be an integer in [0, 2^63) or null, got -1`, exit 2"),
    ("meta-scene-params", "`train-ckm` with a scene table whose metadata `params` is a list", "`error: <scene.parquet>: ckmtool metadata entry 'params' must be an object, got [1]`, exit 2"),
    ("meta-scene-missing", "`train-ckm` with a scene table whose metadata has no `scene`", "`error: <scene.parquet>: ckmtool metadata lacks the entry 'scene'`, exit 2"),
    ("meta-run-id", "`figures` with a scene table whose metadata `run_id` is a list", "`error: <scene.parquet>: ckmtool metadata entry 'run_id' must be a string, got [1]`, exit 2"),
    ("meta-eval-scene", "`figures` with an evaluation table whose metadata `scene` is a list", "`error: <eval/episodes.parquet>: ckmtool metadata entry 'scene' must be an object, got [\"a\"]`, exit 2; no figures folder left"),
    ("meta-eval-seed", "`figures` with an evaluation table whose metadata `seed` is `1.5`", "`error: <eval/episodes.parquet>: ckmtool metadata entry 'seed' must be an integer in [0, 2^63) or null, got 1.5`, exit 2; no figures folder left"),
    ("meta-eval-params", "`figures` with an evaluation table whose metadata `params` is a string", "`error: <eval/episodes.parquet>: ckmtool metadata entry 'params' must be an object, got \"x\"`, exit 2; no figures folder left"),
    ("meta-ckm-eval-scene", "`figures` with a CKM evaluation table whose metadata `scene` is `5`", "`error: <ckm_eval/cep_sweep.parquet>: ckmtool metadata entry 'scene' must be an object, got 5`, exit 2; no figures folder left"),
    ("meta-ckm-eval-seed", "`figures` with a CKM evaluation table whose metadata `seed` is `true`", "`error: <ckm_eval/cep_sweep.parquet>: ckmtool metadata entry 'seed' must be an integer in [0, 2^63) or null, got true`, exit 2; no figures folder left"),
    ("meta-ckm-eval-params", "`figures` with a CKM evaluation table whose metadata `params.eval_ckm` is a list", "`error: <ckm_eval/cep_sweep.parquet>: ckmtool metadata entry 'params.eval_ckm' must be an object, got []`, exit 2; no figures folder left"),
    ("meta-policy-log-scene", "`figures` with a policy's `episodes.parquet` whose metadata `scene` is a string", "`error: <episodes.parquet>: ckmtool metadata entry 'scene' must be an object, got \"city\"`, exit 2; no figures folder left"),
    ("meta-policy-log-seed", "`figures` with a policy's `episodes.parquet` whose metadata `seed` is `2^63`", "`error: <episodes.parquet>: ckmtool metadata entry 'seed' must be an integer in [0, 2^63) or null, got 9223372036854775808`, exit 2; no figures folder left"),
    ("meta-policy-log-params", "`figures` with a policy's `episodes.parquet` whose metadata `params` is `null`", "`error: <episodes.parquet>: ckmtool metadata entry 'params' must be an object, got null`, exit 2; no figures folder left"),
    # ---------------------------------------------------------------- repeated rows
    ("data-duplicated", "a data set whose every row appears twice (the table appended to itself)", "refused, any repeated key (scene_id, trajectory_id, t_s, gu_id) is: `error: <path>: rows 0 and 1200 have the same scene_id, trajectory_id, t_s, gu_id (...); 2400 row(s) repeat a key that the table holds once (duplicated rows?)`, exit 2"),
    ("data-repeated-row", "a data set in which row 7 is a copy of row 3", "`error: <path>: rows 3 and 7 have the same scene_id, trajectory_id, t_s, gu_id (...); 2 row(s) repeat ...`, exit 2"),
    ("eval-duplicated", "`figures` with an evaluation summary of three identical rows (a table without a key)", "`error: <eval/summary.parquet>: every one of its 3 rows is repeated (1 distinct): the table was duplicated`, exit 2; no figures folder left"),
    # ---------------------------------------------------------------- CKM info files (ckm.json)
    ("ckm-json-edited", "`ckm.json` edited by hand (`label_mean_db = 1e308`)", "`error: knowledge 'ckm' needs a CKM: CKM <folder>: ckm.json does not match its info_sha256 (modified?) (run ... first)`, exit 2"),
    ("ckm-json-unsealed", "a CKM folder of an older ckmtool (`ckm.json` without `info_sha256`)", "`error: knowledge 'ckm' needs a CKM: CKM <folder> was written by an older ckmtool (its ckm.json is not sealed: no info_sha256); retrain it (run `ckmtool train-ckm ...` first)`, exit 2"),
    ("ckm-save-out-of-range", "`Ckm(label_mean_db=1e308).save(folder)` through the API", "refused before anything is written: `CKM <folder>: ckm.json entry 'label_mean_db' = 1e+308 is outside [-300, 0] dB, the gains of a paper CKM's labels`"),
    ("ckm-json-out-of-range", "a sealed `ckm.json` out of physical sense (`label_mean_db = 1e308`; also std 0 dB, CEP -1 m, kind `fancy`, an extent of 0 m, a string for `scene_ids`, width 10^7, weights of another shape)", "`error: knowledge 'ckm' needs a CKM: CKM <folder>: ckm.json entry 'label_mean_db' = 1e+308 is outside [-300, 0] dB ...`, exit 2; the network is shaped on torch's meta device and built only when the weights fit it"),
    # ---------------------------------------------------------------- symbolic links inside loaded folders
    ("ckm-symlink", "a CKM folder whose `model.pt` is a symbolic link (to a copy of the same bytes)", "`error: knowledge 'ckm' needs a CKM: CKM <folder>: model.pt is a symbolic link (to <target>); the files of this folder are read only as they are: ...`, exit 2"),
    ("policy-symlink", "a policy folder whose `episodes.parquet` is a symbolic link (to a copy of the same bytes)", "`error: policy <folder>: episodes.parquet is a symbolic link (to <target>); ...`, exit 2"),
]
# fmt: on
"""``(id, bad input or fault, behaviour)`` of every case (rows of the README's Reliability table)."""

RELIABILITY = Cases(CASES)
check = RELIABILITY.check


# ------------------------------------------------------------------------------------------ helpers
def _folders(root: Path) -> set[Path]:
    return {root, *(p for p in root.rglob("*") if p.is_dir())} if root.is_dir() else set()


def _refused(args: list, out: Path, *fragments: str) -> str:
    """:func:`expect_error`, and no folder left under ``out`` that was not there before."""
    before = _folders(out)
    line = expect_error(args, *fragments)
    left = _folders(out) - before
    assert not left, f"the refused run left {sorted(left)}"
    return line


def _meta_of(path: Path) -> dict:
    return json.loads(pq.read_schema(path).metadata[META_KEY])


def _write_meta(path: Path, meta) -> Path:
    """Rewrite ``path`` with its rows and ``meta`` (JSON text of any value, or raw bytes) as metadata."""
    table = pq.read_table(path)
    raw = meta if isinstance(meta, bytes) else json.dumps(meta).encode()
    pq.write_table(table.replace_schema_metadata({META_KEY: raw}), path)
    return path


def _data_copy(world: World) -> Path:
    """A copy of the tiny data set's folder (scene and pathloss tables); returns the folder."""
    folder = world.fresh() / "data"
    shutil.copytree(world.data_root / "data", folder)
    return folder


def _train_ckm(world: World, out: Path, data: Path) -> list:
    return ["train-ckm", *world.args(out), "--epochs", "1", "--data", data / "pathloss.parquet"]


def _table(path: Path, schema: str, meta, rows: int = 1) -> Path:
    """A ``schema`` table of ``rows`` equal rows (one value per type) with metadata ``meta``."""
    sch, _ = table_schema(schema)

    def value(t):
        if pa.types.is_string(t) or pa.types.is_large_string(t):
            return "x"
        return False if pa.types.is_boolean(t) else 1 if pa.types.is_integer(t) else 1.0

    table = pa.table({f.name: pa.array([value(f.type)] * rows, type=f.type) for f in sch}, schema=sch)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table.replace_schema_metadata({META_KEY: json.dumps(meta).encode()}), path)
    return path


def _meta(schema: str, stage: str, **entries) -> dict:
    """Provenance metadata as a stage writes it, with ``entries`` replaced."""
    params = {"base": {}, stage.replace("-", "_"): {}}
    meta = provenance(stage=stage, schema=schema, params=params, seed=0)
    return {**meta, "schema": schema, "run_id": "0123456789abcdef", **entries}


# ------------------------------------------------------------------------------------------ metadata
@check("meta-not-json")
def _(world):
    data = _data_copy(world)
    path = _write_meta(data / "pathloss.parquet", b"\xff\xfe")
    out = world.fresh()
    _refused(_train_ckm(world, out, data), out, f"{path}: ckmtool metadata is corrupt (not JSON)")
    assert not out.exists()


@check("meta-not-object")
def _(world):
    data = _data_copy(world)
    path = _write_meta(data / "pathloss.parquet", [1, 2])
    out = world.fresh()
    _refused(
        _train_ckm(world, out, data),
        out,
        f"{path}: ckmtool metadata must be a JSON object, got a list ([1, 2])",
    )
    assert not out.exists()


@check("meta-no-schema")
def _(world):
    data = _data_copy(world)
    path = data / "pathloss.parquet"
    _write_meta(path, {k: v for k, v in _meta_of(path).items() if k != "schema"})
    out = world.fresh()
    _refused(_train_ckm(world, out, data), out, f"{path}: ckmtool metadata lacks the entry 'schema'")


def _doctored_train_ckm(world: World, table: str, change, *fragments: str) -> None:
    """train-ckm on a copy of the data set whose ``table`` (pathloss or scene) has metadata
    ``change(meta)``."""
    data = _data_copy(world)
    path = data / f"{table}.parquet"
    _write_meta(path, change(_meta_of(path)))
    out = world.fresh()
    _refused(_train_ckm(world, out, data), out, *(f.format(path=path) for f in fragments))
    assert not out.exists()


@check("meta-pathloss-scene")
def _(world):
    _doctored_train_ckm(
        world,
        "pathloss",
        lambda m: {**m, "scene": "city"},
        "{path}: ckmtool metadata entry 'scene' must be an object, got \"city\"",
    )


@check("meta-pathloss-seed")
def _(world):
    _doctored_train_ckm(
        world,
        "pathloss",
        lambda m: {**m, "seed": "abc"},
        "{path}: ckmtool metadata entry 'seed' must be an integer in [0, 2^63) or null, got \"abc\"",
    )


@check("meta-pathloss-params")
def _(world):
    _doctored_train_ckm(
        world,
        "pathloss",
        lambda m: {**m, "params": {**m["params"], "base": 5}},
        "{path}: ckmtool metadata entry 'params.base' must be an object, got 5",
    )


@check("meta-scene-scene")
def _(world):
    _doctored_train_ckm(
        world,
        "scene",
        lambda m: {**m, "scene": {**m["scene"], "size_m": "1 km"}},
        "{path}: ckmtool metadata entry 'scene.size_m' must be three positive lengths [x, y, z] in metres, "
        'got "1 km"',
    )


@check("meta-scene-seed")
def _(world):
    _doctored_train_ckm(
        world,
        "scene",
        lambda m: {**m, "seed": -1},
        "{path}: ckmtool metadata entry 'seed' must be an integer in [0, 2^63) or null, got -1",
    )


@check("meta-scene-params")
def _(world):
    _doctored_train_ckm(
        world,
        "scene",
        lambda m: {**m, "params": [1]},
        "{path}: ckmtool metadata entry 'params' must be an object, got [1]",
    )


@check("meta-scene-missing")
def _(world):
    _doctored_train_ckm(
        world,
        "scene",
        lambda m: {k: v for k, v in m.items() if k != "scene"},
        "{path}: ckmtool metadata lacks the entry 'scene'",
    )


@check("meta-run-id")
def _(world):
    data = _data_copy(world)
    path = _write_meta(data / "scene.parquet", {**_meta_of(data / "scene.parquet"), "run_id": [1]})
    root = data.parent
    _refused(
        ["figures", "--out", root], root, f"{path}: ckmtool metadata entry 'run_id' must be a string, got [1]"
    )
    assert not ArtifactLayout(root).figures_dir.exists()


def _figures_refuse(world: World, place, schema: str, stage: str, entries: dict, fragment: str) -> None:
    """figures on a root holding one ``schema`` table at ``place(layout)`` with metadata ``entries``."""
    root = world.fresh()
    layout = ArtifactLayout(root)
    path = _table(place(layout), schema, _meta(schema, stage, **entries))
    _refused(["figures", "--out", root], root, f"{path}: ckmtool metadata entry {fragment}")
    assert not layout.figures_dir.exists()


@check("meta-eval-scene")
def _(world):
    _figures_refuse(
        world,
        lambda lay: lay.eval_table("episodes"),
        "eval_episodes",
        "evaluate",
        {"scene": ["a"]},
        "'scene' must be an object, got [\"a\"]",
    )


@check("meta-eval-seed")
def _(world):
    _figures_refuse(
        world,
        lambda lay: lay.eval_table("episodes"),
        "eval_episodes",
        "evaluate",
        {"seed": 1.5},
        "'seed' must be an integer in [0, 2^63) or null, got 1.5",
    )


@check("meta-eval-params")
def _(world):
    _figures_refuse(
        world,
        lambda lay: lay.eval_table("episodes"),
        "eval_episodes",
        "evaluate",
        {"params": "x"},
        "'params' must be an object, got \"x\"",
    )


@check("meta-ckm-eval-scene")
def _(world):
    _figures_refuse(
        world,
        lambda lay: lay.cep_sweep,
        "cep_sweep",
        "eval-ckm",
        {"scene": 5},
        "'scene' must be an object, got 5",
    )


@check("meta-ckm-eval-seed")
def _(world):
    _figures_refuse(
        world,
        lambda lay: lay.cep_sweep,
        "cep_sweep",
        "eval-ckm",
        {"seed": True},
        "'seed' must be an integer in [0, 2^63) or null, got true",
    )


@check("meta-ckm-eval-params")
def _(world):
    _figures_refuse(
        world,
        lambda lay: lay.cep_sweep,
        "cep_sweep",
        "eval-ckm",
        {"params": {"base": {}, "eval_ckm": []}},
        "'params.eval_ckm' must be an object, got []",
    )


def _policy_log_refuse(world: World, entries: dict, fragment: str) -> None:
    """figures on a copy of the trained policy whose ``episodes.parquet`` has metadata ``entries``."""
    root, folder = world.policy_copy()
    path = folder / "episodes.parquet"
    _write_meta(path, {**_meta_of(path), **entries})
    _refused(["figures", "--out", root], root, f"{path}: ckmtool metadata entry {fragment}")
    assert not ArtifactLayout(root).figures_dir.exists()


@check("meta-policy-log-scene")
def _(world):
    _policy_log_refuse(world, {"scene": "city"}, "'scene' must be an object, got \"city\"")


@check("meta-policy-log-seed")
def _(world):
    _policy_log_refuse(
        world, {"seed": 2**63}, "'seed' must be an integer in [0, 2^63) or null, got 9223372036854775808"
    )


@check("meta-policy-log-params")
def _(world):
    _policy_log_refuse(world, {"params": None}, "'params' must be an object, got null")


# ------------------------------------------------------------------------------------------ repeated rows
def _rewrite_rows(path: Path, change) -> Path:
    """Rewrite ``path`` with rows ``change(df)``, its schema and metadata kept."""
    table = pq.read_table(path)
    df = change(table.to_pandas())
    out = pa.Table.from_pandas(df, schema=table.schema, preserve_index=False)
    pq.write_table(out.replace_schema_metadata(table.schema.metadata), path)
    return path


@check("data-duplicated")
def _(world):
    import pandas as pd

    data = _data_copy(world)
    path = _rewrite_rows(data / "pathloss.parquet", lambda df: pd.concat([df, df], ignore_index=True))
    out = world.fresh()
    _refused(
        _train_ckm(world, out, data),
        out,
        f"{path}: rows 0 and 1200 have the same scene_id, trajectory_id, t_s, gu_id (",
        "2400 row(s) repeat a key that the table holds once (duplicated rows?)",
    )
    assert not out.exists()


@check("data-repeated-row")
def _(world):
    def copy_row(df):
        df.iloc[7] = df.iloc[3]
        return df

    data = _data_copy(world)
    path = _rewrite_rows(data / "pathloss.parquet", copy_row)
    out = world.fresh()
    _refused(
        _train_ckm(world, out, data),
        out,
        f"{path}: rows 3 and 7 have the same scene_id, trajectory_id, t_s, gu_id (",
        "2 row(s) repeat",
    )


@check("eval-duplicated")
def _(world):
    root = world.fresh()
    layout = ArtifactLayout(root)
    path = _table(layout.eval_table("summary"), "eval_summary", _meta("eval_summary", "evaluate"), rows=3)
    _refused(
        ["figures", "--out", root],
        root,
        f"{path}: every one of its 3 rows is repeated (1 distinct): the table was duplicated",
    )
    assert not layout.figures_dir.exists()


# ------------------------------------------------------------------------------------------ ckm.json
def _base(world: World):
    from ckmtool.config import read_params_file, resolve

    return resolve(read_params_file(world.params), "base", profile="small")[0]


def _ckm_folder(world: World) -> tuple[Path, Path]:
    """``(root, folder)``: a root whose ``ckm/plain`` is a toy plain CKM of the mission's city."""
    from ckmtool.pipeline.inputs import mission_scene

    out = world.fresh()
    return out, world.toy_ckm(out, "plain", "plain", [mission_scene(_base(world), out).scene_id])


def _train_ckm_policy(out: Path, world: World) -> list:
    return ["train-policy", *world.args(out), "--knowledge", "ckm", "--cep", "5", "--episodes", "2"]


def _edit_info(folder: Path, change, *, sealed: bool) -> dict:
    info = json.loads((folder / "ckm.json").read_text())
    info = change(info)
    (folder / "ckm.json").write_text(json.dumps(seal(info) if sealed else info))
    return info


@check("ckm-json-edited")
def _(world):
    out, folder = _ckm_folder(world)
    _edit_info(folder, lambda m: {**m, "label_mean_db": 1e308}, sealed=False)
    _refused(
        _train_ckm_policy(out, world),
        out,
        "knowledge 'ckm' needs a CKM: ",
        f"CKM {folder}: ckm.json does not match its info_sha256 (modified?)",
    )
    assert not (out / "policy").exists()


@check("ckm-json-unsealed")
def _(world):
    out, folder = _ckm_folder(world)
    _edit_info(folder, lambda m: {k: v for k, v in m.items() if k != "info_sha256"}, sealed=False)
    _refused(
        _train_ckm_policy(out, world),
        out,
        f"CKM {folder} was written by an older ckmtool (its ckm.json is not sealed: no info_sha256); "
        "retrain it",
        "train-ckm",
    )


@check("ckm-save-out-of-range")
def _(world):
    import torch

    from ckmtool.artifacts import ArtifactError
    from ckmtool.ckm.model import Ckm, CkmArchitecture

    folder = world.fresh() / "ckm" / "plain"
    with torch.random.fork_rng(devices=[]):
        ckm = Ckm(CkmArchitecture(width=8, n_blocks=1, scene_dim=4), kind="plain", label_mean_db=1e308)
    with pytest.raises(ArtifactError) as info:
        ckm.save(folder)
    assert str(info.value) == (
        f"CKM {folder}: ckm.json entry 'label_mean_db' = 1e+308 is outside [-300, 0] dB, "
        "the gains of a paper CKM's labels"
    )
    assert not folder.parent.parent.exists()  # nothing written, not even the folder


@check("ckm-json-out-of-range")
def _(world):
    from ckmtool.ckm.model import Ckm

    out, folder = _ckm_folder(world)
    _edit_info(folder, lambda m: {**m, "label_mean_db": 1e308}, sealed=True)
    _refused(
        _train_ckm_policy(out, world),
        out,
        f"CKM {folder}: ckm.json entry 'label_mean_db' = 1e+308 is outside [-300, 0] dB",
    )
    # the other entries, through the API (each sealed, so only its range can refuse it)
    original = {**json.loads((folder / "ckm.json").read_text()), "label_mean_db": -90.0}
    edits = [
        ({"label_std_db": 0.0}, "entry 'label_std_db' = 0.0 is outside (0, 300] dB"),
        ({"cep_m": -1.0}, "entry 'cep_m' = -1.0 is outside [0, 100000] m"),
        ({"kind": "fancy"}, "entry 'kind' = 'fancy' is not a CKM kind (one of robust, plain)"),
        ({"scene_sizes_m": [[0.0, 1000.0, 750.0]]}, "entry 'scene_sizes_m' must be a list of three positive"),
        ({"scene_ids": "abc"}, "entry 'scene_ids' must be a list of strings, got \"abc\""),
        ({"label_mean_db": float("nan")}, "entry 'label_mean_db' must be a finite number, got NaN"),
    ]
    for edit, fragment in edits:
        _edit_info(folder, lambda m, e=edit: {**original, **e}, sealed=True)
        with pytest.raises(ValueError) as info:
            Ckm.load(folder)
        assert str(info.value).startswith(f"CKM {folder}: ckm.json {fragment}"), (edit, str(info.value))
    # sizes: far too large a network, or weights of another shape, are refused before it is built
    arch = original["architecture"]
    _edit_info(folder, lambda m: {**original, "architecture": {**arch, "width": 10**7}}, sealed=True)
    with pytest.raises(ValueError, match=r"ckm.json architecture width = 10000000 is above 1000000"):
        Ckm.load(folder)
    _edit_info(folder, lambda m: {**original, "architecture": {**arch, "width": 500_000}}, sealed=True)
    with pytest.raises(ValueError, match=r"the weights in model.pt do not fit the architecture in ckm.json"):
        Ckm.load(folder)


# ------------------------------------------------------------------------------------------ symbolic links
def _link_to_copy(path: Path, elsewhere: Path) -> Path:
    """Replace ``path`` by a symbolic link to a copy of its bytes in ``elsewhere`` (same SHA-256)."""
    elsewhere.mkdir(parents=True, exist_ok=True)
    target = elsewhere / path.name
    shutil.move(path, target)
    path.symlink_to(target)
    return target


@check("ckm-symlink")
def _(world):
    out, folder = _ckm_folder(world)
    target = _link_to_copy(folder / "model.pt", world.fresh())
    _refused(
        _train_ckm_policy(out, world),
        out,
        f"CKM {folder}: model.pt is a symbolic link (to {target}); "
        "the files of this folder are read only as they are",
    )


@check("policy-symlink")
def _(world):
    out, folder = world.policy_copy()
    target = _link_to_copy(folder / "episodes.parquet", world.fresh())
    _refused(
        ["evaluate", *world.args(out), *ONE_SEED, "--n-episodes", "1", "--policies", "oracle-cep0"],
        out,
        f"policy {folder}: episodes.parquet is a symbolic link (to {target})",
    )


test_case, test_every_case_has_a_check = RELIABILITY.tests()
