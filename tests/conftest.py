"""Shared fixtures: a tiny parameter file and deterministic generators."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
# progress bars off in every test, whatever the caller's environment (`make test` exports 0)
os.environ["CKMTOOL_NO_PROGRESS"] = "1"


@pytest.fixture(scope="module")
def reliability_world(tmp_path_factory):
    """The tiny artifacts of a reliability module's cases (:class:`reliability_support.World`)."""
    from reliability_support import World

    return World(tmp_path_factory.mktemp("reliability"))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture
def params_file(tmp_path: Path) -> Path:
    """A copy of the project's params.yaml (tests use its `small` profile)."""
    dst = tmp_path / "params.yaml"
    shutil.copy(ROOT / "params.yaml", dst)
    return dst


@pytest.fixture(autouse=True)
def _torch_one_thread():
    """Tests run on a 2-core machine: one torch thread avoids oversubscription."""
    try:
        import torch
    except ImportError:  # pragma: no cover
        yield
        return
    torch.set_num_threads(1)
    yield
