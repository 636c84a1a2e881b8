"""The generated report ``summary.md``: every policy x CEP and the paper's claims checked against ours.

A claim is marked **holds** only when the 95 % confidence interval of the relevant (paired)
difference excludes zero in the paper's direction, **does not hold** otherwise, **not decidable**
when the difference is zero on every layout and seed (the two policies cannot be told apart, e.g.
both fail every mission at ``T_max``), and **not evaluated** when the runs it needs are missing. With several training seeds per policy
(``evaluate.policy_seeds``) the difference is paired by layout within each seed and both of its
intervals must exclude zero: the one over layouts (of the seed-averaged differences) and the one
over training seeds (of the per-seed mean differences); a claim line says how many seeds it rests
on ("one training seed" when there is one). Nothing here is hand-written.

Two claims use other rules:

- *Robust CKM beats plain* compares the RMSE point estimates of ``eval-ckm`` at every CEP > 0:
  **holds** when robust is lower at all of them, **partly** at some, **does not hold** at none.
- *PPO converges near 50 s* reads the last :data:`CONVERGENCE_TAIL_DIVISOR`-th (5 %) of the training
  episodes of the log given: **holds** when their success rate is at least
  :data:`CONVERGENCE_MIN_SUCCESS` and the 95 % CI of their flight time overlaps
  :data:`CONVERGENCE_TARGET_S` ± :data:`CONVERGENCE_TOLERANCE_S`. With the logs of several training
  seeds (a ``training_seed`` column), every seed's tail must reach that success rate and the CI is
  the t interval over the seeds' mean tail flight times.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ckmtool import knowledge
from ckmtool.runs import RunName

CONVERGENCE_TARGET_S = 50.0
"""The paper's completion time after convergence (Fig. 9). [s]"""
CONVERGENCE_TOLERANCE_S = 10.0
"""Half-width of the band around :data:`CONVERGENCE_TARGET_S` the CI must overlap. [s]"""
CONVERGENCE_MIN_SUCCESS = 0.9
"""Least success rate of the converged episodes."""
CONVERGENCE_TAIL_DIVISOR = 20
"""The convergence claim reads the last ``len(log) // 20`` episodes (5 %; at least one)."""

CKM = {c: str(RunName.policy(knowledge.CKM.name, c)) for c in (0, 5, 10)}
"""CKM-PPO runs by CEP."""
PEC_5, LOS_5, OS_5 = (str(RunName.policy(k.name, 5)) for k in (knowledge.PEC, knowledge.LOS, knowledge.OS))
"""PEC-, LoS- and OS-PPO runs at CEP 5 m."""
PEC_DAMAGED, OS_DAMAGED = (str(RunName.damaged(k.name)) for k in knowledge.damaged_city_pair())
"""The damaged-city jobs: the variant with the online update (updated map), the one without (stale map)."""
PEC_5_OFFSET = f"{PEC_5}+offset"
"""``pec-cep5`` flown with the online compensation (``evaluate.compensated``)."""


def _fmt(m, lo, hi, digits=1) -> str:
    if not np.isfinite(m):
        return "–"
    return f"{m:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def _seed_fmt(r, metric: str, digits=1) -> str:
    """``; seeds [lo, hi]``: the interval over training seeds of a row of several seeds, else ''."""
    if int(getattr(r, "n_seeds", 1)) < 2:
        return ""
    lo, hi = getattr(r, f"{metric}_seed_low"), getattr(r, f"{metric}_seed_high")
    return f"; seeds [{lo:.{digits}f}, {hi:.{digits}f}]" if np.isfinite(lo) else ""


