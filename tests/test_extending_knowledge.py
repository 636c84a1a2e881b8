"""docs/extending.md, "A knowledge variant": one registry entry and its predictor, flown by evaluate.

The variant of the docs (``fspl``: free-space gain only) is defined below exactly as the docs show
it (checked), registered for the test alone (:func:`ckmtool.knowledge.registered_knowledge`) and
flown through the ``evaluate`` stage in-process: no other file of the project is touched.
"""

# ruff: noqa: E402  (the test's imports follow the docs' code, which stands alone)
from __future__ import annotations

# --- docs/extending.md, "A knowledge variant": begin
import numpy as np

from ckmtool.knowledge import KnowledgeVariant, registered_knowledge
from ckmtool.predictor import DEFAULT_CONTEXT
from ckmtool.units import free_space_path_loss_db


class FreeSpace:
    """Free-space gain only: the UAV believes every link is in line of sight."""

    name = "fspl"

    def __init__(self, frequency_hz: float):
        self.frequency_hz = frequency_hz

    def predict_gain_db(self, uav_m, gu_m, *, ctx=DEFAULT_CONTEXT):
        distance_m = np.linalg.norm(np.asarray(gu_m, float) - np.asarray(uav_m, float), axis=-1)
        return -free_space_path_loss_db(distance_m, self.frequency_hz)


FSPL = KnowledgeVariant(
    "fspl",
    build=lambda inputs: FreeSpace(inputs.radio.frequency_hz),  # inputs: ckmtool.knowledge.PredictorInputs
    color="tab:purple",
    marker="v",
    label="FSPL-PPO (free space)",
)
# --- docs/extending.md, "A knowledge variant": end

import inspect
import re
import textwrap
from pathlib import Path

import pandas as pd
import pytest
from cli_args import ONE_SEED, small
from typer.testing import CliRunner

from ckmtool.knowledge import (
    KNOWLEDGE,
    KNOWLEDGE_STYLES,
    VARIANTS,
    make_predictor,
    register_knowledge,
    unregister_knowledge,
)
from stages.cli import app

ROOT = Path(__file__).resolve().parents[1]
POLICIES = ("planner-fspl-cep0", "greedy-fspl-cep5")
EVALUATE = ["--policies", ",".join(POLICIES), "--n-episodes", "2", "--no-dynamic", *ONE_SEED]
"""The docs' ``evaluate`` flags, two layouts each."""


def _docs_section() -> str:
    text = (ROOT / "docs" / "extending.md").read_text()
    section = text.split("\n## A knowledge variant\n", 1)[1].split("\n## ", 1)[0]
    return section


def test_the_docs_show_this_code():
    """The first code block of the section is the code between this file's markers, and the
    second flies the policies flown here."""
    blocks = re.findall(r"```python\n(.*?)```", _docs_section(), re.S)
    source = inspect.getsource(inspect.getmodule(test_the_docs_show_this_code))
    mine = source.split(": begin\n", 1)[1].split("# --- docs/extending.md", 1)[0]
    assert blocks[0] == textwrap.dedent(mine)
    assert ",".join(POLICIES) in blocks[1] and "registered_knowledge(FSPL)" in blocks[1]


def test_a_registered_variant_flies_through_evaluate(tmp_path, params_file):
    out = tmp_path / "out"
    runner = CliRunner()
    with registered_knowledge(FSPL):
        r = runner.invoke(app, ["evaluate", *small(params_file, out), *EVALUATE], catch_exceptions=False)
        assert r.exit_code == 0, r.output
    summary = pd.read_parquet(out / "eval" / "summary.parquet")
    episodes = pd.read_parquet(out / "eval" / "episodes.parquet")
    assert list(summary.policy) == list(POLICIES)
    assert set(summary.knowledge) == {"fspl"} and summary.n.tolist() == [2, 2]
    assert set(episodes.policy) == set(POLICIES) and set(episodes.knowledge) == {"fspl"}
    assert "planner-fspl-cep0" in (out / "eval" / "summary.md").read_text()
    # the registration was the only step: without it the same command is refused
    assert "fspl" not in VARIANTS
    r = runner.invoke(app, ["evaluate", *small(params_file, tmp_path / "other"), *EVALUATE])
    assert r.exit_code != 0 and "unknown knowledge 'fspl'" in r.output


def test_the_registered_record_reaches_the_factory_the_env_and_the_styles():
    from ckmtool.config import Radio
    from ckmtool.env import make_config
    from ckmtool.scene import Scene

    with registered_knowledge(FSPL):
        assert tuple(VARIANTS) == (*KNOWLEDGE, "fspl")
        predictor = make_predictor("fspl", radio=Radio(frequency_hz=5e9), scene=Scene())
        assert isinstance(predictor, FreeSpace) and predictor.frequency_hz == 5e9
        gain = predictor.predict_gain_db(np.array([0.0, 0.0, 100.0]), np.zeros((2, 3)))
        np.testing.assert_allclose(gain, -free_space_path_loss_db(np.full(2, 100.0), 5e9))
        config = make_config("fspl", scene=Scene(), n_users=2)
        assert config.power == "action" and isinstance(config.predictor, FreeSpace)
        assert KNOWLEDGE_STYLES["fspl"] == dict(color="tab:purple", marker="v", label="FSPL-PPO (free space)")
    assert "fspl" not in VARIANTS and "fspl" not in KNOWLEDGE_STYLES


def test_registration_is_checked_and_removable():
    with registered_knowledge(FSPL), pytest.raises(ValueError, match="registered already"):
        register_knowledge(FSPL)
    assert "fspl" not in VARIANTS
    for name in ("knn", "plain", "greedy"):  # an eval-ckm method, a CKM kind, a reference
        with pytest.raises(ValueError, match="taken"):
            register_knowledge(KnowledgeVariant(name, FSPL.build))
    with pytest.raises(ValueError, match="lower-case letters"):
        KnowledgeVariant("noisy-oracle", FSPL.build)
    with pytest.raises(ValueError, match="online_update needs a CKM"):
        KnowledgeVariant("toy", FSPL.build, online_update=True)
    with pytest.raises(ValueError, match="power"):
        KnowledgeVariant("toy", FSPL.build, power="max")
    with pytest.raises(ValueError, match="built in"):
        unregister_knowledge("pec")
    with pytest.raises(ValueError, match="not registered"):
        unregister_knowledge("fspl")
