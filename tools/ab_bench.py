"""Run benchmark scripts on two revisions of the project, interleaved, and print their ratios.

    python tools/ab_bench.py OLD NEW [--rounds 2] -- benchmarks/world_model.py --sizes 100000 --no-components

Each revision is checked out into a temporary git worktree (removed afterwards) and every script
runs there, with that worktree first on ``PYTHONPATH``, in the order OLD, NEW, OLD, NEW, ... (the
machine is shared and noisy: only ratios measured in one such run are worth comparing). Several
scripts are separated by ``::`` (``-- a.py --x 1 :: b.py``); ``--scripts-from new`` runs NEW's copy of each script on both
revisions (a benchmark that gained options, run on OLD's library). Prints every JSON line the scripts
print with ``"rev"`` added, then one ``"benchmark": "ab_ratio"`` line per case: the mean of NEW's
values over the mean of OLD's, for every numeric field ending in ``per_s`` (higher is better).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
_META = {"seconds", "machine", "cpu_count", "numpy", "torch", "rev"}


def _case(row: dict) -> tuple:
    """The fields that name a measurement (everything but its results and the machine)."""
    return tuple(
        sorted(
            (k, v)
            for k, v in row.items()
            if k not in _META and not k.endswith("per_s") and not isinstance(v, float)
        )
    )


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if "--" not in argv:
        raise SystemExit("usage: ab_bench.py OLD NEW [--rounds N] -- script.py [args] [:: script.py ...]")
    cut = argv.index("--")
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument(
        "--scripts-from",
        choices=("each", "new"),
        default="each",
        help="run each revision's own copy of the scripts (default), or NEW's copy on both (a script "
        "that gained options; it must run on OLD's library)",
    )
    args = ap.parse_args(argv[:cut])
    scripts, current = [], []
    for word in argv[cut + 1 :] + ["::"]:
        if word == "::":
            if current:
                scripts.append(current)
            current = []
        else:
            current.append(word)
    with tempfile.TemporaryDirectory(prefix="ab-bench-") as tmp:
        trees = {}
        for rev in (args.old, args.new):
            path = Path(tmp) / rev.replace("/", "_")
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(path), rev], check=True,
                           capture_output=True)  # fmt: skip
            trees[rev] = path
        rows = []
        try:
            for _ in range(args.rounds):
                for rev, path in trees.items():
                    env = {**os.environ, "PYTHONPATH": str(path), "CKMTOOL_NO_PROGRESS": "1"}
                    for script in scripts:
                        first = script[0]
                        if args.scripts_from == "new" and not Path(first).is_absolute():
                            first = str(trees[args.new] / first)
                        out = subprocess.run(
                            [sys.executable, first, *script[1:]],
                            cwd=path,
                            env=env,
                            check=True,
                            capture_output=True,
                            text=True,
                        ).stdout
                        for line in out.splitlines():
                            if line.startswith("{"):
                                rows.append({"rev": rev, **json.loads(line)})
                                print(json.dumps(rows[-1]), flush=True)
        finally:
            for path in trees.values():
                subprocess.run(
                    ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(path)], check=False
                )
    for row in ratios(rows):
        print(json.dumps(row))


def ratios(rows: list[dict]) -> list[dict]:
    """``"benchmark": "ab_ratio"`` rows from the JSON lines of a run (each with its ``"rev"``; the first
    revision seen is the old one): per case and ``*per_s`` field, the mean of the new revision's
    values over the old one's, with both means."""
    revs = list(dict.fromkeys(r["rev"] for r in rows if "rev" in r))
    if len(revs) != 2:
        return []
    values: dict[tuple, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for row in rows:
        for k, v in row.items():
            if k.endswith("per_s") and isinstance(v, int | float) and row.get("rev") in revs:
                values[(_case(row), k)][row["rev"]].append(float(v))
    out = []
    for (case, field), by_rev in values.items():
        old, new = (by_rev.get(r) for r in revs)
        if old and new:
            m_old, m_new = sum(old) / len(old), sum(new) / len(new)
            out.append({"benchmark": "ab_ratio", "case": dict(case), "field": field, "old": revs[0],
                        "new": revs[1], "old_mean": m_old, "new_mean": m_new, "ratio": round(m_new / m_old, 3),
                        "runs": [len(old), len(new)]})  # fmt: skip
    return out


if __name__ == "__main__":
    main()
