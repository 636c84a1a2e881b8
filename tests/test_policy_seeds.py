"""Training seeds of the policies (``train_policy.seed``, ``evaluate.policy_seeds``): the statistics
over seeds by hand, and a tiny chain that flies two seeds per policy through the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from cli_args import TINY_DATA, small
from cli_args import ok as _ok
from scipy import stats
from typer.testing import CliRunner

from ckmtool.evaluation import paired_differences, seed_summary
from ckmtool.policy_io import info_digest
from stages.cli import app

T_MAX = 160.0
T1, T2 = 12.7062047, 4.30265273
"""Student t quantiles t(0.975, 1) and t(0.975, 2) from the tables (8 significant digits)."""


def _episodes(policy: str, seed: int, times, success=None, energy=None) -> pd.DataFrame:
    n = len(times)
    return pd.DataFrame(
        {
            "policy": policy,
            "training_seed": seed,
            "layout_seed": np.arange(n),
            "flight_time_s": np.asarray(times, float),
            "success": np.ones(n, bool) if success is None else np.asarray(success, bool),
            "served": 15,
            "energy_j": np.zeros(n) if energy is None else np.asarray(energy, float),
            "transmitter_energy_j": np.zeros(n),
            "failed_attempts": 0,
        }
    )


def test_seed_summary_by_hand():
    # seed 0 flies 50, 60, 70 s (mean 60), seed 1 flies 54, 66, 72 s (mean 64), all successes
    eps = pd.concat([_episodes("a", 0, [50, 60, 70]), _episodes("a", 1, [54, 66, 72])])
    s = seed_summary(eps, T_MAX)
    assert s["n"] == 3 and s["n_seeds"] == 2 and s["training_seeds"] == "0,1"
    assert s["flight_time_capped_s"] == pytest.approx(62.0, abs=1e-12)  # (60 + 64) / 2
    # over seeds: per-seed means 60 and 64, sd 2 sqrt(2), t(0.975, 1) = 12.7062047...
    half = T1 * 2 * np.sqrt(2) / np.sqrt(2)
    assert s["flight_time_capped_s_seed_low"] == pytest.approx(62.0 - half, abs=1e-6)
    assert s["flight_time_capped_s_seed_high"] == pytest.approx(62.0 + half, abs=1e-6)
    # over layouts: seed-averaged 52, 63, 71 (mean 62, sd sqrt(91)), t(0.975, 2) = 4.30265273...
    half = T2 * np.sqrt(91.0) / np.sqrt(3)
    assert s["flight_time_capped_s_low"] == pytest.approx(62.0 - half, abs=1e-6)
    assert s["flight_time_capped_s_high"] == pytest.approx(62.0 + half, abs=1e-6)
    assert s["success_rate"] == 1.0 and s["success_rate_seed_low"] == s["success_rate_seed_high"] == 1.0
    # the reference values of the t quantiles
    assert stats.t.ppf(0.975, 1) == pytest.approx(T1, rel=1e-8)
    assert stats.t.ppf(0.975, 2) == pytest.approx(T2, rel=1e-8)


def test_seed_summary_of_one_seed_is_the_plain_summary():
    from ckmtool.evaluation import summarize

    eps = _episodes("a", 0, [50, 60, 170], success=[True, True, False])
    s, plain = seed_summary(eps, T_MAX), summarize(eps, T_MAX)
    for key, value in plain.items():
        assert s[key] == pytest.approx(value, nan_ok=True), key
    assert (
        s["flight_time_capped_s_seed_low"] == s["flight_time_capped_s"] == pytest.approx((50 + 60 + 160) / 3)
    )
    assert s["n_seeds"] == 1


def test_seed_summary_success_rate_over_seeds_by_hand():
    # seed 0 succeeds on layouts 0, 1 (rate 2/3), seed 1 on layout 0 only (1/3)
    eps = pd.concat(
        [
            _episodes("a", 0, [50, 60, 160], success=[True, True, False]),
            _episodes("a", 1, [40, 160, 160], success=[True, False, False]),
        ]
    )
    s = seed_summary(eps, T_MAX)
    assert s["success_rate"] == pytest.approx(0.5, abs=1e-12)
    half = T1 * np.std([2 / 3, 1 / 3], ddof=1) / np.sqrt(2)  # 2.1177, clipped to [0, 1]
    assert (s["success_rate_seed_low"], s["success_rate_seed_high"]) == (0.0, 1.0) and half > 0.5
    # over layouts: per-layout shares 1, 1/2, 0 (mean 1/2, sd 1/2), t(0.975, 2) -> clipped to [0, 1]
    assert (s["success_rate_low"], s["success_rate_high"]) == (0.0, 1.0)
    # successes only: seed 0 mean 55, seed 1 mean 40 -> 47.5
    assert s["flight_time_success_s"] == pytest.approx(47.5, abs=1e-12)


def test_paired_differences_over_seeds_by_hand():
    # a - b per seed and layout: seed 0: -2, -4, -6 (mean -4); seed 1: -1, -3, -8 (mean -4)
    eps = pd.concat(
        [
            _episodes("a", 0, [48, 56, 64]),
            _episodes("a", 1, [49, 57, 62]),
            _episodes("b", 0, [50, 60, 70]),
            _episodes("b", 1, [50, 60, 70]),
            _episodes("ref", 0, [40, 50, 60]),  # one seed: paired with every seed of the other
        ]
    )
    d = paired_differences(eps, T_MAX)
    ab = d[(d.policy_a == "a") & (d.policy_b == "b") & (d.metric == "flight_time_capped_s")].iloc[0]
    assert ab.mean_diff == pytest.approx(-4.0, abs=1e-12) and ab.n == 3 and ab.n_seeds == 2
    # over seeds: -4 and -4: zero spread
    assert ab.seed_low == pytest.approx(-4.0, abs=1e-12) and ab.seed_high == pytest.approx(-4.0, abs=1e-12)
    # over layouts: seed-averaged -1.5, -3.5, -7 (mean -4, sd sqrt(7.75))
    half = T2 * np.sqrt(7.75) / np.sqrt(3)
    assert (ab.low, ab.high) == (pytest.approx(-4.0 - half, abs=1e-6), pytest.approx(-4.0 + half, abs=1e-6))
    # a - ref: seed 0: 8, 6, 4 (mean 6); seed 1: 9, 7, 2 (mean 6)
    ar = d[(d.policy_a == "a") & (d.policy_b == "ref") & (d.metric == "flight_time_capped_s")].iloc[0]
    assert ar.mean_diff == pytest.approx(6.0, abs=1e-12) and ar.n_seeds == 2 and ar.training_seeds == "0,1"


def test_a_claim_holds_only_when_both_intervals_exclude_zero():
    from ckmtool.report import OS_5, PEC_5, _less

    row = dict(policy_a=PEC_5, policy_b=OS_5, metric="energy_j", mean_diff=-3.0, n=500, n_seeds=3)
    row |= dict(training_seeds="0,1,2")
    both = pd.DataFrame([row | dict(low=-4.0, high=-2.0, seed_low=-5.0, seed_high=-1.0)])
    seeds_cross = pd.DataFrame([row | dict(low=-4.0, high=-2.0, seed_low=-7.0, seed_high=1.0)])
    layouts_cross = pd.DataFrame([row | dict(low=-4.0, high=0.5, seed_low=-5.0, seed_high=-1.0)])
    verdict, evidence = _less(both, PEC_5, OS_5, "energy_j", "J")
    assert verdict == "holds" and "3 training seeds" in evidence and "over seeds [-5.00, -1.00]" in evidence
    assert _less(seeds_cross, PEC_5, OS_5, "energy_j", "J")[0] == "does not hold"
    assert _less(layouts_cross, PEC_5, OS_5, "energy_j", "J")[0] == "does not hold"
    # the pair read the other way round: -(a - b), the intervals mirrored
    verdict, evidence = _less(both, OS_5, PEC_5, "energy_j", "J")
    assert verdict == "does not hold" and "over seeds [+1.00, +5.00]" in evidence
    one = pd.DataFrame([row | dict(low=-4.0, high=-2.0, seed_low=-3.0, seed_high=-3.0, n_seeds=1)])
    verdict, evidence = _less(one, PEC_5, OS_5, "energy_j", "J")
    assert verdict == "holds" and evidence.startswith("one training seed:")


def test_two_training_seeds_through_the_cli(tmp_path):
    """train-policy --train-seed 1 writes the replicate; evaluate (small profile: policy_seeds [1]) flies it
    beside seed 0, refuses a missing one in one line, and writes the seed columns and claim lines."""
    params = tmp_path / "params.yaml"
    params.write_text((Path(__file__).resolve().parents[1] / "params.yaml").read_text())
    out = tmp_path / "art"
    c = small(params, out)
    _ok(["gen-data", *c, *TINY_DATA])
    _ok(["train-ckm", *c, "--kind", "robust", "--epochs", "1", "--batch-size", "256"])
    tiny = ["--cep", "5", "--episodes", "2", "--n-envs", "2", "--imitation-missions", "0"]
    for knowledge in ("pec", "os"):
        _ok(["train-policy", *c, "--knowledge", knowledge, *tiny])
    _ok(["train-policy", *c, "--run", "pec-cep5", "--train-seed", "1", *tiny[2:]])
    assert (out / "policy" / "pec-cep5-seed1" / "policy.json").exists()
    evaluate = ["evaluate", *c, "--policies", "planner,pec-cep5,os-cep5", "--n-episodes", "3", "--no-dynamic"]
    r = CliRunner().invoke(app, evaluate)
    assert r.exit_code == 2 and r.output.count("error:") == 1
    assert (
        "os-cep5-seed1" in r.output
        and f"train-policy {' '.join(c)} --knowledge os --cep 5 --train-seed 1" in r.output
    )
    assert not (out / "eval").exists()
    _ok(["train-policy", *c, "--knowledge", "os", "--train-seed", "1", *tiny])
    _ok(evaluate)
    eps = pd.read_parquet(out / "eval" / "episodes.parquet")
    seeds = eps.groupby("policy").training_seed.apply(lambda s: sorted(set(s))).to_dict()
    assert seeds == {"planner": [0], "pec-cep5": [0, 1], "os-cep5": [0, 1]}
    assert eps.groupby(["policy", "training_seed"]).layout_seed.apply(tuple).nunique() == 1
    summary = pd.read_parquet(out / "eval" / "summary.parquet").set_index("policy")
    assert summary.n_seeds.to_dict() == {"planner": 1, "pec-cep5": 2, "os-cep5": 2}
    pec = eps[eps.policy == "pec-cep5"]
    per_seed = pec.assign(t=np.where(pec.success, pec.flight_time_s, T_MAX)).groupby("training_seed").t.mean()
    assert summary.loc["pec-cep5", "flight_time_capped_s"] == pytest.approx(per_seed.mean(), abs=1e-6)
    paired = pd.read_parquet(out / "eval" / "paired.parquet")
    assert set(paired.n_seeds) == {2} and {"seed_low", "seed_high"} <= set(paired.columns)
    report = (out / "eval" / "summary.md").read_text()
    assert "Learned policies: 2 training seeds each" in report
    assert "| **" in report and "2 training seeds: pec-cep5 − os-cep5 =" in report
    _ok(["figures", "--out", str(out)])
    assert (out / "figures" / "flight_time_vs_cep.png").exists()
    assert (out / "figures" / "fig9_convergence_pec-cep5.png").exists()  # seeds 0 and 1 in one figure
    assert not (out / "figures" / "fig9_convergence_pec-cep5-seed1.png").exists()
    # a replicate of other settings is no replicate: refused in one line
    path = out / "policy" / "os-cep5-seed1" / "policy.json"
    info = json.loads(path.read_text())
    info["params"]["train_policy"]["episodes"] += 1
    info["info_sha256"] = info_digest(info)  # re-sealed: the check under test is the settings'
    path.write_text(json.dumps(info))
    r = CliRunner().invoke(app, [*evaluate, "--folder", "eval-bad"])
    assert r.exit_code == 2 and "os-cep5-seed1 is not os-cep5 retrained with train_policy.seed 1" in r.output


def test_fig9_band_is_the_spread_over_seeds():
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.collections import PolyCollection

    from ckmtool.plotting import fig9_convergence

    log = lambda seed, times: pd.DataFrame(  # noqa: E731
        {
            "episode": np.arange(4),
            "flight_time_s": times,
            "reward": 0.0,
            "success": True,
            "training_seed": seed,
        }
    )
    # window 1: the curves are the logs themselves; seeds 50, 60, 70, 80 and 54, 62, 70, 78
    fig = fig9_convergence(pd.concat([log(0, [50, 60, 70, 80]), log(1, [54, 62, 70, 78])]), window=1)
    ax = fig.axes[0]
    assert np.allclose(ax.get_lines()[0].get_ydata(), [52, 61, 70, 79])
    band = next(c for c in ax.collections if isinstance(c, PolyCollection)).get_paths()[0].vertices[:, 1]
    sd = np.std([[50, 60, 70, 80], [54, 62, 70, 78]], axis=0, ddof=1)  # 2.83, 1.41, 0, 1.41
    assert np.isclose(band.max(), 79 + sd[3]) and np.isclose(band.min(), 52 - sd[0])


def test_summary_md_says_how_many_training_seeds():
    from ckmtool.report import seeds_sentence

    rows = pd.DataFrame(
        {
            "policy": ["planner", "pec-cep5", "os-damaged"],
            "n_seeds": [1, 3, 3],
            "training_seeds": ["0", "0,1,2", "0,1,2"],
        }
    )
    assert seeds_sentence(rows).startswith(
        "Learned policies: 3 training seeds each (train_policy.seed 0, 1, 2;"
    )
    one = rows.assign(n_seeds=1, training_seeds="0")
    assert seeds_sentence(one).startswith("Learned policies: one training seed each")
    assert seeds_sentence(one.drop(columns=["n_seeds", "training_seeds"])).startswith("Learned policies: one")
