"""Stage-level atomicity (issue 12, item 2): a stage's output set appears whole or not at all.

Unit tests of :func:`ckmtool.artifacts.atomic_folder` and the run ids, then kill tests: ``gen-data``,
``train-ckm`` and ``evaluate`` run as subprocesses with the test hook ``CKMTOOL_TEST_PAUSE_S`` (a
sleep after each file written into a staging folder), are SIGKILLed after their first new file,
and must leave the previous output set untouched; the rerun completes and removes the leftovers.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from cli_args import ok as _ok
from cli_args import small
from typer.testing import CliRunner

from ckmtool import artifacts
from ckmtool.artifacts import (
    ArtifactError,
    atomic_folder,
    check_one_run,
    is_temp_name,
    read_meta,
    remove_stale_temps,
    run_id,
)
from ckmtool.layout import EVAL_TABLES, ArtifactLayout
from ckmtool.pipeline.inputs import load_dataset
from stages.cli import app

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()
TINY_DATA = [
    "--n-uav-positions",
    "60",
    "--trajectory-steps",
    "5",
    "--users-per-batch",
    "5",
]  # 60 users: >= 5 per split
TINY_CKM = ["--epochs", "1", "--batch-size", "256"]
TINY_EVAL = ["--policies", "planner,greedy", "--no-dynamic"]
KILL_WAIT_S = 240
"""How long a kill test waits for the stage's first staged file (a loaded 2-core machine is slow). [s]"""


# ------------------------------------------------------------------------------------------ units
def test_a_failure_inside_the_block_keeps_the_old_folder(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "a.txt").write_text("old")
    with pytest.raises(RuntimeError), atomic_folder(target) as tmp:
        (tmp / "a.txt").write_text("new")
        raise RuntimeError("boom")
    assert (target / "a.txt").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2", "two-renames"])
def test_the_new_set_replaces_the_old_and_foreign_files_stay(tmp_path, monkeypatch, exchange):
    if not exchange:
        monkeypatch.setattr(artifacts, "_exchange", lambda a, b: False)
    target = tmp_path / "out"
    (target / "sub").mkdir(parents=True)
    (target / "a.parquet").write_text("old a")
    (target / "stale.parquet").write_text("old, not written again")
    (target / "notes.txt").write_text("mine")
    (target / "sub" / "x.txt").write_text("mine too")
    (target / ".a.parquet.abcd1234.tmp").write_text("junk of a killed write")
    with atomic_folder(target, owned=lambda name: name.endswith(".parquet")) as tmp:
        (tmp / "a.parquet").write_text("new a")
        assert (target / "a.parquet").read_text() == "old a"  # nothing visible before the swap
    assert sorted(p.name for p in target.iterdir()) == ["a.parquet", "notes.txt", "sub"]
    assert (target / "a.parquet").read_text() == "new a"
    assert (target / "notes.txt").read_text() == "mine" and (
        target / "sub" / "x.txt"
    ).read_text() == "mine too"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    with atomic_folder(target) as tmp:  # a folder of its stage alone: nothing carried over
        (tmp / "b").write_text("b")
    assert [p.name for p in target.iterdir()] == ["b"]


def test_only_exact_temporary_names_are_removed(tmp_path):
    target = tmp_path / "data"
    target.mkdir()
    stale = [".data.tmp-abc_1234", ".data.old-zz99yy88", ".data.a1b2c3d4.tmp"]
    kept = [".data.tmp-short", ".data2.tmp-abcdefgh", ".data.tmp-abcdefgh.tmp-abcdefgh", "data.tmp-abcdefgh"]
    for name in stale[:2] + kept[:3]:
        (tmp_path / name).mkdir()
        (tmp_path / name / "f").write_text("x")
    (tmp_path / stale[2]).write_text("x")
    (tmp_path / kept[3]).write_text("x")
    removed = remove_stale_temps(target)
    assert sorted(p.name for p in removed) == sorted(stale)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["data", *kept])
    assert all(is_temp_name(n) for n in stale) and not is_temp_name("data")