def policy_table(summary: pd.DataFrame) -> str:
    """Markdown table: one row per policy with mean and 95 % CI of the headline metrics (over
    layouts; for several training seeds also over seeds, see :func:`ckmtool.evaluation.seed_summary`)."""
    head = (
        "| policy | knowledge | CEP [m] | n | training seeds | success rate | flight time, successes [s] "
        "| flight time, failures = T_max [s] | link energy [J] | transmitter energy [J] | failed attempts "
        "| time / lower bound | time / tour bound, median (P90) |"
    )
    rows = [head, "|---|---|---:|---:|---:|---|---|---|---|---|---|---:|---:|"]
    for r in summary.itertuples():
        rows.append(
            f"| {r.policy} | {r.knowledge} | {r.cep_m:g} | {r.n} | {int(getattr(r, 'n_seeds', 1))} "
            f"| {_fmt(r.success_rate, r.success_rate_low, r.success_rate_high, 2)}{_seed_fmt(r, 'success_rate', 2)} "
            f"| {_fmt(r.flight_time_success_s, r.flight_time_success_s_low, r.flight_time_success_s_high)} "
            f"| {_fmt(r.flight_time_capped_s, r.flight_time_capped_s_low, r.flight_time_capped_s_high)}"
            f"{_seed_fmt(r, 'flight_time_capped_s')} "
            f"| {_fmt(r.energy_j, r.energy_j_low, r.energy_j_high)} "
            f"| {_fmt(r.transmitter_energy_j, r.transmitter_energy_j_low, r.transmitter_energy_j_high)} "
            f"| {_fmt(r.failed_attempts, r.failed_attempts_low, r.failed_attempts_high)} "
            f"| {getattr(r, 'flight_time_over_bound', float('nan')):.2f} "
            f"| {getattr(r, 'flight_time_over_tour_bound_median', float('nan')):.2f} "
            f"({getattr(r, 'flight_time_over_tour_bound_p90', float('nan')):.2f}) |"
        )
    return "\n".join(rows)


def _paired(paired: pd.DataFrame, a: str, b: str, metric: str):
    """``(mean, low, high, seed_low, seed_high, n_seeds)`` of metric_a - metric_b (``low``/``high``
    over layouts, ``seed_*`` over training seeds), or None when the pair was not evaluated."""
    if paired is None or len(paired) == 0:
        return None
    for x, y, sign in ((a, b, 1.0), (b, a, -1.0)):
        hit = paired[(paired.policy_a == x) & (paired.policy_b == y) & (paired.metric == metric)]
        if len(hit):
            r = hit.iloc[0]
            n = int(getattr(r, "n_seeds", 1))
            lo, hi = r.low, r.high
            slo, shi = (r.seed_low, r.seed_high) if n > 1 else (r.mean_diff, r.mean_diff)
            if sign < 0:  # the interval of -x from that of x
                lo, hi, slo, shi = -hi, -lo, -shi, -slo
            return (sign * r.mean_diff, lo, hi, slo, shi, n)
    return None


def _side(d) -> int:
    """-1 when both intervals of a :func:`_paired` difference lie below 0 (over layouts and over
    training seeds; for one seed the layout interval alone), +1 when both lie above, else 0."""
    _, lo, hi, slo, shi, _ = d
    return -1 if hi < 0 and shi < 0 else (1 if lo > 0 and slo > 0 else 0)


def _less(paired, a, b, metric, unit):
    """Claim "a < b" on a paired metric: holds when the intervals over layouts and over training
    seeds both lie below 0 (for one seed the layout interval alone)."""
    d = _paired(paired, a, b, metric)
    if d is None:
        return "not evaluated", f"needs policies {a} and {b}"
    m, lo, hi, slo, shi, n = d
    if m == lo == hi == slo == shi == 0:
        return "not decidable", (
            f"{a} − {b} = 0 {unit} on every layout ({'one training seed' if n < 2 else f'{n} training seeds'}):"
            " the metric cannot tell them apart"
        )
    verdict = "holds" if _side(d) < 0 else "does not hold"
    if n < 2:
        return (
            verdict,
            f"one training seed: {a} − {b} = {m:+.2f} {unit} (95 % CI over layouts [{lo:+.2f}, {hi:+.2f}])",
        )
    return verdict, (
        f"{n} training seeds: {a} − {b} = {m:+.2f} {unit} (95 % intervals over layouts "
        f"[{lo:+.2f}, {hi:+.2f}], over seeds [{slo:+.2f}, {shi:+.2f}])"
    )


