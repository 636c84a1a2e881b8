"""Run benchmark scripts on two revisions of the project, interleaved, and print their ratios.

    python tools/ab_bench.py OLD NEW [--rounds 2] -- benchmarks/world_model.py --sizes 100000 --no-components

Each revision is checked out into a temporary git worktree (removed afterwards) and every script
runs there, with that worktree first on ``PYTHONPATH``, in the order OLD, NEW, OLD, NEW, ... (the
machine is shared and noisy: only ratios measured in one such run are worth comparing). Several
scripts are separated by ``::`` (``-- a.py --x 1 :: b.py``). Prints every JSON line the scripts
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
    args = ap.parse_args(argv[:cut])
    scripts, current = [], []
    for word in argv[cut + 1 :] + ["::"]:
        if word == "::":
            if current:
                scripts.append(current)
            current = []
        else:
            current.append(word)
    values: dict[tuple, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    with tempfile.TemporaryDirectory(prefix="ab-bench-") as tmp:
        trees = {}
        for rev in (args.old, args.new):
            path = Path(tmp) / rev.replace("/", "_")
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(path), rev], check=True,
                           capture_output=True)  # fmt: skip
            trees[rev] = path
        try:
            for _ in range(args.rounds):
                for rev, path in trees.items():
                    env = {**os.environ, "PYTHONPATH": str(path), "CKMTOOL_NO_PROGRESS": "1"}
                    for script in scripts:
                        out = subprocess.run(
                            [sys.executable, *script],
                            cwd=path,
                            env=env,
                            check=True,
                            capture_output=True,
                            text=True,
                        ).stdout
                        for line in out.splitlines():
                            if not line.startswith("{"):
                                continue
                            row = {"rev": rev, **json.loads(line)}
                            print(json.dumps(row), flush=True)
                            for k, v in row.items():
                                if k.endswith("per_s") and isinstance(v, int | float):
                                    values[(_case(row), k)][rev].append(float(v))
        finally:
            for path in trees.values():
                subprocess.run(
                    ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(path)], check=False
                )
    for (case, field), by_rev in values.items():
        old, new = by_rev.get(args.old), by_rev.get(args.new)
        if old and new:
            ratio = (sum(new) / len(new)) / (sum(old) / len(old))
            print(json.dumps({"benchmark": "ab_ratio", **dict(case), "field": field, "old": args.old,
                              "new": args.new, "ratio": round(ratio, 3)}))  # fmt: skip


if __name__ == "__main__":
    main()
