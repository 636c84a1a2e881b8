"""What the stages really read and write, against ``dvc.yaml`` (issue 12 items 7 and 4).

The chain of ``dvc.yaml`` runs twice on the small profile with tiny sizes, each stage with its
``dvc.yaml`` command (``artifacts`` moved to a temporary root, ``--profile small`` and the options
of :data:`TINY` added):

- run A, every stage a subprocess under ``strace -f`` (system calls ``open``/``openat``): a file
  under the root opened read-only is a *read*; a file that is new or changed (inode, size, mtime)
  after the stage is a *write*. Every read must be a declared dep, every write a declared out
  (metrics included), every declared artifact dep must be read;
- run B, in-process, into another root: every file must have the same bytes as in run A (no
  temporary name, path or wall-clock value in a tracked file).

Not every policy run of the ``train-policy`` foreach is trained: :data:`POLICY_RUNS` (one per CKM
kind a knowledge reads; the foreach items share one deps list) and ``evaluate`` flies those.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from test_dvc import DVC, STAGES, _covers, _paths
from typer.testing import CliRunner

from ckmtool.artifacts import is_temp_name
from stages.cli import app

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = "artifacts"
POLICY_RUNS = ("ckm-cep5", "pec-cep5")
"""The train-policy runs exercised: ckm reads the plain CKM, pec the robust one."""
TINY = {
    "gen-data": ["--n-uav-positions", "100", "--trajectory-steps", "10", "--users-per-batch", "8"]
    + ["--set", "gen_data.damaged_n_uav_positions=100"],  # 80 damaged-city users: >= 5 per split
    "train-ckm": ["--epochs", "1", "--batch-size", "256"],
    "train-ckm-seed": ["--epochs", "1", "--batch-size", "256"],
    "train-ckm-damaged": ["--epochs", "1", "--batch-size", "256"],
    "update-ckm": ["--epochs", "1", "--batch-size", "256"],
    "eval-ckm": ["--ceps", "0,5", "--set", "eval_ckm.max_test_rows=100"]
    + ["--set", "eval_ckm.baseline_train_rows=200"],
    "train-policy": ["--episodes", "2", "--n-envs", "2", "--imitation-missions", "0"],
    "evaluate": ["--policies", f"planner,greedy,{','.join(POLICY_RUNS)}", "--dynamic-os", "planner-os-cep5"]
    + ["--n-episodes", "2", "--policy-seeds", ""],  # the top level trains no replicate (policy_seeds [])
    "figures": [],
}
"""Options added to each stage group's dvc.yaml command (after it: they win)."""
UNTRACKED = ("timings/",)
"""Written on purpose outside every DVC output: wall-clock timings change every run (item 4)."""
INTERNAL = (".checkpoints/",)
"""Resumable state of a running stage, read on resume and removed when the stage finishes."""
STRACE = shutil.which("strace")


def _commands(root: Path) -> list[tuple[str, str, list[str]]]:
    """``(dvc stage, group, arguments after 'ckmtool')`` in dvc.yaml order, artifacts under ``root``."""

    def moved(word: str) -> str:
        if word == ARTIFACTS or word.startswith(f"{ARTIFACTS}/"):
            return str(root / word[len(ARTIFACTS) + 1 :]) if word != ARTIFACTS else str(root)
        return str(ROOT / word) if word == "params.yaml" else word

    out = []
    for name, (group, stage) in STAGES.items():
        if group == "train-policy" and name.split("@", 1)[1] not in POLICY_RUNS:
            continue
        words = [moved(w) for w in shlex.split(stage["cmd"])[1:]]
        profile = ["--profile", "small"] if "--params" in words else []
        out.append((name, group, [*words, *profile, *TINY[group]]))
    return out


def _state(root: Path) -> dict[str, tuple[int, int, int]]:
    """``{relative path: (inode, size, mtime)}`` of every file under ``root``."""
    out = {}
    for p in root.rglob("*"):
        if p.is_file():
            st = p.stat()
            out[p.relative_to(root).as_posix()] = (st.st_ino, st.st_size, st.st_mtime_ns)
    return out


# ---------------------------------------------------------------------- strace
_OPEN = re.compile(
    r'^(\d+)\s+(open|openat)\((?:(?:AT_FDCWD|-?\d+), )?"((?:[^"\\]|\\.)*)", ([A-Z0-9_|]+)(.*)$'
)
_RESUMED = re.compile(r"^(\d+)\s+<\.\.\. (?:open|openat) resumed>.*= (-?\d+)")
_RESULT = re.compile(r"= (-?\d+)(?: [A-Z]+.*)?$")
_WRITE_FLAGS = ("O_WRONLY", "O_RDWR", "O_CREAT", "O_DIRECTORY")


