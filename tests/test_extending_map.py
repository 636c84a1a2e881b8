"""A map architecture of one's own (docs/extending.md, "A map architecture"): registered, it goes
through the train-ckm and eval-ckm stages like the built-ins, with no edit elsewhere."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from cli_args import TINY_DATA, ok, small
from torch import nn
from typer.testing import CliRunner

from ckmtool.artifacts import read_table
from ckmtool.ckm import (
    ArchitectureDefaults,
    Ckm,
    CkmTrainConfig,
    RowNet,
    register_architecture,
    registered_architecture,
    unregister_architecture,
)
from ckmtool.ckm.architecture import architecture_names
from ckmtool.ckm.features import position_features
from ckmtool.ckm.model import ARCHS
from ckmtool.pipeline.params_doc import choices
from stages.cli import app


# --------------------------------------------------------------- the code of docs/extending.md
@dataclass(frozen=True)
class DistanceLine(ArchitectureDefaults):
    """A straight line in log-distance: gain = a + b log10(d) + c flag."""

    arch = "line"

    def build(self, size_m=None):
        return RowNet(nn.Linear(2, 1))

    def row_inputs(self, uav_m, gu_m, flag, scene, prepared, frequency_hz=None):
        pos = position_features(uav_m, gu_m, flag, scene.size_m, geometry=True)
        return np.ascontiguousarray(pos[:, 6:8]), np.zeros(len(pos))  # flag, log-distance; base 0 dB


# ---------------------------------------------------------------------------------------------
def test_the_builtins_are_the_literal_choices():
    """train_ckm.model.arch's choices (read from source, no torch) are the registered built-ins."""
    assert architecture_names() == ARCHS == choices("train_ckm.model.arch") == ("paper", "field")


def test_a_registered_map_trains_saves_reloads_and_is_scored(tmp_path):
    params = tmp_path / "params.yaml"
    shutil.copy(Path(__file__).resolve().parents[1] / "params.yaml", params)
    out = tmp_path / "art"
    common = small(params, out)
    train_args = ["--arch", "line", "--epochs", "3", "--batch-size", "256"]
    eval_args = ["--methods", "robust,plain", "--ceps", "0,5", "--set", "eval_ckm.replicate_seeds=[]"]
    eval_args += ["--set", "eval_ckm.references=[]"]
    ok(["gen-data", *common, *TINY_DATA])
    folder = out / "ckm" / "robust-cep5"
    with registered_architecture(DistanceLine):
        for kind in ("robust", "plain"):
            ok(["train-ckm", *common, "--kind", kind, *train_args])
        ckm = Ckm.load(folder)  # rebuilt from ckm.json through the registry
        ok(["eval-ckm", *common, *eval_args])

    meta = json.loads((folder / "ckm.json").read_text())
    assert (meta["arch"], meta["architecture"], meta["format_version"]) == ("line", {}, 2)
    assert meta["training"]["config"]["arch"] == "line" and meta["training"]["epochs_run"] == 3
    assert isinstance(ckm.architecture, DistanceLine) and ckm.kind == "robust"
    assert sorted(ckm.model.state_dict()) == ["net.bias", "net.weight"]
    assert json.loads((folder / "metrics.json").read_text())["test"]["rmse_clean_db"] > 0
    sweep, _ = read_table(out / "ckm_eval" / "cep_sweep.parquet", schema="cep_sweep")
    assert set(sweep.method) == {"robust", "plain"} and sorted(sweep.cep_m.unique()) == [0.0, 5.0]
    assert np.isfinite(sweep.rmse_db).all() and (sweep.rmse_db > 0).all()

    # out of the block the architecture is unknown again, and its folders are refused with one line
    assert architecture_names() == ARCHS
    with pytest.raises(ValueError, match="unknown CKM architecture 'line'") as refused:
        Ckm.load(folder)
    assert "\n" not in str(refused.value)
    r = CliRunner().invoke(app, ["eval-ckm", *common, "--methods", "robust,plain", "--ceps", "0"])
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == 2 and lines[-1].startswith("error:") and "unknown CKM architecture" in lines[-1]


def test_registration_is_checked():
    with registered_architecture(DistanceLine):
        with pytest.raises(ValueError, match="'line' is registered already"):
            register_architecture(DistanceLine)
        with pytest.raises(ValueError, match="arch must be one of paper, field, line"):
            CkmTrainConfig(arch="transformer")
        assert CkmTrainConfig(arch="line").network == DistanceLine()
    with pytest.raises(ValueError, match="lacks build, scene_inputs"):
        register_architecture(type("Bare", (), {"arch": "bare"}))
    with pytest.raises(ValueError, match="needs a name"):
        register_architecture(type("Nameless", (DistanceLine,), {"arch": "two words"}))
    with pytest.raises(ValueError, match="built in"):
        unregister_architecture("field")
    with pytest.raises(ValueError, match="not registered"):
        unregister_architecture("line")
    assert architecture_names() == ARCHS