@pytest.mark.parametrize("exchange", [True, False], ids=["renameat2", "two-renames"])
def test_a_linked_target_is_refused_before_anything_is_made(tmp_path, monkeypatch, exchange):
    if not exchange:
        monkeypatch.setattr(artifacts, "_exchange", lambda a, b: False)
    base = tmp_path / "base" / "data"
    base.mkdir(parents=True)
    (base / "a.parquet").write_text("the base artifacts' data")
    root = tmp_path / "trial"
    root.mkdir()
    (root / "data").symlink_to(base, target_is_directory=True)
    with pytest.raises(ArtifactError, match="is a symbolic link .* never writes through a link"):
        with atomic_folder(root / "data", owned=lambda name: name.endswith(".parquet")):
            raise AssertionError("the block must not run")
    with pytest.raises(ArtifactError, match="is a symbolic link"):
        artifacts.swap_in(tmp_path / "anything", root / "data")
    assert (root / "data").is_symlink() and (base / "a.parquet").read_text() == "the base artifacts' data"
    assert sorted(p.name for p in root.iterdir()) == ["data"]  # no .data.tmp- entry
    assert sorted(p.name for p in base.parent.iterdir()) == ["data"]


def test_make_dirs_records_only_the_folders_it_made(tmp_path):
    (tmp_path / "there").mkdir()
    with artifacts.record_created() as outer:
        artifacts.make_dirs(tmp_path / "there")
        with artifacts.record_created() as inner:
            artifacts.make_dirs(tmp_path / "there" / "a" / "b")
        artifacts.make_dirs(tmp_path / "there" / "a" / "b" / "c")
        with atomic_folder(tmp_path / "there" / "out") as tmp:
            (tmp / "f").write_text("x")
    there = tmp_path / "there"
    assert inner == [there / "a", there / "a" / "b"]
    assert outer[:3] == [there / "a", there / "a" / "b", there / "a" / "b" / "c"]
    assert outer[3].name.startswith(".out.tmp-") and not outer[3].exists()  # the swapped-in staging folder
    artifacts.make_dirs(tmp_path / "unrecorded")  # no block open: nothing to record into
    with pytest.raises(OSError):
        (tmp_path / "file").write_text("x")
        artifacts.make_dirs(tmp_path / "file" / "sub")


def test_run_id_is_deterministic_and_follows_the_content():
    meta = {"stage": "s", "schema": "a", "params": {"x": 1}, "seed": 0}
    df = pd.DataFrame({"a": [1.0, 2.0], "b": ["x", "y"]})
    rid = run_id(meta, [df])
    assert len(rid) == 16 and rid == run_id({**meta, "schema": "b"}, [df.copy()])  # one id per run
    assert rid != run_id(meta, [df.assign(a=[1.0, 2.5])])  # other rows
    assert rid != run_id({**meta, "seed": 1}, [df])  # other provenance
    assert rid != run_id(meta, [df, df])  # another set


def test_check_one_run_names_two_files_of_different_runs(tmp_path):
    a, b, c = (tmp_path / f"{n}.parquet" for n in "abc")
    assert check_one_run({a: {"run_id": "1"}, b: {"run_id": "1"}}, stage="evaluate") == "1"
    assert check_one_run({a: {}, b: {}}, stage="evaluate") is None  # an older ckmtool: no ids
    with pytest.raises(ArtifactError, match=r"a.parquet \(run 1\) and c.parquet \(run 2\).*ckmtool evaluate"):
        check_one_run({a: {"run_id": "1"}, b: {"run_id": "1"}, c: {"run_id": "2"}}, stage="evaluate")
    with pytest.raises(ArtifactError, match="without id"):
        check_one_run({a: {"run_id": "1"}, b: {}}, stage="evaluate")


