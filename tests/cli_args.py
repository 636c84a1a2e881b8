"""Command-line arguments shared by the CLI tests (one place for the tiny runs they repeat)."""

from __future__ import annotations

from pathlib import Path


def small(params: Path, out: Path) -> list[str]:
    """``--params P --profile small --out O``: every stage on the small profile."""
    return ["--params", str(params), "--profile", "small", "--out", str(out)]


TINY_ORACLE_POLICY = ["--knowledge", "oracle", "--cep", "0", "--episodes", "2", "--n-envs", "2"]
"""``train-policy`` options of the quickest policy: oracle knowledge, 2 episodes on 2 envs."""
