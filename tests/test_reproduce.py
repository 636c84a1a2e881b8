"""tools/reproduce.py: DVC's stages run side by side over DVC's own graph, upstream first, and a
failed stage stops the rest (a toy DVC project of four stages in a temporary folder)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "tools" / "reproduce.py"

STEP = textwrap.dedent(
    """\
    import sys, time
    name, deps = sys.argv[1], sys.argv[2:]
    start = time.time()
    time.sleep(1.5)
    text = name + "(" + ",".join(open(d + ".txt").read().split(" ")[0] for d in deps) + ")"
    open(name + ".txt", "w").write(f"{text} {start} {time.time()}")
    if name == "bad":
        sys.exit(3)
    """
)


def _project(tmp_path: Path, stages: dict[str, list[str]]) -> dict:
    (tmp_path / "step.py").write_text(STEP)
    lines = ["stages:"]
    for name, deps in stages.items():
        lines += [
            f"  {name}:",
            f"    cmd: python step.py {name} {' '.join(deps)}",
            "    deps:",
            "      - step.py",
        ]
        lines += [f"      - {d}.txt" for d in deps]
        lines += ["    outs:", f"      - {name}.txt"]
    (tmp_path / "dvc.yaml").write_text("\n".join(lines) + "\n")
    env = os.environ | {"PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    env |= {"CKMTOOL_NO_PROGRESS": "1", "DVC_NO_ANALYTICS": "1"}
    subprocess.run(["dvc", "init", "--no-scm", "-q"], cwd=tmp_path, env=env, check=True)
    return env


def _span(path: Path) -> tuple[float, float]:
    _, start, end = path.read_text().split(" ")
    return float(start), float(end)


def test_independent_stages_run_side_by_side_after_their_upstream(tmp_path):
    env = _project(tmp_path, {"a": [], "b": ["a"], "c": ["a"], "d": ["b", "c"]})
    out = subprocess.run(
        [sys.executable, str(SCRIPT), "--jobs", "2"], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert (tmp_path / "d.txt").read_text().split(" ")[0] == "d(b(a()),c(a()))"
    (a0, a1), (b0, b1), (c0, c1), (d0, _) = (_span(tmp_path / f"{n}.txt") for n in "abcd")
    assert a1 <= min(b0, c0) and max(b1, c1) <= d0  # upstream first
    assert b0 < c1 and c0 < b1  # b and c overlapped: two lanes
    status = subprocess.run(["dvc", "status"], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert "up to date" in status.stdout
    # a second run has nothing to do and says so through DVC
    again = subprocess.run(
        [sys.executable, str(SCRIPT)], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert again.returncode == 0 and _span(tmp_path / "a.txt") == (a0, a1)


def test_a_failed_stage_stops_what_depends_on_it(tmp_path):
    env = _project(tmp_path, {"bad": [], "after": ["bad"], "other": []})
    out = subprocess.run(
        [sys.executable, str(SCRIPT), "--jobs", "2"], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert out.returncode != 0
    assert "error: stage bad failed" in out.stderr
    assert (tmp_path / "artifacts/logs/reproduce/bad.log").is_file()
    assert not (tmp_path / "after.txt").exists()


@pytest.mark.parametrize("jobs", ["0", "65"])
def test_jobs_out_of_range_is_one_error_line(tmp_path, jobs):
    out = subprocess.run(
        [sys.executable, str(SCRIPT), "--jobs", jobs], cwd=tmp_path, capture_output=True, text=True
    )
    assert out.returncode == 2 and out.stderr.startswith("error: --jobs")