def strace_usable() -> str | None:
    """None when ``strace`` can trace here, else why not."""
    if STRACE is None:
        return "strace is not installed"
    r = subprocess.run([STRACE, "-f", "-qq", "-o", os.devnull, "true"], capture_output=True, text=True)
    return None if r.returncode == 0 else f"strace cannot trace here (ptrace refused?): {r.stderr.strip()}"


def read_files(log: Path, root: Path) -> set[str]:
    """Files under ``root`` (relative) opened read-only, successfully, in a strace log."""
    root_text = os.path.realpath(root) + os.sep
    pending: dict[str, tuple[str, str]] = {}
    reads = set()

    def done(path: str, flags: str, result: int) -> None:
        full = os.path.normpath(path)
        if result >= 0 and full.startswith(root_text) and not any(f in flags for f in _WRITE_FLAGS):
            reads.add(full[len(root_text) :])

    for line in log.read_text(errors="replace").splitlines():
        m = _OPEN.match(line)
        if m:
            pid, _, path, flags, rest = m.groups()
            if rest.rstrip().endswith("<unfinished ...>"):
                pending[pid] = (path, flags)
            elif (r := _RESULT.search(rest)) is not None:
                done(path, flags, int(r.group(1)))
            continue
        m = _RESUMED.match(line)
        if m and m.group(1) in pending:
            done(*pending.pop(m.group(1)), int(m.group(2)))
    return reads


def _is_artifact(root: Path, rel: str) -> bool:
    """Whether a path opened under ``root`` is an artifact file: not a folder (``shutil.rmtree`` opens
    folders without ``O_DIRECTORY``), not inside a staging folder, not a checkpoint."""
    parts = rel.split("/")
    return not ((root / rel).is_dir() or rel.startswith(INTERNAL) or any(is_temp_name(p) for p in parts))


# ---------------------------------------------------------------------- the two runs
@pytest.fixture(scope="module")
def traced(tmp_path_factory):
    """Run A: ``{stage: {"group", "reads", "writes"}}``, the root and whether strace traced it."""
    base = tmp_path_factory.mktemp("io")
    root = base / "run-a"
    why_not = strace_usable()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "CKMTOOL_NO_PROGRESS": "1"}
    stages = {}
    for name, group, args in _commands(root):
        log = base / f"{name}.strace"
        trace = [] if why_not else [STRACE, "-f", "-qq", "-e", "trace=open,openat", "-o", str(log)]
        before = _state(root) if root.exists() else {}
        r = subprocess.run(
            [*trace, sys.executable, "-m", "stages.cli", *args],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
        )
        assert r.returncode == 0, f"{name}: {' '.join(args)}\n{r.stderr[-3000:]}"
        after = _state(root)
        writes = {p for p, s in after.items() if before.get(p) != s}
        reads = set() if why_not else {r for r in read_files(log, root) if _is_artifact(root, r)}
        stages[name] = {"group": group, "reads": reads, "writes": writes}
    return stages, root, why_not


@pytest.fixture(scope="module")
def replayed(traced, tmp_path_factory):
    """Run B: the same commands in-process, into another root."""
    root = tmp_path_factory.mktemp("io-b") / "run-b"
    runner = CliRunner()
    for name, _, args in _commands(root):
        r = runner.invoke(app, args, catch_exceptions=False)
        assert r.exit_code == 0, f"{name}: {r.output}"
    return root


@pytest.fixture
def io(traced):
    stages, root, why_not = traced
    if why_not:
        pytest.skip(why_not)
    return stages, root


def _dvc_path(rel: str) -> str:
    return f"{ARTIFACTS}/{rel}"


def _declared(name: str, key: str) -> list[str]:
    return _paths(STAGES[name][1].get(key))


# ---------------------------------------------------------------------- item 7: the graph
def test_every_file_a_stage_reads_is_a_declared_dependency(io):
    stages, _ = io
    missing = {}
    for name, s in stages.items():
        deps = _declared(name, "deps")
        own = s["writes"]
        for rel in sorted(s["reads"]):
            if rel in own:
                continue  # what it wrote itself (the stage module prints a table it wrote)
            if not any(_covers(d, _dvc_path(rel)) for d in deps):
                missing.setdefault(name, []).append(_dvc_path(rel))
    assert missing == {}, f"reads that dvc.yaml does not declare as deps: {missing}"


