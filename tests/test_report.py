"""The claims of ``summary.md`` (ckmtool.report) on hand-built summary / paired / sweep tables."""

from __future__ import annotations

import pandas as pd
import pytest

from ckmtool.report import CONVERGENCE_TAIL_DIVISOR, claims, policy_table, summary_markdown, teacher_table

NOT = "not evaluated"


def _paired(*rows):
    """``(a, b, metric, mean, low, high)`` rows as a paired table."""
    cols = ["policy_a", "policy_b", "metric", "mean_diff", "low", "high"]
    return pd.DataFrame([dict(zip(cols, r, strict=True), n=10) for r in rows])


def _sweep(robust, plain):
    """RMSE of robust and plain at CEP 0, 5, 10."""
    rows = []
    for method, values in (("robust", robust), ("plain", plain)):
        rows += [
            {"method": method, "cep_m": c, "rmse_db": v}
            for c, v in zip((0.0, 5.0, 10.0), values, strict=True)
        ]
    return pd.DataFrame(rows)


def _verdicts(**kw):
    return {claim.split(" (")[0]: verdict for claim, verdict, _ in claims(**kw)}


def _verdict(text, **kw):
    hits = [v for claim, v, _ in claims(**kw) if claim.startswith(text)]
    assert len(hits) == 1, text
    return hits[0]


FT = "flight_time_capped_s"


def test_nothing_evaluated():
    assert set(_verdicts(paired=None, sweep=None).values()) == {NOT}


@pytest.mark.parametrize(
    "robust, plain, verdict",
    [
        ((3, 4, 5), (3, 6, 8), "holds"),
        ((3, 7, 5), (3, 6, 8), "partly"),
        ((3, 7, 9), (3, 6, 8), "does not hold"),
    ],
)
def test_robust_beats_plain(robust, plain, verdict):
    assert _verdict("Robust CKM predicts", paired=None, sweep=_sweep(robust, plain)) == verdict


def _seeds(rows):
    """``(cep, mean, seed_low, seed_high, users_low, users_high)`` robust - plain rows."""
    cols = ["cep_m", "rmse_db", "seed_low", "seed_high", "users_low", "users_high"]
    return pd.DataFrame([dict(zip(cols, r, strict=True), method="robust-plain", n_seeds=3) for r in rows])


@pytest.mark.parametrize(
    "rows, verdict",
    [
        ([(5.0, -0.4, -0.5, -0.3, -0.45, -0.35), (10.0, -0.7, -0.8, -0.6, -0.9, -0.5)], "holds"),
        # CEP 10: the seed interval excludes 0 but the test users' does not
        ([(5.0, -0.4, -0.5, -0.3, -0.45, -0.35), (10.0, -0.2, -0.3, -0.1, -0.4, 0.1)], "partly"),
        ([(5.0, -0.1, -0.5, 0.3, -0.45, -0.05), (10.0, 0.2, 0.1, 0.3, 0.1, 0.3)], "does not hold"),
    ],
)
def test_robust_beats_plain_is_judged_from_the_seed_intervals(rows, verdict):
    # the point estimates of the sweep would say "holds": the seed table wins, CEP 0 is not judged
    seeds = _seeds([(0.0, 0.5, 0.4, 0.6, 0.4, 0.6), *rows])
    got = [
        (v, e)
        for c, v, e in claims(paired=None, sweep=_sweep((3, 4, 5), (3, 6, 8)), seeds=seeds)
        if c.startswith("Robust CKM predicts")
    ]
    assert got[0][0] == verdict and "over 3 training seeds" in got[0][1] and "CEP 0" not in got[0][1]


@pytest.mark.parametrize(
    "row, verdict",
    [
        (("ckm-cep0", "ckm-cep10", FT, -5.0, -8.0, -2.0), "holds"),
        (("ckm-cep0", "ckm-cep10", FT, -1.0, -3.0, 1.0), "does not hold"),  # CI straddles zero
        (("ckm-cep10", "ckm-cep0", FT, 5.0, 2.0, 8.0), "holds"),  # the pair stored the other way round
        (("ckm-cep0", "ckm-cep5", FT, -5.0, -8.0, -2.0), NOT),
    ],
)
def test_flight_time_grows_with_cep(row, verdict):
    assert _verdict("CKM-PPO flight time grows", paired=_paired(row), sweep=None) == verdict


