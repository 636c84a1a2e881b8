"""The whole chain through the CLI in tmp_path, tiny sizes: data -> CKMs (+ update) -> policies ->
evaluate (with the damaged city) -> figures and summary.md."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from cli_args import ONE_SEED
from cli_args import ok as _ok
from typer.testing import CliRunner

from stages.cli import app

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]


def test_small_pipeline_end_to_end(tmp_path):
    params = tmp_path / "params.yaml"
    shutil.copy(ROOT / "params.yaml", params)
    out = tmp_path / "art"
    c = ["--params", str(params), "--profile", "small", "--out", str(out)]
    _ok(["gen-data", *c, "--n-uav-positions", "100", "--trajectory-steps", "10", "--users-per-batch", "8"])
    ckm = ["--epochs", "1", "--batch-size", "256"]
    _ok(["train-ckm", *c, "--kind", "robust", *ckm])
    _ok(["train-ckm", *c, "--kind", "plain", *ckm])
    for kind in ("robust", "plain"):  # the small profile scores 2 training seeds (eval_ckm.replicate_seeds)
        _ok(["train-ckm", *c, "--kind", kind, "--train-seed", "1", *ckm])
    _ok(["eval-ckm", *c, "--ceps", "0,5,10", "--methods", "robust,plain,los-fit"])
    _ok(
        [
            "train-ckm",
            *c,
            "--kind",
            "robust",
            *ckm,
            "--init-from",
            str(out / "ckm" / "robust-cep5"),
            "--data",
            str(out / "data" / "pathloss_damaged.parquet"),
            "--name",
            "robust-cep5-updated",
        ]
    )
    for knowledge, cep in (("ckm", "5"), ("pec", "5"), ("os", "5"), ("los", "5")):
        _ok(["train-policy", *c, "--knowledge", knowledge, "--cep", cep, "--episodes", "2", "--n-envs", "2"])
    _ok(
        [
            "evaluate",
            *c,
            *ONE_SEED,
            "--policies",
            "planner,ckm-cep5,pec-cep5,os-cep5,los-cep5",
            "--n-episodes",
            "3",
        ]
    )
    _ok(["figures", "--out", str(out)])

    eps = pd.read_parquet(out / "eval" / "episodes.parquet")
    assert set(eps.policy) == {
        "planner",
        "ckm-cep5",
        "pec-cep5",
        "os-cep5",
        "los-cep5",
        "pec-damaged",
        "os-damaged",
    }
    # common random numbers: every policy of a world flew the same layouts
    assert eps.groupby("policy").layout_seed.apply(tuple).nunique() == 1
    assert set(eps[eps.policy.str.endswith("-damaged")].world) == {"damaged"}
    # the lower bound holds for the planner wherever it succeeded
    ok = eps[(eps.policy == "planner") & eps.success]
    assert (ok.lower_bound_s <= ok.flight_time_s).all()
    # and the tour bound, never below the per-user one; the summary has the planner's certified gap
    assert (ok.lower_bound_s <= ok.tour_bound_s).all() and (ok.tour_bound_s <= ok.flight_time_s).all()
    summary = pd.read_parquet(out / "eval" / "summary.parquet").set_index("policy")
    gap = (ok.flight_time_s / ok.tour_bound_s).to_numpy()
    assert summary.loc["planner", "flight_time_over_tour_bound_median"] == pytest.approx(np.median(gap))
    assert summary.loc["planner", "flight_time_over_tour_bound_p90"] == pytest.approx(np.percentile(gap, 90))
    paired = pd.read_parquet(out / "eval" / "paired.parquet")
    assert not (
        (paired.policy_a == "pec-cep5") & (paired.policy_b == "pec-damaged")
    ).any()  # no cross-world pairs
    report = (out / "eval" / "summary.md").read_text()
    assert "| pec-damaged |" in report and "## The paper's claims" in report
    for stem in (
        "fig7_ckm_predictions",
        "fig77_pec_ckm_los",
        "fig8_damaged_pec_os",
        "fig10_power_payload",
        "flight_time_vs_cep",
    ):
        assert (out / "figures" / f"{stem}.png").exists(), stem
    assert set(eps.truth) == {"world"} and "truth: world model" in report

    # the paper's truth: the CKM at the true positions decides delivery (the updated map in the
    # damaged city); the world model's lower bound does not apply
    # damaged city); the world model's lower bound does not apply. --folder keeps it beside eval/
    ckm_out = out / "eval-truth-ckm"
    world_report = (out / "eval" / "summary.md").read_bytes()
    _ok(
        [
            "evaluate",
            *c,
            *ONE_SEED,
            "--policies",
            "planner,pec-cep5,os-cep5",
            "--n-episodes",
            "3",
            "--truth",
            "ckm",
            "--folder",
            ckm_out.name,
        ]
    )
    eps = pd.read_parquet(ckm_out / "episodes.parquet")
    assert set(eps.truth) == {"ckm"} and eps.lower_bound_s.isna().all()
    assert set(eps.policy) == {"planner", "pec-cep5", "os-cep5", "pec-damaged", "os-damaged"}
    assert "truth: CKM at the true positions" in (ckm_out / "summary.md").read_text()
    assert (out / "eval" / "summary.md").read_bytes() == world_report  # the first evaluation is kept
    _ok(["figures", "--out", str(out), "--eval", ckm_out.name])
    assert (out / f"figures-{ckm_out.name}" / "fig77_pec_ckm_los.png").exists()
    bad = runner.invoke(app, ["evaluate", *c, "--folder", "../x", "--n-episodes", "1"])
    assert bad.exit_code == 2 and "evaluate.folder must be one folder name" in bad.output
