"""Start-up time of the command line: ``ckmtool --help``, ``--version`` and every stage's ``--help``.

Each command runs ``--runs`` times (default 5) as a fresh subprocess (the ``ckmtool`` entry point
beside this Python, else ``python -m stages.cli``); one JSON object per command and line gives the
median, minimum and maximum wall-clock time and the size of the help text. The help needs none of
the heavy libraries (torch, scikit-learn, gymnasium, stable-baselines3, pandas, pyarrow,
matplotlib): the stages import them inside their bodies. Needs no artifacts::

    python benchmarks/cli_startup.py [--runs 5]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

LIMIT_S = 1.0
"""The start-up a help or version request should stay within on a 2-core machine. [s]"""


def _launcher() -> tuple[list[str], str]:
    """``(argv prefix, name)`` of the command line: the installed entry point, else the module."""
    entry = Path(sys.executable).with_name("ckmtool")
    if entry.is_file() and os.access(entry, os.X_OK):
        return [str(entry)], "ckmtool"
    return [sys.executable, "-m", "stages.cli"], "python -m stages.cli"


def _stages() -> list[str]:
    """The sub-commands, read from the command line itself (its import is light)."""
    from stages.cli import app

    return [info.name for info in app.registered_commands]


def _time(argv: list[str], runs: int) -> tuple[list[float], int]:
    """Wall-clock seconds of ``runs`` runs of ``argv`` and the size of its output (exit 0 asserted)."""
    seconds, size = [], 0
    env = {**os.environ, "COLUMNS": "100"}
    for _ in range(runs):
        t0 = time.perf_counter()
        done = subprocess.run(argv, capture_output=True, env=env, check=False)
        seconds.append(time.perf_counter() - t0)
        if done.returncode != 0:
            raise SystemExit(f"{' '.join(argv)} exited {done.returncode}: {done.stderr.decode()[-500:]}")
        size = len(done.stdout)
    return seconds, size


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="subprocess runs per command (median kept)")
    args = parser.parse_args()
    prefix, launcher = _launcher()
    commands = [["--help"], ["--version"], *([stage, "--help"] for stage in _stages())]
    common = {"launcher": launcher, "python": platform.python_version(), "cpu_count": os.cpu_count()}
    for words in commands:
        seconds, size = _time([*prefix, *words], args.runs)
        median = statistics.median(seconds)
        row = {
            "benchmark": "cli_startup",
            "command": " ".join(["ckmtool", *words]),
            "runs": args.runs,
            "median_s": round(median, 3),
            "min_s": round(min(seconds), 3),
            "max_s": round(max(seconds), 3),
            "output_bytes": size,
            "within_limit": median <= LIMIT_S,
            "limit_s": LIMIT_S,
            **common,
        }
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