# ------------------------------------------------------------------------------------------ kill tests
@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    """gen-data (seed 1) on the small profile, tiny: the previous output set of the kill tests."""
    root = tmp_path_factory.mktemp("kill")
    params = root / "params.yaml"
    shutil.copy(ROOT / "params.yaml", params)
    _ok(["gen-data", *small(params, root / "art"), *TINY_DATA, "--seed", "1"])
    return params, root / "art"


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {
        p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


def _temps(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if is_temp_name(p.name)]


def _kill_mid_write(args: list[str], target: Path) -> Path:
    """Start ``ckmtool <args>`` with the test hook, SIGKILL it once a file is complete in the staging
    folder of ``target`` (a second one would follow); returns that file."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "CKMTOOL_NO_PROGRESS": "1", artifacts.TEST_PAUSE_ENV: "600"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "stages.cli", *args],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + KILL_WAIT_S
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            staged = [
                f
                for d in target.parent.glob(f".{target.name}.tmp-*")
                for f in d.iterdir()
                if not is_temp_name(f.name)
            ]
            if staged:
                proc.send_signal(signal.SIGKILL)
                proc.wait()
                return staged[0]
            time.sleep(0.05)
        pytest.fail(f"no staged file of {target} after {KILL_WAIT_S} s: {proc.communicate()[1]!r}")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _check_killed(root: Path, target: Path, before: dict[str, bytes], staged: Path) -> None:
    """The previous set is untouched, the staging folder is the killed run's leftover."""
    assert _snapshot(target) == before, f"{target} changed although the run was killed"
    assert staged.parent.exists() and is_temp_name(staged.parent.name)
    assert _temps(root), "the kill left no staging folder: it did not happen mid-write"


def test_gen_data_killed_mid_write_keeps_the_old_set(data_root, tmp_path):
    params, src = data_root
    root = tmp_path / "art"
    shutil.copytree(src, root)
    layout = ArtifactLayout(root)
    before = _snapshot(layout.data_dir)
    old_id = read_meta(layout.pathloss())["run_id"]
    args = ["gen-data", *small(params, root), *TINY_DATA, "--seed", "2"]
    staged = _kill_mid_write(args, layout.data_dir)
    assert read_meta(staged)["run_id"] != old_id  # the killed run wrote another set
    _check_killed(root, layout.data_dir, before, staged)
    load_dataset(layout.pathloss(damaged=True))  # the old pair still reads as one run

    _ok(args)  # the rerun completes and removes what the killed run left
    assert _temps(root) == []
    tables = {p: read_meta(p) for p in layout.data_dir.glob("*.parquet")}
    assert len(tables) == 4 and check_one_run(tables, stage="gen-data") not in (None, old_id)


def test_train_ckm_killed_mid_write_keeps_the_old_ckm(data_root, tmp_path):
    from ckmtool.ckm.model import Ckm

    params, src = data_root
    root = tmp_path / "art"
    shutil.copytree(src, root)
    layout = ArtifactLayout(root)
    seed = ["--seed", "1"]  # the master seed of the data (data_root)
    _ok(["train-ckm", *small(params, root), *seed, "--kind", "robust", *TINY_CKM])
    target = layout.ckm("robust-cep5")
    before = _snapshot(target)
    args = ["train-ckm", *small(params, root), *seed, "--kind", "robust", "--epochs", "2"]
    args += ["--batch-size", "256"]
    staged = _kill_mid_write(args, target)
    _check_killed(root, target, before, staged)
    assert Ckm.load(target).training["epochs_run"] == 1  # the old map, whole

    _ok(args)
    assert _temps(root) == [] and not layout.checkpoint("ckm", "robust-cep5").exists()
    assert Ckm.load(target).training["epochs_run"] == 2
    assert len(pd.read_parquet(target / "log.parquet")) == 2


def test_evaluate_killed_mid_write_keeps_the_old_set_and_figures_refuse_a_mix(data_root, tmp_path):
    params, src = data_root
    root = tmp_path / "art"
    shutil.copytree(src, root)
    layout = ArtifactLayout(root)
    _ok(["evaluate", *small(params, root), *TINY_EVAL, "--n-episodes", "2"])
    before = _snapshot(layout.eval_dir)
    old_episodes = layout.eval_table("episodes").read_bytes()
    args = ["evaluate", *small(params, root), *TINY_EVAL, "--n-episodes", "3"]
    staged = _kill_mid_write(args, layout.eval_dir)
    _check_killed(root, layout.eval_dir, before, staged)
    _ok(["figures", "--out", str(root)])  # the old set draws

    _ok(args)
    assert _temps(root) == []
    written = sorted(p.name for p in layout.eval_dir.iterdir())
    assert written == sorted([*(f"{n}.parquet" for n in EVAL_TABLES), "summary.md", "metrics.json"])
    tables = {layout.eval_table(n): read_meta(layout.eval_table(n)) for n in EVAL_TABLES}
    assert check_one_run(tables, stage="evaluate") is not None
    assert len(pd.read_parquet(layout.eval_table("episodes"))) == 2 * 3

    layout.eval_table("episodes").write_bytes(old_episodes)  # a mixed set, made by hand
    figures_before = _snapshot(layout.figures_dir)
    r = runner.invoke(app, ["figures", "--out", str(root)])
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert (
        len(lines) == 1
        and lines[0].startswith("error:")
        and "different runs of `ckmtool evaluate`" in lines[0]
    )
    assert _snapshot(layout.figures_dir) == figures_before  # nothing drawn from the mix