def claims(
    *,
    paired: pd.DataFrame | None,
    sweep: pd.DataFrame | None,
    convergence: pd.DataFrame | None = None,
    seeds: pd.DataFrame | None = None,
) -> list[tuple[str, str, str]]:
    """``(claim, verdict, evidence)`` for each claim of the paper.

    Claim 1 is judged from ``seeds`` (``ckm_eval/seeds.parquet``) where it has the paired
    robust - plain rows: at a CEP > 0 it holds when both intervals, over training seeds and over
    test users, lie below 0; else from the point estimates of ``sweep``.
    """
    out = []
    # 1. robust CKM beats plain under positioning error (CKM accuracy)
    pair = None if seeds is None else seeds[(seeds.method == "robust-plain") & (seeds.cep_m > 0)]
    if pair is not None and len(pair):
        below = (pair.seed_high < 0) & (pair.users_high < 0)
        ev = "; ".join(
            f"CEP {r.cep_m:g}: {r.rmse_db:+.2f} dB, seeds [{r.seed_low:+.2f}, {r.seed_high:+.2f}], "
            f"users [{r.users_low:+.2f}, {r.users_high:+.2f}]"
            for r in pair.itertuples()
        )
        n = int(pair.n_seeds.min())
        verdict = "holds" if below.all() else ("partly" if below.any() else "does not hold")
        out.append(
            (
                "Robust CKM predicts the gain better than the plain CKM under error (RMSE)",
                verdict,
                f"robust - plain RMSE over {n} training seed{'s' if n > 1 else ''} (95 % intervals): " + ev,
            )
        )
    elif sweep is not None and {"robust", "plain"} <= set(sweep.method):
        noisy = sweep[sweep.cep_m > 0].pivot(index="cep_m", columns="method", values="rmse_db")
        better = noisy["robust"] < noisy["plain"]
        ev = ", ".join(
            f"CEP {c:g}: {r:.2f} vs {p:.2f} dB"
            for c, r, p in zip(noisy.index, noisy.robust, noisy.plain, strict=True)
        )
        verdict = "holds" if better.all() else ("partly" if better.any() else "does not hold")
        out.append(
            (
                "Robust CKM predicts the gain better than the plain CKM under error (RMSE)",
                verdict,
                ev + " (point estimates)",
            )
        )
    else:
        out.append(
            (
                "Robust CKM predicts the gain better than the plain CKM under error (RMSE)",
                "not evaluated",
                "needs eval-ckm",
            )
        )
    # 2. CKM-PPO flight time grows with CEP
    out.append(
        (
            "CKM-PPO flight time grows with CEP (CEP 0 < CEP 10)",
            *_less(paired, CKM[0], CKM[10], "flight_time_capped_s", "s"),
        )
    )
    # 3. at CEP 5: PEC < CKM < LoS
    v1, e1 = _less(paired, PEC_5, CKM[5], "flight_time_capped_s", "s")
    v2, e2 = _less(paired, CKM[5], LOS_5, "flight_time_capped_s", "s")
    both = next((v for v in ("not evaluated", "does not hold", "not decidable") if v in (v1, v2)), "holds")
    out.append(("At CEP 5 m flight time PEC < CKM < LoS", both, f"{e1}; {e2}"))
    # 4. convergence near 50 s
    if convergence is not None and len(convergence):
        verdict, ev = _convergence(convergence)
        out.append(("PPO converges to a completion time near 50 s (Fig. 9)", verdict, ev))
    else:
        out.append(
            ("PPO converges to a completion time near 50 s (Fig. 9)", "not evaluated", "needs a training log")
        )
    # 5. PEC beats OS after damage
    out.append(
        (
            "After damage, PEC (updated map) is faster than OS (stale map)",
            *_less(paired, PEC_DAMAGED, OS_DAMAGED, "flight_time_capped_s", "s"),
        )
    )
    # 6. scheduling saves energy, under both energy accountings (ckmtool.env.UavCommEnv): the
    # paper's transmitter energy (the power action counts in every slot) and the link energy
    for accounting, metric in (
        ("transmitter energy, the paper's", "transmitter_energy_j"),
        ("link energy", "energy_j"),
    ):
        out.append(
            (
                f"Online power scheduling saves energy (PEC < OS at CEP 5; {accounting})",
                *_less(paired, PEC_5, OS_5, metric, "J"),
            )
        )
    # beyond the paper, only when evaluated (evaluate.compensated): the online compensation
    if _paired(paired, PEC_5_OFFSET, PEC_5, "flight_time_capped_s") is not None:
        for other in (CKM[5], PEC_5):
            out.append(
                (
                    f"(ours) Online compensation: {PEC_5_OFFSET} faster than {other}",
                    *_less(paired, PEC_5_OFFSET, other, "flight_time_capped_s", "s"),
                )
            )
    return out


