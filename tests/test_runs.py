"""Run names (ckmtool.runs) and the artifact layout (ckmtool.layout)."""

from __future__ import annotations

from pathlib import Path

import pytest

from ckmtool.errors import UserError
from ckmtool.layout import ArtifactLayout
from ckmtool.policy import TrainPolicyParams
from ckmtool.runs import DAMAGED, GREEDY, ORIGINAL, PLANNER, POLICY, TOUR, RunName


@pytest.mark.parametrize(
    "text, expected",
    [
        ("pec-cep5", RunName(POLICY, "pec", 5.0)),
        ("oracle-cep0", RunName(POLICY, "oracle", 0.0)),
        ("ckm-cep0.5", RunName(POLICY, "ckm", 0.5)),
        ("ckm-cep1e+06", RunName(POLICY, "ckm", 1e6)),
        ("planner", RunName(PLANNER)),
        ("tour", RunName(TOUR)),
        ("greedy", RunName(GREEDY)),
        ("planner-ckm-cep5", RunName(PLANNER, "ckm", 5.0)),
        ("greedy-los-cep10", RunName(GREEDY, "los", 10.0)),
        ("pec-damaged", RunName(POLICY, "pec", None, DAMAGED)),
        ("os-damaged", RunName(POLICY, "os", None, DAMAGED)),
    ],
)
def test_parse_and_str_are_inverse(text, expected):
    run = RunName.parse(text)
    assert run == expected
    assert str(run) == text
    assert RunName.parse(str(expected)) == expected


@pytest.mark.parametrize(
    "text",
    [
        "",
        "pec",
        "pec-cep",
        "pec-cepx",
        "PEC-cep5",
        "pec-cep-1",
        "planner-los",
        "planner-cep5",
        "tour-ckm-cep5",
        "a-b-c-d",
        "damaged",
    ],
)
def test_bad_names_give_one_clear_error(text):
    with pytest.raises(UserError, match="must look like"):
        RunName.parse(text)


def test_non_canonical_cep_is_refused_with_the_canonical_spelling():
    with pytest.raises(UserError, match="write the CEP as ckm-cep5"):
        RunName.parse("ckm-cep5.0")


def test_reference_spec_and_training_run_name():
    assert RunName.parse("planner").spec == ("oracle", 0.0)
    assert RunName.parse("greedy-pec-cep5").spec == ("pec", 5.0)
    assert RunName.parse("planner").is_reference and not RunName.parse("pec-cep5").is_reference
    assert RunName.parse("planner-ckm-cep5").prefix == "planner"
    assert RunName.parse("os-damaged").prefix == "os" and RunName.parse("os-damaged").world == DAMAGED
    assert RunName.parse("os-cep5").world == ORIGINAL
    # TrainPolicyParams.run_name writes the same folder names as before (f"{cep_m:g}")
    for knowledge, cep in (("pec", 5.0), ("ckm", 0.5), ("oracle", 0.0), ("los", 10)):
        name = TrainPolicyParams(knowledge=knowledge, cep_m=cep).run_name
        assert name == f"{knowledge}-cep{cep:g}" and str(RunName.parse(name)) == name


def test_layout_spells_every_path_of_the_stages():
    lay = ArtifactLayout(Path("art"))
    assert lay.scene() == Path("art/data/scene.parquet")
    assert lay.pathloss(damaged=True) == Path("art/data/pathloss_damaged.parquet")
    assert lay.scene(damaged=True) == Path("art/data/scene_damaged.parquet")
    assert lay.ckm("robust-cep5") == Path("art/ckm/robust-cep5")
    assert lay.resolve("ckm/plain") == Path("art/ckm/plain")
    assert lay.cep_sweep == Path("art/ckm_eval/cep_sweep.parquet")
    assert lay.ckm_predictions == Path("art/ckm_eval/predictions.parquet")
    assert lay.policy(RunName.parse("pec-cep5")) == Path("art/policy/pec-cep5")
    assert lay.eval_table("summary") == Path("art/eval/summary.parquet")
    assert lay.eval_report == Path("art/eval/summary.md")
    assert lay.figures_dir == Path("art/figures")
    assert lay.checkpoint("ckm", "plain") == Path("art/.checkpoints/ckm-plain")
    assert ArtifactLayout.of("art") == lay and ArtifactLayout.of(lay) is lay


def test_scene_path_for_data_sets():
    from ckmtool.layout import scene_path_for

    assert scene_path_for(Path("d/pathloss_damaged.parquet")) == Path("d/scene_damaged.parquet")
    assert scene_path_for(Path("d/pathloss.parquet")) == Path("d/scene.parquet")
    assert scene_path_for(Path("d/other.parquet")) == Path("d/scene.parquet")
