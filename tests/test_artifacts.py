import json

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from ckmtool.artifacts import (
    OBJECT,
    TEXT,
    ArtifactError,
    Shape,
    check_duplicates,
    check_entries,
    check_seal,
    optional,
    provenance,
    read_frame,
    read_meta,
    read_table,
    refuse_linked_files,
    seal,
    write_table,
)
from ckmtool.scene import Scene, SceneParams, read_scene, write_scene


def _scene_table(tmp_path, rng):
    s = Scene.random(SceneParams(n_buildings=4, n_plants=2), rng)
    path = write_scene(
        s, tmp_path / "scene.parquet", meta=provenance(stage="t", schema="scene", params={}, seed=1)
    )
    return s, path


def test_scene_round_trip_and_metadata(tmp_path, rng):
    s, path = _scene_table(tmp_path, rng)
    assert read_scene(path) == s
    meta = read_meta(path)
    assert meta["stage"] == "t" and meta["schema"] == "scene" and meta["seed"] == 1
    assert {"ckmtool_version", "git_commit", "params", "inputs"} <= set(meta)


def test_input_hashes_are_recorded(tmp_path):
    src = tmp_path / "in.txt"
    src.write_text("abc")
    meta = provenance(stage="t", schema="scene", params={}, seed=0, inputs=[src])
    # sha256("abc")
    assert meta["inputs"]["in.txt"] == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"


def test_foreign_parquet_is_refused(tmp_path):
    p = tmp_path / "foreign.parquet"
    pq.write_table(pa.table({"a": [1, 2]}), p)
    with pytest.raises(ArtifactError, match="not a ckmtool artifact"):
        read_table(p, schema="scene")


def test_corrupt_file_is_refused(tmp_path):
    p = tmp_path / "corrupt.parquet"
    p.write_bytes(b"PAR1 this is not parquet")
    with pytest.raises(ArtifactError, match="not a readable Parquet"):
        read_table(p, schema="scene")


def test_wrong_schema_and_missing_file(tmp_path, rng):
    _, path = _scene_table(tmp_path, rng)
    with pytest.raises(ArtifactError, match="expected 'pathloss'"):
        read_table(path, schema="pathloss")
    with pytest.raises(ArtifactError, match="not found"):
        read_table(tmp_path / "nope.parquet", schema="scene")


def test_nan_is_refused(tmp_path, rng):
    s, _ = _scene_table(tmp_path, rng)
    df = s.to_frame()
    df.loc[0, "height_m"] = np.nan
    p = write_table(df, tmp_path / "nan.parquet", schema="scene", meta={})
    with pytest.raises(ArtifactError, match="NaN"):
        read_table(p, schema="scene")


def test_tampered_column_type(tmp_path, rng):
    s, _ = _scene_table(tmp_path, rng)
    df = s.to_frame()
    table = pa.Table.from_pandas(df.assign(height_m=df["height_m"].astype(str)), preserve_index=False)
    table = table.replace_schema_metadata({b"ckmtool": json.dumps({"schema": "scene"}).encode()})
    p = tmp_path / "typed.parquet"
    pq.write_table(table, p)
    with pytest.raises(ArtifactError, match="height_m.*has type (large_)?string"):
        read_table(p, schema="scene")


def test_failed_write_leaves_nothing(tmp_path):
    df = pd.DataFrame({"kind": ["building"], "x_min_m": [0.0]})  # columns missing
    with pytest.raises(ArtifactError):
        write_table(df, tmp_path / "x.parquet", schema="scene", meta={})
    bad = pd.DataFrame(
        {
            "kind": ["building"],
            "x_min_m": ["zero"],
            "y_min_m": [0.0],
            "x_max_m": [1.0],
            "y_max_m": [1.0],
            "height_m": [1.0],
            "footprint_x_m": [[]],
            "footprint_y_m": [[]],
            "material": [""],
        }
    )
    with pytest.raises((pa.ArrowInvalid, pa.ArrowTypeError)):
        write_table(bad, tmp_path / "y.parquet", schema="scene", meta={})
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------------------ metadata shape
def _with_meta(path, meta):
    table = pq.read_table(path)
    raw = meta if isinstance(meta, bytes) else json.dumps(meta).encode()
    pq.write_table(table.replace_schema_metadata({b"ckmtool": raw}), path)
    return path


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda m: b"\xff\xfe", "ckmtool metadata is corrupt (not JSON)"),
        (lambda m: b"[" * 100_000, "ckmtool metadata is corrupt (not JSON)"),
        (lambda m: "scene", 'ckmtool metadata must be a JSON object, got a string ("scene")'),
        (lambda m: 5, "ckmtool metadata must be a JSON object, got a number (5)"),
        (
            lambda m: {k: v for k, v in m.items() if k != "schema"},
            "ckmtool metadata lacks the entry 'schema'",
        ),
        (
            lambda m: {**m, "schema": ["scene"]},
            "ckmtool metadata entry 'schema' must be a string, got [\"scene\"]",
        ),
        (lambda m: {**m, "seed": True}, "entry 'seed' must be an integer in [0, 2^63) or null, got true"),
        (lambda m: {**m, "params": {"base": []}}, "entry 'params.base' must be an object, got []"),
        (lambda m: {**m, "inputs": {"a.txt": 1}}, "entry 'inputs.a.txt' must be a string, got 1"),
        (lambda m: {**m, "run_id": 7}, "entry 'run_id' must be a string, got 7"),
        (lambda m: {**m, "scene": {**m["scene"], "seed": 1.5}}, "entry 'scene.seed' must be an integer"),
        (
            lambda m: {**m, "scene": {**m["scene"], "size_m": [1, 2, float("inf")]}},
            "entry 'scene.size_m' must be",
        ),
        (lambda m: {**m, "backend": {"name": None}}, "entry 'backend.name' must be a string, got null"),
        (lambda m: {**m, "trial": []}, "entry 'trial' must be an object, got []"),
    ],
)
def test_every_reader_checks_the_metadata_shape(tmp_path, rng, change, message):
    _, path = _scene_table(tmp_path, rng)
    _with_meta(path, change(read_meta(path)))
    for read in (
        read_meta,
        lambda p: read_table(p, schema="scene"),
        lambda p: read_frame(p, schema="scene"),
        read_scene,
    ):
        with pytest.raises(ArtifactError) as info:
            read(path)
        assert str(info.value).startswith(f"{path}: ") and message in str(info.value), str(info.value)
        assert "\n" not in str(info.value)


