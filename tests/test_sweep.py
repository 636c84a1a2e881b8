"""``ckmtool sweep``: spec checks, trial ids, resume, the summary, and the local and Ray engines giving
the same rows on two tiny trials (a 1 200-row data set, one-epoch maps)."""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from cli_args import TINY_DATA, TINY_ORACLE_POLICY, small
from cli_args import ok as _ok
from scipy import stats
from typer.testing import CliRunner

from ckmtool import sweep
from ckmtool.config import read_params_file
from ckmtool.errors import UserError
from ckmtool.layout import SweepLayout
from stages.cli import app

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()
CKM_SPEC = {
    "kind": "ckm",
    "profile": "small",
    "grid": {"train_ckm.seed": [0, 1]},
    "fixed": {
        "train_ckm.model.epochs": 1,
        "train_ckm.model.batch_size": 256,
        "eval_ckm.ceps_m": [0, 5],
        "eval_ckm.references": [],
    },
}
"""Two tiny trials: the robust map of training seeds 0 and 1, one epoch, scored at CEP 0 and 5 m."""


def _write_spec(path: Path, spec: dict) -> Path:
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A params.yaml copy and base artifacts holding a tiny data set (gen-data, small profile)."""
    root = tmp_path_factory.mktemp("sweep")
    params = root / "params.yaml"
    shutil.copy(ROOT / "params.yaml", params)
    _ok(["gen-data", *small(params, root / "art"), *TINY_DATA])
    return root, params, root / "art"


@pytest.fixture(scope="module")
def ckm_local(base):
    """The two ckm trials run on the local engine in this process: ``(spec, trials, out, rows)``."""
    root, params, art = base
    spec = sweep.parse_spec({**CKM_SPEC, "artifacts": str(art)}, "tiny", "test")
    out = root / "local"
    trials = sweep.expand(spec, read_params_file(params), out)
    result = sweep.run_sweep(spec, trials, sweep.LocalEngine(1), out)
    assert len(result.ran) == 2 and result.skipped == ()
    rows = {t.trial_id: pd.read_parquet(SweepLayout(out).result(t.trial_id)) for t in trials}
    return spec, trials, out, rows


# ------------------------------------------------------------------------------------------ the spec
def test_expansion_order_and_stable_ids(base, tmp_path):
    _, params, art = base
    raw = read_params_file(params)
    data = {
        "kind": "policy",
        "profile": "small",
        "artifacts": str(art),
        "grid": {
            "train_policy.knowledge,train_policy.cep_m": [["oracle", 0], ["pec", 5]],
            "base.seed": [0, 1, 2],
        },
        "fixed": {"evaluate.n_episodes": 3},
    }
    trials = sweep.expand(sweep.parse_spec(data, "s", "test"), raw, tmp_path / "o")
    points = [(dict(t.overrides)["train_policy.knowledge"], dict(t.overrides)["base.seed"]) for t in trials]
    assert points == [("oracle", 0), ("oracle", 1), ("oracle", 2), ("pec", 0), ("pec", 1), ("pec", 2)]
    first = dict(trials[0].overrides)
    assert first == {
        "evaluate.n_episodes": 3,
        "train_policy.knowledge": "oracle",
        "train_policy.cep_m": 0.0,
        "base.seed": 0,
    }
    # the id is the documented hash: SHA-256 of the canonical JSON of kind, profile and overrides
    text = json.dumps(
        {"kind": "policy", "profile": "small", "overrides": first}, sort_keys=True, separators=(",", ":")
    )
    assert trials[0].trial_id == hashlib.sha256(text.encode()).hexdigest()[:12]
    assert len({t.trial_id for t in trials}) == 6
    # same spec, other spelling (0.0 for 0, fixed written in a params.yaml section): the same ids
    respelled = {
        **data,
        "grid": {
            **data["grid"],
            "train_policy.knowledge,train_policy.cep_m": [["oracle", 0.0], ["pec", 5.0]],
        },
    }
    with_section = tmp_path / "params.yaml"
    with_section.write_text(
        params.read_text() + "\n" + yaml.safe_dump({"sweeps": {"seeds": respelled}}, sort_keys=False)
    )
    spec = sweep.parse_spec(*sweep.read_spec("seeds", with_section))
    assert [t.trial_id for t in sweep.expand(spec, read_params_file(with_section), tmp_path / "o")] == [
        t.trial_id for t in trials
    ]
    other = sweep.expand(sweep.parse_spec({**data, "profile": "fast"}, "s", "test"), raw, tmp_path / "o")
    assert not {t.trial_id for t in other} & {t.trial_id for t in trials}  # the profile is part of the id


@pytest.mark.parametrize(
    "spec, match",
    [
        ({"kind": "policy", "grdi": {}}, "unknown key(s) ['grdi']"),
        ({"kind": "tune"}, "kind must be one of policy, ckm"),
        ({"kind": "policy", "grid": {"base.seed": []}}, "expected a non-empty list"),
        ({"kind": "policy", "grid": {"train_policy.cep": [0]}}, "'train_policy.cep' is not a parameter key"),
        ({"kind": "policy", "grid": {"gen_data.n_uav_positions": [9]}}, "is not a parameter key"),
        (
            {"kind": "policy", "grid": {"train_policy.episodes": ["many"]}},
            "train_policy.episodes: expected an integer",
        ),
        ({"kind": "policy", "fixed": {"evaluate.policies": ["planner"]}}, "set by the sweep itself"),
        (
            {"kind": "policy", "grid": {"train_policy.knowledge,train_policy.cep_m": [["oracle"]]}},
            "a list of 2 values",
        ),
        (
            {"kind": "policy", "fixed": {"base.seed": 1}, "grid": {"base.seed": [0, 1]}},
            "base.seed is set twice",
        ),
        ({"kind": "policy", "grid": {"base.seed": [1, 1]}}, "a value is listed twice"),
        ({"kind": "policy", "profile": "huge"}, "unknown profile 'huge'"),
        (None, "no such file, and no sweeps.missing.yaml"),
    ],
)
def test_bad_specs_are_one_error_line_and_write_nothing(tmp_path, params_file, spec, match):
    path = _write_spec(tmp_path / "spec.yaml", spec) if spec is not None else tmp_path / "missing.yaml"
    out = tmp_path / "out"
    r = runner.invoke(
        app, ["sweep", str(path) if spec else path.name, "--params", str(params_file), "--out", str(out)]
    )
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == 2 and len(lines) == 1 and lines[0].startswith("error: "), r.output
    assert match in lines[0], lines[0]
    assert not out.exists()


def test_engine_choices_and_a_missing_ray(monkeypatch):
    with pytest.raises(UserError, match="--address needs --engine ray"):
        sweep.make_engine("local", address="127.0.0.1:6379")
    for jobs in (0, 100_000):
        with pytest.raises(UserError, match=r"--jobs must be an integer in \[1, 1024\]"):
            sweep.make_engine("local", jobs=jobs)
    for key, value in sweep.LOCAL_RAY_ENV.items():  # the engine sets them: restored after the test
        monkeypatch.setenv(key, value)
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    with pytest.raises(UserError, match=r"pip install 'ckmtool\[ray\]'"):
        sweep.make_engine("ray")
    with pytest.raises(UserError, match=r"pip install 'ckmtool\[ray\]'"):  # also where Ray is imported
        next(sweep.RayEngine().map(len, [[1]]))
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:6379")
    with pytest.raises(UserError, match="a cluster .* has its own"):
        sweep.RayEngine(num_cpus=2)


# ------------------------------------------------------------------------------------------ running
def test_ckm_trials_rows_and_summary(ckm_local):
    spec, trials, out, rows = ckm_local
    for t in trials:
        got = rows[t.trial_id]
        assert list(got.columns[:3]) == ["trial_id", "kind", "profile"] and set(got.trial_id) == {t.trial_id}
        assert set(got.method) == {"robust"} and sorted(got.cep_m) == [0.0, 5.0]
        assert set(got["train_ckm.seed"]) == {dict(t.overrides)["train_ckm.seed"]}
        assert set(got["eval_ckm.ceps_m"]) == {"[0.0,5.0]"}  # a list parameter as JSON text
    # the two seeds trained two different maps (else the interval below would test nothing)
    a, b = (rows[t.trial_id].set_index("cep_m").rmse_db for t in trials)
    assert (a != b).all()
    summary = pd.read_parquet(SweepLayout(out).summary)
    got = summary[(summary.metric == "rmse_db") & (summary.cep_m == 5.0)].iloc[0]
    x = np.array([a[5.0], b[5.0]])
    half = stats.t.ppf(0.975, 1) * x.std(ddof=1) / np.sqrt(2)  # 12.706 * s / sqrt(2)
    assert got["n"] == 2 and got.trials == ",".join(t.trial_id for t in trials)
    assert got["mean"] == pytest.approx(x.mean(), rel=1e-12)
    assert got.low == pytest.approx(max(0.0, x.mean() - half), rel=1e-12)
    assert got.high == pytest.approx(x.mean() + half, rel=1e-12)
    assert "train_ckm.seed" not in summary.columns  # aggregated over
    assert "| robust | 5 |" in SweepLayout(out).report.read_text()


def test_resume_runs_only_missing_or_broken_trials(ckm_local, monkeypatch, params_file):
    spec, trials, out, rows = ckm_local
    calls = []

    def counting(trial):
        calls.append(trial.trial_id)
        return real(trial)

    real = sweep.run_trial
    monkeypatch.setattr(sweep, "run_trial", counting)
    spec_file = _write_spec(out.parent / "tiny.yaml", {**CKM_SPEC, "artifacts": trials[0].artifacts})
    args = [
        "sweep",
        str(spec_file),
        "--params",
        str(out.parent / "params.yaml"),
        "--out",
        str(out),
        "--resume",
    ]
    r = _ok(args)
    assert calls == [] and "ran 0 trial(s), kept 2" in r.output
    layout = SweepLayout(out)
    first, second = trials
    layout.result(first.trial_id).unlink()
    layout.result(second.trial_id).write_bytes(b"not parquet")
    r = _ok(args)
    assert sorted(calls) == sorted([first.trial_id, second.trial_id]) and "ran 2 trial(s), kept 0" in r.output
    for t in trials:  # rerun in the same trial folders: the same rows
        pd.testing.assert_frame_equal(pd.read_parquet(layout.result(t.trial_id)), rows[t.trial_id])


def test_policy_trials_and_a_failing_one(base, tmp_path):
    """Policy trials (train-policy + evaluate of the run); a failing trial is one error line."""
    root, params, art = base
    episodes = dict(zip(TINY_ORACLE_POLICY[::2], TINY_ORACLE_POLICY[1::2], strict=True))
    spec = {
        "kind": "policy",
        "profile": "small",
        "artifacts": str(art),
        "grid": {"train_policy.seed": [0, 1]},
        "over": "train_policy.seed",
        "fixed": {
            "train_policy.knowledge": episodes["--knowledge"],
            "train_policy.cep_m": 0,
            "train_policy.episodes": int(episodes["--episodes"]),
            "train_policy.n_envs": int(episodes["--n-envs"]),
            "train_policy.imitation_missions": 0,
            "evaluate.n_episodes": 2,
        },
    }
    out = tmp_path / "out"
    r = _ok(
        [
            "sweep",
            str(_write_spec(tmp_path / "p.yaml", spec)),
            "--params",
            str(params),
            "--out",
            str(out),
            "--jobs",
            "2",
        ]
    )
    assert "ran 2 trial(s)" in r.output
    summary = pd.read_parquet(SweepLayout(out).summary)
    assert set(summary.policy) == {"oracle-cep0"} and (summary.n[summary.metric == "success_rate"] == 2).all()
    results = sorted(SweepLayout(out).results_dir.glob("*.parquet"))
    assert len(results) == 2 and all(len(pd.read_parquet(p)) == 1 for p in results)  # one summary row each
    # each trial flew its own training seed (seed 1: policy/oracle-cep0-seed1, linked as its run)
    flown = {}
    for p in results:
        row = pd.read_parquet(p).iloc[0]
        info = json.loads(
            (SweepLayout(out).trial(row.trial_id) / "policy" / "oracle-cep0" / "policy.json").read_text()
        )
        flown[int(row["train_policy.seed"])] = info["training_seed"]
    assert flown == {0: 0, 1: 1}
    assert summary.n[summary.metric == "success_rate"].tolist() == [2]
    bad = {
        **spec,
        "fixed": {**spec["fixed"], "train_policy.knowledge": "ckm"},
    }  # no CKM in the base artifacts
    r = runner.invoke(
        app,
        [
            "sweep",
            str(_write_spec(tmp_path / "b.yaml", bad)),
            "--params",
            str(params),
            "--out",
            str(tmp_path / "b"),
        ],
    )
    last = [ln for ln in r.output.splitlines() if ln.strip()][-1]
    assert r.exit_code == 2 and last.startswith("error: sweep trial ") and "failed: " in last, r.output


def test_process_pool_yields_every_item_and_names_the_failing_one():
    """``LocalEngine(jobs > 1)``: fresh processes, results as they finish, tagged with their index."""
    import math

    got = dict(sweep.LocalEngine(2).map(math.sqrt, [4.0, 9.0, 16.0]))
    assert got == {0: 2.0, 1: 3.0, 2: 4.0}
    with pytest.raises(sweep.TrialFailed) as failed:
        list(sweep.LocalEngine(2).map(math.sqrt, [4.0, -1.0]))
    assert failed.value.index == 1 and isinstance(failed.value.cause, ValueError)


def test_ray_engine_gives_the_local_rows(ckm_local, monkeypatch, tmp_path):
    """The key test: the same two trials as Ray core tasks on a loopback-only local instance
    (../shared/ray-notes.md) give bit-identical rows."""
    for key, value in sweep.LOCAL_RAY_ENV.items():  # before `import ray`, which reads them
        monkeypatch.setenv(key, value)
    home = tmp_path / "home"  # Ray's usage module probes cloud metadata unless this file exists
    home.mkdir()
    (home / "ray_bootstrap_config.yaml").write_text("")
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    ray = pytest.importorskip("ray")
    spec, trials, _, rows = ckm_local
    temp_dir = tempfile.mkdtemp(prefix="r", dir="/tmp")  # short: Unix socket paths < 108 bytes
    out = tmp_path / "ray"
    try:
        ray_trials = sweep.expand(spec, trials[0].raw, out)
        result = sweep.run_sweep(spec, ray_trials, sweep.RayEngine(num_cpus=2, temp_dir=temp_dir), out)
        assert not ray.is_initialized()
    finally:
        if ray.is_initialized():
            ray.shutdown()
        shutil.rmtree(temp_dir, ignore_errors=True)
    assert sorted(result.ran) == sorted(rows)
    for t in ray_trials:
        pd.testing.assert_frame_equal(
            pd.read_parquet(SweepLayout(out).result(t.trial_id)), rows[t.trial_id], check_exact=True
        )


def test_the_example_spec_expands():
    """``sweeps/seeds.yaml`` (README): the 7 runs of the claims x 3 seeds on the fast profile (not run)."""
    spec = sweep.parse_spec(*sweep.read_spec(ROOT / "sweeps" / "seeds.yaml", ROOT / "params.yaml"))
    trials = sweep.expand(spec, read_params_file(ROOT / "params.yaml"), "artifacts/sweeps/seeds")
    runs = {
        (dict(t.overrides)["train_policy.knowledge"], dict(t.overrides)["train_policy.cep_m"]) for t in trials
    }
    assert (
        len(trials) == 21 and len(runs) == 7 and spec.profile == "fast" and spec.over == "train_policy.seed"
    )
    assert {t.record["train_policy"]["episodes"] for t in trials} == {2000}  # the fast profile's


# ------------------------------------------------------------------------------------------ bounded sweeps
def _grid_spec(n_axes: int, n_values: int) -> dict:
    keys = ["train_policy.seed", "evaluate.layout_seed", "base.seed", "train_policy.n_epochs"]
    keys += ["evaluate.n_episodes", "train_policy.dagger_rounds"]
    return {
        "kind": "policy",
        "profile": "small",
        "grid": {k: list(range(1, n_values + 1)) for k in keys[:n_axes]},
    }


def test_the_trial_count_is_the_product_of_the_axes_and_a_huge_grid_is_refused_at_once():
    import time

    spec = sweep.parse_spec(_grid_spec(6, 100), "huge", "test")
    start = time.monotonic()
    assert sweep.count_trials(spec) == 100**6
    with pytest.raises(
        UserError, match=r"100 x 100 x 100 x 100 x 100 x 100 grid values give 1,000,000,000,000"
    ):
        sweep.expand(spec, read_params_file(ROOT / "params.yaml"), "unused")
    assert time.monotonic() - start < 5.0  # nothing was materialised (10^12 trials would take days)
    assert sweep.check_trials(spec, max_trials=10**12) == 10**12  # asked for: allowed
    for bad in (0, -1, True):
        with pytest.raises(UserError, match="--max-trials must be an integer >= 1"):
            sweep.check_trials(spec, max_trials=bad)


def test_checking_trials_is_fast_and_shows_progress():
    """The params file's layers are validated once per sweep, not once per trial (1 000 trials took
    24 s before; about 3 s now on a busy 2-core machine)."""
    import time
    from contextlib import contextmanager

    import ckmtool.evaluation  # noqa: F401  (the sections' imports are not the sweep's cost)
    import ckmtool.policy  # noqa: F401

    calls = []

    @contextmanager
    def progress(*tasks):
        calls.append(tasks)
        yield [lambda done, total=None: calls.append(done) for _ in tasks]

    spec = sweep.parse_spec(_grid_spec(3, 10), "thousand", "test")
    start = time.monotonic()
    trials = sweep.expand(spec, read_params_file(ROOT / "params.yaml"), "unused", progress=progress)
    assert len(trials) == 1000 and len({t.trial_id for t in trials}) == 1000
    assert time.monotonic() - start < 15.0
    assert (
        calls[0] == (("sweep thousand: checking 1,000 trials", 1000),) and calls[1] == 1 and calls[-1] == 1000
    )


def test_max_trials_flag_defaults_to_the_library_limit():
    import inspect

    from stages import sweep as stage

    assert inspect.signature(stage.command).parameters["max_trials"].default == sweep.MAX_TRIALS


@pytest.mark.parametrize(
    "address, endpoint",
    [
        ("10.0.0.5:6379", ("10.0.0.5", 6379)),
        ("ray://head:10001", ("head", 10001)),
        ("[::1]:6379", ("::1", 6379)),
    ],
)
def test_cluster_addresses_are_parsed(address, endpoint):
    assert sweep.cluster_endpoint(address) == endpoint


@pytest.mark.parametrize("address", ["head", "head:port", "http://head:8265", "head:0", "head:99999"])
def test_malformed_cluster_addresses_are_one_line(address):
    with pytest.raises(UserError, match="expected host:port"):
        sweep.cluster_endpoint(address)


def test_an_unreachable_cluster_is_one_clear_line_within_seconds(monkeypatch):
    import time

    pytest.importorskip("ray")
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    start = time.monotonic()
    with pytest.raises(UserError, match=r"^cannot reach the Ray cluster at 127\.0\.0\.1:1 \("):
        sweep.make_engine("ray", address="127.0.0.1:1")
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:1")
    with pytest.raises(UserError, match="cannot reach the Ray cluster at 127.0.0.1:1"):
        next(sweep.RayEngine().map(len, [[1]]))
    assert time.monotonic() - start < RAY_BOUND_S


RAY_BOUND_S = 2 * sweep.RAY_CONNECT_TIMEOUT_S
"""A refused connection fails at once; an address that drops packets within the connect timeout."""
