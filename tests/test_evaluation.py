"""Statistics of the evaluation (ckmtool.evaluation) against hand values."""

from __future__ import annotations

import pandas as pd
import pytest

from ckmtool.evaluation import (
    MISSION_STREAM,
    EvaluateParams,
    mean_ci,
    paired_differences,
    summarize,
    wilson_ci,
)


def test_mean_ci_hand_value():
    # mean 3, s = 1.5811, t(0.975, 4) = 2.7764: half width 2.7764 * 1.5811 / sqrt(5) = 1.9632
    m, lo, hi = mean_ci([1, 2, 3, 4, 5])
    assert m == 3 and lo == pytest.approx(1.0368, abs=1e-4) and hi == pytest.approx(4.9632, abs=1e-4)
    assert mean_ci([7.0]) == (7.0, 7.0, 7.0)


def test_wilson_ci_hand_value():
    # 8 of 10 at 95 %: the textbook Wilson interval is (0.4902, 0.9433)
    p, lo, hi = wilson_ci(8, 10)
    assert p == 0.8 and lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    assert wilson_ci(0, 20)[1] == pytest.approx(0.0, abs=1e-12)


def test_summary_counts_failures_as_t_max():
    eps = pd.DataFrame(
        {
            "flight_time_s": [40.0, 60.0, 160.0],
            "success": [True, True, False],
            "energy_j": [1.0, 2.0, 3.0],
            "transmitter_energy_j": [2.0, 4.0, 9.0],
            "failed_attempts": [0, 1, 2],
            "served": [15, 15, 9],
        }
    )
    s = summarize(eps, t_max_s=160.0)
    assert s["flight_time_success_s"] == 50.0
    assert s["flight_time_capped_s"] == pytest.approx((40 + 60 + 160) / 3)
    assert s["success_rate"] == pytest.approx(2 / 3)
    assert s["transmitter_energy_j"] == pytest.approx(5.0) and s["energy_j"] == pytest.approx(2.0)


def test_paired_differences_hand_case():
    eps = pd.DataFrame(
        {
            "policy": ["a"] * 3 + ["b"] * 3,
            "layout_seed": [0, 1, 2] * 2,
            "flight_time_s": [50.0, 60.0, 160.0, 40.0, 70.0, 55.0],
            "success": [True, True, False, True, True, True],
            "energy_j": [1.0, 1.0, 1.0, 2.0, 2.0, 2.0],
            "transmitter_energy_j": [3.0, 1.0, 2.0, 1.0, 1.0, 1.0],
            "failed_attempts": [0, 0, 0, 0, 0, 0],
        }
    )
    d = paired_differences(eps, t_max_s=160.0).set_index("metric")
    # flight-time differences a - b per layout: 10, -10, 105 -> mean 35
    assert d.loc["flight_time_capped_s", "mean_diff"] == pytest.approx(35.0)
    assert d.loc["success", "mean_diff"] == pytest.approx(-1 / 3)
    assert d.loc["energy_j", "mean_diff"] == pytest.approx(-1.0)
    assert d.loc["energy_j", "low"] == pytest.approx(-1.0)  # no spread, zero-width interval
    assert d.loc["transmitter_energy_j", "mean_diff"] == pytest.approx(1.0)  # (2 + 0 + 1) / 3


def test_mission_stream_is_the_historic_seven():
    # changing the stream changes every evaluation table (results must stay reproducible)
    assert MISSION_STREAM == 7


def test_trained_runs_fly_with_the_convention_and_home_radius_of_their_policy_json(tmp_path):
    """evaluate takes a trained run's convention and home radius from its policy.json; the references
    take the train_policy parameters given."""
    import json

    from ckmtool.config import BaseParams
    from ckmtool.evaluation import EvaluateParams
    from ckmtool.layout import ArtifactLayout
    from ckmtool.pipeline.evaluate import plan
    from ckmtool.policy import TrainPolicyParams
    from ckmtool.scene import Scene

    layout = ArtifactLayout(tmp_path)
    folder = layout.policy("oracle-cep0")
    folder.mkdir(parents=True)
    recorded = {"train_policy": {"home_radius_m": 40.0, "convention": "circular"}}
    from ckmtool.policy_io import FORMAT, FORMAT_VERSION

    info = {"knowledge": "oracle", "cep_m": 0.0, "convention": "circular", "params": recorded}
    # a sealed folder: evaluate's read of policy.json checks the format and every recorded file
    from ckmtool.artifacts import file_sha256
    from ckmtool.policy_io import seal

    (folder / "policy.pt").write_bytes(b"weights")
    info.update(
        format=FORMAT, format_version=FORMAT_VERSION, files={"policy.pt": file_sha256(folder / "policy.pt")}
    )
    (folder / "policy.json").write_text(json.dumps(seal(info)))
    params = EvaluateParams(policies=("oracle-cep0", "planner-los-cep5"), dynamic=False)
    current = TrainPolicyParams(convention="paper", home_radius_m=25.0)
    trained, reference = plan(BaseParams(), params, layout, policy_params=current, scene=Scene())
    assert (trained.env_kwargs["convention"], trained.env_kwargs["home_radius_m"]) == ("circular", 40.0)
    assert (reference.env_kwargs["convention"], reference.env_kwargs["home_radius_m"]) == ("paper", 25.0)
    assert (reference.knowledge, reference.cep_m, str(reference.run)) == ("los", 5.0, "planner-los-cep5")


def test_compensated_runs_fly_again_with_the_offset_compensation(tmp_path):
    """``evaluate.compensated``: a run of ``policies`` is flown a second time as ``<run>+offset`` with
    the online compensation; a run not in ``policies`` is not; a bad name is refused."""
    from ckmtool.config import BaseParams
    from ckmtool.errors import UserError
    from ckmtool.layout import ArtifactLayout
    from ckmtool.pipeline.evaluate import plan
    from ckmtool.policy import TrainPolicyParams
    from ckmtool.scene import Scene

    params = EvaluateParams(
        policies=("greedy", "planner-los-cep5"),
        compensated=("greedy-los-cep5", "planner-los-cep5"),
        dynamic=False,
    )
    jobs = plan(
        BaseParams(), params, ArtifactLayout(tmp_path), policy_params=TrainPolicyParams(), scene=Scene()
    )
    assert [j.name for j in jobs] == ["greedy", "planner-los-cep5", "planner-los-cep5+offset"]
    assert [j.env_kwargs["compensation"] for j in jobs] == ["none", "none", "offset"]
    assert str(jobs[2].run) == "planner-los-cep5" and jobs[2].knowledge == "los"
    with pytest.raises(UserError, match="run name"):
        EvaluateParams(compensated=("pec+cep5",))


def test_figures_read_t_max_and_home_from_the_recorded_parameters():
    from ckmtool.pipeline.figures import mission_settings

    meta = {
        "params": {
            "base": {
                "kinematics": {"t_max_slots": 90, "slot_s": 2.0},
                "scenario": {"altitude_m": [300, 700]},
            },
            "evaluate": {"truth": "ckm"},
        }
    }
    assert mission_settings(meta) == {
        "t_max_s": 180.0,
        "home_m": (0.0, 0.0, 300.0),
        "truth": "truth: CKM at the true positions (paper Sec. III-D)",
    }
    assert mission_settings({"params": {}}) == {
        "t_max_s": 160.0,
        "home_m": (0.0, 0.0, 250.0),
        "truth": "truth: world model",
    }


def test_artifact_errors_are_user_errors():
    from ckmtool.artifacts import ArtifactError
    from ckmtool.errors import UserError

    assert issubclass(ArtifactError, UserError) and issubclass(UserError, ValueError)