def test_a_scene_table_needs_its_scene_entry(tmp_path, rng):
    _, path = _scene_table(tmp_path, rng)
    meta = read_meta(path)
    _with_meta(path, {**meta, "scene": {"size_m": meta["scene"]["size_m"]}})
    read_table(path, schema="scene")  # a table like any other
    with pytest.raises(ArtifactError, match=f"{path}: ckmtool metadata lacks the entry 'scene.seed'"):
        read_scene(path)


def test_unknown_entries_are_kept_and_malformed_metadata_is_never_written(tmp_path, rng):
    s, path = _scene_table(tmp_path, rng)
    _with_meta(path, {**read_meta(path), "note": [1, "x"]})
    assert read_meta(path)["note"] == [1, "x"]
    for meta in ({"seed": "x"}, {"params": []}, {"scene": "city"}):
        with pytest.raises(ArtifactError, match="ckmtool metadata entry"):
            write_table(s.to_frame(), tmp_path / "bad.parquet", schema="scene", meta=meta)
    assert not (tmp_path / "bad.parquet").exists()


def test_check_entries_names_the_nested_entry():
    spec = {"a": {"b": TEXT, "*": OBJECT}, "n": optional(TEXT)}
    assert check_entries({"a": {"b": "x", "c": {}}, "n": None, "z": 1}, spec, where="w", what="info") == {
        "a": {"b": "x", "c": {}},
        "n": None,
        "z": 1,
    }
    with pytest.raises(ArtifactError, match=r"^w: info entry 'a.c' must be an object, got 3$"):
        check_entries({"a": {"c": 3}}, spec, where="w", what="info")
    with pytest.raises(ArtifactError, match=r"^w: info lacks the entry 'a.b'$"):
        check_entries({"a": {}}, spec, where="w", what="info", required=("a.b",))
    with pytest.raises(ArtifactError, match=r'must be nothing, got "x{56}\.\.\.$'):  # a long value is cut
        check_entries(
            {"a": {"b": "x" * 200}}, {"a": {"b": Shape("nothing", lambda v: False)}}, where="w", what="i"
        )


# ------------------------------------------------------------------------------------------ repeated rows
def test_a_repeated_key_is_refused(tmp_path, rng):
    s, _ = _scene_table(tmp_path, rng)
    df = s.to_frame()
    p = write_table(
        pd.concat([df, df.iloc[[1]]], ignore_index=True), tmp_path / "dup.parquet", schema="scene", meta={}
    )
    with pytest.raises(ArtifactError, match=rf"rows 1 and {len(df)} have the same kind, x_min_m, "):
        read_table(p, schema="scene")


def test_a_table_without_a_key_is_refused_only_when_duplicated_whole():
    whole = pd.DataFrame({"a": [1, 1, 2, 2], "b": ["x", "x", "y", "y"]})
    with pytest.raises(
        ArtifactError, match="every one of its 4 rows is repeated [(]2 distinct[)]: the table was duplicated"
    ):
        check_duplicates(whole, "t")
    check_duplicates(pd.concat([whole, pd.DataFrame({"a": [3], "b": ["z"]})]), "t")  # one distinct row: kept
    check_duplicates(whole, "t", key=())  # positional rows may repeat
    check_duplicates(whole.iloc[:1], "t")


# ------------------------------------------------------------------------------------------ sealed folders
def test_seal_and_linked_files(tmp_path):
    info = seal({"a": 1, "b": [1.5, None]})
    check_seal(info, where="w", info_name="i.json")
    with pytest.raises(ArtifactError, match="^w: i.json does not match its info_sha256 [(]modified[?][)]$"):
        check_seal({**info, "a": 2}, where="w", info_name="i.json")
    (tmp_path / "f").write_text("x")
    refuse_linked_files(tmp_path, where="w")
    (tmp_path / "g").symlink_to(tmp_path / "f")
    with pytest.raises(ArtifactError, match=f"^w: g is a symbolic link [(]to {tmp_path / 'f'}[)]"):
        refuse_linked_files(tmp_path, where="w")


def test_the_commit_is_the_one_of_the_first_ask(monkeypatch):
    """A stage pins the commit at its start: a later ask (a table written after a commit was made
    meanwhile) gets the same answer, even when git would now say otherwise."""
    import subprocess

    from ckmtool import artifacts

    artifacts.git_commit.cache_clear()
    first = artifacts.git_commit()

    def moved(*args, **kwargs):
        return subprocess.CompletedProcess(args, 0, stdout="f" * 40 + "\n", stderr="")

    monkeypatch.setattr(subprocess, "run", moved)
    assert artifacts.git_commit() == first
    artifacts.git_commit.cache_clear()
    assert artifacts.git_commit() == "f" * 40
    artifacts.git_commit.cache_clear()