@pytest.mark.parametrize(
    "pec_ckm, ckm_los, verdict",
    [
        ((-3.0, -5.0, -1.0), (-3.0, -5.0, -1.0), "holds"),
        ((-3.0, -5.0, -1.0), (1.0, -1.0, 3.0), "does not hold"),
        ((1.0, -1.0, 3.0), (-3.0, -5.0, -1.0), "does not hold"),
        ((-3.0, -5.0, -1.0), None, NOT),
        ((0.0, 0.0, 0.0), (-3.0, -5.0, -1.0), "not decidable"),
        ((0.0, 0.0, 0.0), (1.0, -1.0, 3.0), "does not hold"),
    ],
)
def test_pec_ckm_los_ordering(pec_ckm, ckm_los, verdict):
    rows = [("pec-cep5", "ckm-cep5", FT, *pec_ckm)]
    if ckm_los is not None:
        rows.append(("ckm-cep5", "los-cep5", FT, *ckm_los))
    assert _verdict("At CEP 5 m flight time PEC < CKM < LoS", paired=_paired(*rows), sweep=None) == verdict


def test_damaged_city_and_energy_claims():
    paired = _paired(
        ("pec-damaged", "os-damaged", FT, -4.0, -6.0, -2.0),
        ("pec-cep5", "os-cep5", "energy_j", 3.0, 1.0, 5.0),
        ("pec-cep5", "os-cep5", "transmitter_energy_j", -3.0, -5.0, -1.0),
    )
    assert _verdict("After damage, PEC", paired=paired, sweep=None) == "holds"
    # judged under both energy accountings, each from its own column
    assert _verdict(
        "Online power scheduling saves energy (PEC < OS at CEP 5; link", paired=paired, sweep=None
    ) == ("does not hold")
    assert _verdict(
        "Online power scheduling saves energy (PEC < OS at CEP 5; transmitter", paired=paired, sweep=None
    ) == ("holds")


@pytest.mark.parametrize(
    "row, verdict",
    [
        ((0.0, 0.0, 0.0), "not decidable"),  # both fail every mission: the same T_max on every layout
        ((0.0, -0.5, 0.5), "does not hold"),  # a zero mean with spread is an ordinary undecided CI
    ],
)
def test_identical_policies_are_not_decidable(row, verdict):
    paired = _paired(("pec-damaged", "os-damaged", FT, *row))
    assert _verdict("After damage, PEC", paired=paired, sweep=None) == verdict


def test_online_compensation_claims_only_when_evaluated():
    plain = _paired(("pec-cep5", "ckm-cep5", FT, -3.0, -5.0, -1.0))
    assert not [c for c, *_ in claims(paired=plain, sweep=None) if c.startswith("(ours)")]
    paired = _paired(
        ("pec-cep5+offset", "pec-cep5", FT, -2.0, -3.0, -1.0),
        ("ckm-cep5", "pec-cep5+offset", FT, 1.0, -0.5, 2.5),  # stored the other way round, CI has 0
    )
    assert (
        _verdict(
            "(ours) Online compensation: pec-cep5+offset faster than pec-cep5", paired=paired, sweep=None
        )
        == "holds"
    )
    assert (
        _verdict(
            "(ours) Online compensation: pec-cep5+offset faster than ckm-cep5", paired=paired, sweep=None
        )
        == "does not hold"
    )


def _log(n, flight_time_s, success=True):
    return pd.DataFrame({"flight_time_s": flight_time_s, "success": [success] * n})


def test_convergence_claim_reads_the_last_five_percent():
    assert CONVERGENCE_TAIL_DIVISOR == 20
    n = 100
    near = list(range(200, 200 - (n - 5), -1)) + [48.0, 50.0, 52.0, 49.0, 51.0]  # only the tail is near 50 s
    assert _verdict("PPO converges", paired=None, sweep=None, convergence=_log(n, near)) == "holds"
    far = [50.0] * (n - 5) + [90.0, 92.0, 91.0, 89.0, 90.0]
    assert _verdict("PPO converges", paired=None, sweep=None, convergence=_log(n, far)) == "does not hold"
    failing = _log(n, [50.0] * n, success=False)
    assert _verdict("PPO converges", paired=None, sweep=None, convergence=failing) == "does not hold"
    assert _verdict("PPO converges", paired=None, sweep=None, convergence=None) == NOT