def _evaluated_teacher(summary: pd.DataFrame, teacher: str) -> str | None:
    """The policy of ``summary`` that is the reference ``teacher`` (same kind, knowledge and CEP:
    ``greedy`` is ``greedy-oracle-cep0``), or None when it was not flown."""
    want = RunName.parse(teacher)
    for name in summary.policy:
        run = RunName.parse(name) if RunName.is_valid(name) else None
        if run is not None and run.is_reference and run.kind == want.kind and run.spec == want.spec:
            return str(name)
    return None


def teacher_table(summary: pd.DataFrame, paired: pd.DataFrame | None) -> str | None:
    """Markdown table of every warm-started policy against its teacher (the ``teacher`` column of
    ``summary``) where both were flown: the paired differences of the flight time (failures =
    T_max) and of the success rate, judged on the flight time by :func:`_side`, the rule of
    :func:`_less` ("faster" when the intervals over layouts and over seeds both lie below 0, "slower"
    when both lie above, else "no difference shown").
    None when no policy has its teacher in the evaluation."""
    if "teacher" not in summary:
        return None
    rows = []
    for r in summary.itertuples():
        ref = _evaluated_teacher(summary, r.teacher) if r.teacher else None
        d = None if ref is None else _paired(paired, r.policy, ref, "flight_time_capped_s")
        if d is None:
            continue
        s = _paired(paired, r.policy, ref, "success") or (np.nan,) * 6
        m, lo, hi, slo, shi, n = d
        verdict = {-1: "faster", 0: "no difference shown", 1: "slower"}[_side(d)]
        seeds = f"; seeds [{slo:+.1f}, {shi:+.1f}]" if n > 1 else ""
        s_seeds = f"; seeds [{s[3]:+.2f}, {s[4]:+.2f}]" if n > 1 else ""
        rows.append(
            f"| {r.policy} | {ref} | {n} | {m:+.1f} [{lo:+.1f}, {hi:+.1f}]{seeds} "
            f"| {s[0]:+.2f} [{s[1]:+.2f}, {s[2]:+.2f}]{s_seeds} | **{verdict}** |"
        )
    if not rows:
        return None
    head = [
        "| policy | teacher | training seeds | flight time, failures = T_max: policy − teacher [s] "
        "| success rate: policy − teacher | policy vs teacher |",
        "|---|---|---:|---|---|---|",
    ]
    return "\n".join(head + rows)


def seeds_sentence(summary: pd.DataFrame) -> str:
    """How many training seeds the learned policies were flown with, and what that does to the
    numbers (the sentence under the title of ``summary.md``)."""
    n = summary["n_seeds"] if "n_seeds" in summary else pd.Series([1] * len(summary))
    learned = summary[[not RunName.parse(p.split("+")[0]).is_reference for p in summary.policy]]
    counts = sorted({int(k) for k in n[learned.index]}) if len(learned) else [1]
    seeds = learned["training_seeds"].iloc[0] if "training_seeds" in learned and len(learned) else "0"
    if counts == [1]:
        return (
            "Learned policies: one training seed each (seed 0; `evaluate.policy_seeds` adds replicates). "
            "Intervals are over the evaluation layouts only; they do not include the spread between trainings."
        )
    many = "/".join(map(str, counts))
    return (
        f"Learned policies: {many} training seeds each (train_policy.seed {seeds.replace(',', ', ')}; the "
        "non-learned references: one). A policy's value is the mean over seeds of the per-seed means; "
        "'[lo, hi]' is the interval over layouts (Student t of the seed-averaged per-layout values), "
        "'seeds [lo, hi]' the interval over training seeds (Student t of the per-seed means). A claim "
        "pairs the policies by layout within each seed and holds only when both intervals exclude 0."
    )