def test_every_file_a_stage_writes_is_a_declared_output(io):
    stages, _ = io
    undeclared = {}
    for name, s in stages.items():
        outs = _declared(name, "outs") + _declared(name, "metrics") + _declared(name, "plots")
        for rel in sorted(s["writes"]):
            if rel.startswith(UNTRACKED):
                continue
            if not any(_covers(o, _dvc_path(rel)) for o in outs):
                undeclared.setdefault(name, []).append(_dvc_path(rel))
    assert undeclared == {}, f"writes that dvc.yaml does not declare as outs: {undeclared}"


def test_every_declared_artifact_dependency_is_read(io):
    """Per stage group: the foreach items of train-policy share one deps list, and each run reads
    only the CKM its knowledge needs, so the group's runs together must read every dep."""
    stages, _ = io
    reads, deps = {}, {}
    for name, s in stages.items():
        reads.setdefault(s["group"], set()).update(_dvc_path(r) for r in s["reads"])
        deps.setdefault(s["group"], set()).update(
            d for d in _declared(name, "deps") if d.startswith(ARTIFACTS)
        )
    unread = {
        group: sorted(d for d in ds if not any(_covers(d, r) for r in reads[group]))
        for group, ds in deps.items()
    }
    assert {g: u for g, u in unread.items() if u} == {}, "declared deps that the stage never read"


def test_every_stage_wrote_its_declared_outputs(io):
    stages, _ = io
    empty = {}
    for name, s in stages.items():
        for out in _declared(name, "outs") + _declared(name, "metrics"):
            if not any(_covers(out, _dvc_path(w)) for w in s["writes"]):
                empty.setdefault(name, []).append(out)
    assert empty == {}, f"declared outputs the stage did not write: {empty}"
    top = _paths(DVC.get("metrics")) + _paths(DVC.get("plots"))  # top-level: inside some output
    produced = {_dvc_path(w) for s in stages.values() for w in s["writes"]}
    assert [p for p in top if p not in produced] == []


def test_the_strace_parser_sees_reads_and_ignores_writes(tmp_path):
    root = tmp_path / "art"
    log = tmp_path / "log"
    log.write_text(
        f'7 openat(AT_FDCWD, "{root}/data/scene.parquet", O_RDONLY|O_CLOEXEC) = 3\n'
        f'7 openat(AT_FDCWD, "{root}/data/missing.parquet", O_RDONLY|O_CLOEXEC) = -1 ENOENT (No such file)\n'
        f'7 openat(AT_FDCWD, "{root}/eval/x.parquet", O_WRONLY|O_CREAT|O_TRUNC|O_CLOEXEC, 0666) = 4\n'
        f'8 openat(AT_FDCWD, "{root}/policy", O_RDONLY|O_NONBLOCK|O_CLOEXEC|O_DIRECTORY) = 5\n'
        f'8 openat(AT_FDCWD, "{root}/ckm/plain/model.pt", O_RDONLY|O_CLOEXEC <unfinished ...>\n'
        f'9 openat(AT_FDCWD, "/usr/lib/x.so", O_RDONLY|O_CLOEXEC) = 6\n'
        "8 <... openat resumed>) = 7\n"
        f'9 open("{root}/ckm/plain/ckm.json", O_RDONLY) = 8\n'
    )
    assert read_files(log, root) == {"data/scene.parquet", "ckm/plain/model.pt", "ckm/plain/ckm.json"}


# ---------------------------------------------------------------------- item 4: the same bytes
def test_two_runs_into_two_folders_write_the_same_bytes(traced, replayed):
    _, root_a, _ = traced
    root_b = replayed

    def tracked(root: Path) -> dict[str, bytes]:
        return {
            p.relative_to(root).as_posix(): p.read_bytes()
            for p in sorted(root.rglob("*"))
            if p.is_file() and not p.relative_to(root).as_posix().startswith(UNTRACKED)
        }

    a, b = tracked(root_a), tracked(root_b)
    assert sorted(a) == sorted(b)
    assert len(a) > 40  # data, 3 CKMs, ckm_eval, 2 policies, eval, figures
    assert [rel for rel in a if a[rel] != b[rel]] == [], "files whose bytes differ between the runs"
    with_path = [rel for rel, data in a.items() if str(root_a).encode() in data or b"/run-a" in data]
    assert with_path == [], "files that record the artifacts' location"
    assert [p.name for p in (root_a / "timings").iterdir()]  # the wall-clock values went there
    assert [p for p in root_a.rglob("*") if is_temp_name(p.name)] == []  # no temporaries left
