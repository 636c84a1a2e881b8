"""Figures that could say something other than the evaluation: one case each (rows of the README's
Reliability table, after those of tests/test_reliability.py).

Every row of :data:`CASES` is ``(id, bad input or fault, behaviour)``; :func:`test_case` runs the
check registered under the row's id. The cases share one tiny evaluation of the module's 2-episode
oracle-cep0 policy (and the greedy reference, both at CEP 0) and the figures drawn from it; every
figure is caught as it is saved, so its axes and text are checked, not only its file.
"""

from __future__ import annotations

import shutil

import numpy as np
import pandas as pd
import pytest
from cli_args import ONE_SEED
from reliability_support import Cases, World, invoke

# fmt: off
CASES = [
    ("fig9-sampled-vs-deterministic", "Fig. 9 of a policy whose training roll-outs (PPO's sampled actions) fail while `evaluate` flies its mean action", "the curves and the success rate are labelled training roll-outs with sampled actions (the rate over the last 20 or more episodes, with its count, not one episode); the evaluation's deterministic success rate and mean completion time (from `eval/summary.parquet`) are a dashed line and a line of text"),
    ("figures-one-cep", "`flight_time_vs_cep` when every evaluated policy has the same CEP (`greedy`, `oracle-cep0`)", "one x position per policy, named by its tick, and the x label says that only one CEP (0 m) was evaluated: no axis of +-0.01 m around it"),
]
# fmt: on

RELIABILITY = Cases(CASES)
check = RELIABILITY.check
_DRAWN: dict[int, tuple[dict, pd.DataFrame]] = {}


def _drawn(world: World) -> tuple[dict, pd.DataFrame]:
    """``({figure stem: Figure}, eval summary)`` of one evaluation of greedy and oracle-cep0 and its
    figures (made once per module)."""
    if id(world) in _DRAWN:
        return _DRAWN[id(world)]
    from ckmtool import plotting

    out, _ = world.policy_copy()
    shutil.copytree(world.data_root / "data", out / "data")
    r = invoke(
        ["evaluate", *world.args(out), *ONE_SEED, "--policies", "greedy,oracle-cep0", "--n-episodes", "2"]
    )
    assert r.exit_code == 0, r.output
    drawn: dict = {}
    save = plotting.save_figure

    def catch(fig, stem):
        drawn[stem.name] = fig
        return save(fig, stem)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(plotting, "save_figure", catch)
        r = invoke(["figures", "--out", out])
    assert r.exit_code == 0, r.output
    summary = pd.read_parquet(out / "eval" / "summary.parquet")
    _DRAWN[id(world)] = drawn, summary
    return drawn, summary


def _text(fig) -> str:
    return "\n".join(t.get_text() for t in fig.texts).replace("\n    ", " ")


@check("fig9-sampled-vs-deterministic")
def _(world):
    drawn, summary = _drawn(world)
    fig = drawn["fig9_convergence_oracle-cep0"]
    log = pd.read_parquet(world.policy_root / "policy" / "oracle-cep0" / "episodes.parquet")
    n = len(log)  # the tiny training: a tail of every episode it logged
    wins = int(log.success.sum())
    text = _text(fig)
    assert (
        f"training roll-outs (sampled actions), last {n} of {n} episodes: success {wins / n:.0%} ({wins}/{n})"
        in text
    )
    row = summary.set_index("policy").loc["oracle-cep0"]
    assert (
        f"evaluate (deterministic actions, {int(row.n)} layouts; truth: world model): success {row.success_rate:.0%}"
        in text
    )
    (line,) = [ln for ln in fig.axes[0].get_lines() if ln.get_label().startswith("evaluate")]
    assert np.allclose(line.get_ydata(), row.flight_time_capped_s)
    assert "deterministic actions" in line.get_label()
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels[0].startswith("training roll-outs (sampled actions")


@check("figures-one-cep")
def _(world):
    drawn, summary = _drawn(world)
    assert set(summary.cep_m) == {0.0}
    fig = drawn["flight_time_vs_cep"]
    for ax in fig.axes:
        lo, hi = ax.get_xlim()
        assert 1.5 < hi - lo < 3.0, (lo, hi)  # a unit per policy
        assert sorted(t.get_text() for t in ax.get_xticklabels()) == ["greedy", "oracle-cep0"]
        assert "only one CEP evaluated: 0 m" in ax.get_xlabel()


# ------------------------------------------------------------------------------------------ the tests
test_case, test_every_case_has_a_check = RELIABILITY.tests()