def _convergence(logs: pd.DataFrame) -> tuple[str, str]:
    """Verdict and evidence of the convergence claim from one log or several seeds' (``training_seed``)."""
    from ckmtool.stats import mean_ci

    seeds = logs.groupby("training_seed", sort=True) if "training_seed" in logs else [(0, logs)]
    tails = [(s, g.iloc[-max(1, len(g) // CONVERGENCE_TAIL_DIVISOR) :]) for s, g in seeds]
    rates = [float(t.success.mean()) for _, t in tails]
    if len(tails) == 1:
        tail = tails[0][1]
        ok = tail[tail.success]
        what = f"last {len(tail)} training episodes: success {rates[0]:.0%}"
        if len(ok) < 2:
            return "does not hold", what
        m, lo, hi = mean_ci(ok.flight_time_s, bounds=(0.0, np.inf))  # a flight time is >= 0
    else:
        means = [t.flight_time_s[t.success].mean() for _, t in tails]
        if any(not np.isfinite(x) for x in means):
            return "does not hold", f"{len(tails)} training seeds: a seed's tail has no success"
        m, lo, hi = mean_ci(means, bounds=(0.0, np.inf))
        what = (
            f"{len(tails)} training seeds, last {min(len(t) for _, t in tails)}+ episodes each: success "
            f"{min(rates):.0%}–{max(rates):.0%}; interval over the seeds' means"
        )
    near = (
        lo <= CONVERGENCE_TARGET_S + CONVERGENCE_TOLERANCE_S
        and hi >= CONVERGENCE_TARGET_S - CONVERGENCE_TOLERANCE_S
    )
    verdict = "holds" if (min(rates) >= CONVERGENCE_MIN_SUCCESS and near) else "does not hold"
    return verdict, f"{what}, flight time {m:.1f} s [{lo:.1f}, {hi:.1f}]"


def summary_markdown(
    summary,
    paired,
    sweep,
    convergence,
    *,
    profile: str,
    provenance: str,
    truth: str = "world",
    seeds=None,
) -> str:
    """The whole ``summary.md``; ``truth`` names who decided delivery (:data:`ckmtool.config.TRUTHS`)."""
    from ckmtool.config import TRUTH_LABELS

    lines = [
        "# ckmtool evaluation summary",
        "",
        f"Generated by `ckmtool evaluate` ({profile} profile; {TRUTH_LABELS[truth]}; {provenance}). "
        "Intervals are 95 % "
        "(Student t for means, Wilson for rates, paired t for differences on common layouts), "
        "clipped to the physical range: flight times in [0, T_max], energy, failed attempts and "
        "served users >= 0 (served <= users).",
        "",
        seeds_sentence(summary),
        "",
        "## Policies",
        "",
        policy_table(summary),
        "",
        "## The paper's claims",
        "",
        "| claim | ours | evidence |",
        "|---|---|---|",
    ]
    for claim, verdict, evidence in claims(paired=paired, sweep=sweep, convergence=convergence, seeds=seeds):
        lines.append(f"| {claim} | **{verdict}** | {evidence} |")
    teachers = teacher_table(summary, paired)
    if teachers is not None:
        lines += [
            "",
            "## Learned policies against their teachers",
            "",
            "Each warm-started policy against the non-learned expert it was cloned from (the "
            "`train_policy.imitation_expert` flown with the same knowledge and CEP), paired by layout "
            "(and by training seed; the expert flies once): mean and 95 % intervals over layouts and "
            "over training seeds. **faster** / **slower**: both intervals of the flight time exclude 0.",
            "",
            teachers,
        ]
    return "\n".join(lines) + "\n"