def test_convergence_claim_over_training_seeds_by_hand():
    # three seeds whose tails (the last 5 of 100 episodes) average 40, 41 and 42 s: mean 41 s, sd 1,
    # t(0.975, 2) = 4.303, half-width 4.303 / sqrt(3) = 2.484 -> [38.52, 43.48], which overlaps the
    # band [40, 60]: the claim holds
    n, claim = 100, "PPO converges"

    def seeds(means, success=True):
        return pd.concat(
            [
                _log(n, [90.0] * (n - 5) + [m - 2, m - 1, m, m + 1, m + 2], success).assign(training_seed=s)
                for s, m in enumerate(means)
            ],
            ignore_index=True,
        )

    logs = seeds([40.0, 41.0, 42.0])
    (evidence,) = [e for c, _, e in claims(paired=None, sweep=None, convergence=logs) if c.startswith(claim)]
    assert _verdict(claim, paired=None, sweep=None, convergence=logs) == "holds"
    assert "3 training seeds" in evidence and "41.0 s [38.5, 43.5]" in evidence
    # seeds at 30, 31 and 32 s: [28.52, 33.48] misses the band
    assert _verdict(claim, paired=None, sweep=None, convergence=seeds([30.0, 31.0, 32.0])) == "does not hold"
    # one seed whose tail never succeeds
    bad = logs.copy()
    bad.loc[(bad.training_seed == 2) & (bad.flight_time_s < 90.0), "success"] = False
    assert _verdict(claim, paired=None, sweep=None, convergence=bad) == "does not hold"


def test_summary_markdown_has_every_policy_and_claim():
    summary = pd.DataFrame(
        [
            {
                "policy": "pec-cep5",
                "knowledge": "pec",
                "cep_m": 5.0,
                "n": 3,
                **{
                    f"{k}{s}": 1.0
                    for k in (
                        "success_rate",
                        "flight_time_success_s",
                        "flight_time_capped_s",
                        "energy_j",
                        "transmitter_energy_j",
                        "failed_attempts",
                    )
                    for s in ("", "_low", "_high")
                },
                "flight_time_over_bound": 1.25,
            }
        ]
    )
    assert "| pec-cep5 | pec | 5 | 3 |" in policy_table(summary)
    text = summary_markdown(summary, _paired(), None, None, profile="small", provenance="test")
    assert "## The paper's claims" in text and text.count("**not evaluated**") == 7


def _seed_paired(*rows):
    """``(a, b, metric, mean, low, high, seed_low, seed_high)`` rows over 3 training seeds."""
    cols = ["policy_a", "policy_b", "metric", "mean_diff", "low", "high", "seed_low", "seed_high"]
    return pd.DataFrame([dict(zip(cols, r, strict=True), n=500, n_seeds=3) for r in rows])


def test_teacher_table_pairs_each_policy_with_its_expert():
    summary = pd.DataFrame(
        {
            "policy": ["greedy", "greedy-los-cep5", "oracle-cep0", "los-cep5", "ckm-cep5", "pec-cep5+offset"],
            "teacher": ["", "", "greedy-oracle-cep0", "greedy-los-cep5", "greedy-ckm-cep5", ""],
        }
    )
    paired = _seed_paired(
        # the bare "greedy" is the oracle-cep0 teacher: the row is found in either order
        ("greedy", "oracle-cep0", FT, -0.9, -1.3, -0.5, -1.2, -0.6),
        ("greedy", "oracle-cep0", "success", 0.0, -0.01, 0.01, -0.01, 0.01),
        # faster over layouts but not over seeds
        ("los-cep5", "greedy-los-cep5", FT, -5.3, -6.0, -4.6, -9.0, 0.4),
        ("los-cep5", "greedy-los-cep5", "success", -0.02, -0.03, -0.01, -0.05, 0.01),
    )
    text = teacher_table(summary, paired)
    lines = text.splitlines()
    assert len(lines) == 4  # header, rule, two policies: ckm-cep5's teacher was not flown
    assert lines[2] == (
        "| oracle-cep0 | greedy | 3 | +0.9 [+0.5, +1.3]; seeds [+0.6, +1.2] "
        "| -0.00 [-0.01, +0.01]; seeds [-0.01, +0.01] | **slower** |"
    )
    assert lines[3].startswith("| los-cep5 | greedy-los-cep5 | 3 | -5.3 [-6.0, -4.6]; seeds [-9.0, +0.4] ")
    assert lines[3].endswith("| **no difference shown** |")
    faster = paired.assign(seed_high=paired.seed_high.where(paired.policy_a != "los-cep5", -0.4))
    assert teacher_table(summary, faster).splitlines()[3].endswith("| **faster** |")
    # no teacher flown, or a summary written before the column: no section
    assert teacher_table(summary[summary.policy != "greedy-los-cep5"].iloc[1:], paired) is None
    assert teacher_table(summary.drop(columns="teacher"), paired) is None
    section = "## Learned policies against their teachers"
    assert section not in summary_markdown(
        pd.DataFrame(columns=["policy"]), paired, None, None, profile="fast", provenance="test"
    )
