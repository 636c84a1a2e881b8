"""Command-line arguments shared by the CLI tests (one place for the tiny runs they repeat)."""

from __future__ import annotations

from pathlib import Path


def small(params: Path, out: Path) -> list[str]:
    """``--params P --profile small --out O``: every stage on the small profile."""
    return ["--params", str(params), "--profile", "small", "--out", str(out)]


TINY_DATA = [
    "--n-uav-positions",
    "120",
    "--trajectory-steps",
    "20",
    "--users-per-batch",
    "10",
    "--no-damaged",
]
"""gen-data options of a 1 200-row data set (60 users, 6 test users), without the damaged city."""

TINY_ORACLE_POLICY = ["--knowledge", "oracle", "--cep", "0", "--episodes", "2", "--n-envs", "2"]
"""``train-policy`` options of the quickest policy: oracle knowledge, 2 episodes on 2 envs."""


def ok(args: list[str]):
    """Run ``ckmtool <args>`` in-process and assert exit 0 (the output is the failure message)."""
    from typer.testing import CliRunner

    from stages.cli import app

    r = CliRunner().invoke(app, args, catch_exceptions=False)
    assert r.exit_code == 0, r.output
    return r


ONE_SEED = ["--policy-seeds", ""]
"""``evaluate`` options: training seed 0 alone (the small profile also flies the replicates
``<run>-seed1``, ``evaluate.policy_seeds``, which the tests that train one run do not train)."""
