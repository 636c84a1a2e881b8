"""``tools/ab_bench.py``'s ratios, on hand-built benchmark rows."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
from ab_bench import ratios  # noqa: E402
from readme_blocks import ab_table  # noqa: E402


def _row(rev, world, workers, rate, seconds):
    return {"rev": rev, "benchmark": "world_model", "world": world, "users": "paper_0-250m", "n_pairs": 100000,
            "workers": workers, "pairs_per_s": rate, "seconds": seconds, "los_fraction": 0.9}  # fmt: skip


def test_ratio_is_the_mean_of_new_over_the_mean_of_old_per_case():
    rows = [
        _row("a", "project", 1, 400_000, 0.25),
        _row("b", "project", 1, 700_000, 0.14),
        _row("a", "project", 1, 500_000, 0.20),
        _row("b", "project", 1, 740_000, 0.135),
        _row("a", "project", 2, 600_000, 0.17),
        _row("b", "project", 2, 900_000, 0.11),
    ]
    out = {(r["case"]["workers"], r["field"]): r for r in ratios(rows)}
    assert set(out) == {(1, "pairs_per_s"), (2, "pairs_per_s")}  # seconds, fractions: not cases
    one = out[(1, "pairs_per_s")]
    assert (one["old"], one["new"], one["runs"]) == ("a", "b", [2, 2])
    assert one["old_mean"] == 450_000 and one["new_mean"] == 720_000
    assert one["ratio"] == pytest.approx(1.6)
    assert out[(2, "pairs_per_s")]["ratio"] == pytest.approx(1.5)
    table = ab_table(ratios(rows))
    assert (
        "| world model | project world, paper_0-250m, 1e+05 pairs, 1 worker(s): pairs per s | 0.45 M | 0.72 M | 1.60× |"
        in table
    )


def test_no_ratio_without_two_revisions():
    assert ratios([_row("a", "bare", 1, 1e6, 0.1)]) == []
    assert ratios([_row("a", "bare", 1, 1e6, 0.1), _row("b", "knife", 1, 5e5, 0.2)]) == []
