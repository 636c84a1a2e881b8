"""The world-model reference floors of eval-ckm (ckmtool.ckm.references) and the position posterior.

Kriging weights are checked against hand solutions of the 2x2 / 3x3 systems; the floors against the
world model queried directly; the posterior sampler against truncated-normal moments.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy.stats import truncnorm

from ckmtool.artifacts import read_table, write_table
from ckmtool.channel import World
from ckmtool.ckm.evaluation import cep_sweep
from ckmtool.ckm.kriging import ExponentialKriging, simple_kriging_weights
from ckmtool.ckm.references import (
    GeometryReference,
    KrigingReference,
    PosteriorKrigingReference,
    make_references,
    shadowing_kriging,
)
from ckmtool.errors import UserError
from ckmtool.knowledge import QueryContext
from ckmtool.positioning import error_sigma_m, report_positions, sample_true_positions
from ckmtool.scene import Scene, SceneParams
from ckmtool.schemas import GU_COLUMNS, UAV_COLUMNS

L = 50.0  # correlation distance of the hand cases [m]


# ------------------------------------------------------------------------------------------ kriging
def test_two_point_weights_by_hand():
    # C = [[1, e^-1], [e^-1, 1]], c = [e^-0.5, e^-0.5]  ->  w = e^-0.5 / (1 + e^-1) = 0.443409 each
    w = simple_kriging_weights([[[0.0, 0.0], [50.0, 0.0]]], [[25.0, 0.0]], L)
    np.testing.assert_allclose(w, [[0.443409, 0.443409]], atol=1e-6)
    # off centre, d1 = 10, d2 = 40, D = 50: w = [r1 - r r2, r2 - r r1] / (1 - r^2)
    # r = e^-1 = 0.367879, r1 = e^-0.2 = 0.818731, r2 = e^-0.8 = 0.449329 -> [0.755705, 0.171320]
    w = simple_kriging_weights([[[0.0, 0.0], [0.0, 50.0]]], [[0.0, 10.0]], L)
    np.testing.assert_allclose(w, [[0.755705, 0.171320]], atol=1e-6)


def test_three_point_weights_by_hand():
    # equilateral triangle, side 50 m, query at the centroid (r = 50 / sqrt 3 = 28.8675 m):
    # by symmetry w (1 + 2 e^-1) = e^-0.57735  ->  w = 0.561384 / 1.735759 = 0.323423
    h = 50.0 * math.sqrt(3) / 2
    tri = [[0.0, 0.0], [50.0, 0.0], [25.0, h]]
    w = simple_kriging_weights([tri], [[25.0, h / 3]], L)
    np.testing.assert_allclose(w, [[0.323423] * 3], atol=1e-6)
    # three points on a line: the exponential covariance is Markov along it, so the far point is
    # screened off (weight 0) and the two near ones get the 2-point weights
    line = [[0.0, 0.0], [50.0, 0.0], [100.0, 0.0]]
    w = simple_kriging_weights([line], [[75.0, 0.0]], L)
    np.testing.assert_allclose(w, [[0.0, 0.443409, 0.443409]], atol=1e-6)
    # at a sample point the prediction is that sample (exact interpolator)
    np.testing.assert_allclose(simple_kriging_weights([line], [[50.0, 0.0]], L), [[0, 1, 0]], atol=1e-9)


def test_kriging_predicts_weighted_values_and_averages_repeated_positions():
    xy = [[0.0, 0.0], [50.0, 0.0], [50.0, 0.0]]  # the second position twice: values 1 and 3 -> 2
    krig = ExponentialKriging(xy, [4.0, 1.0, 3.0], corr_m=L, neighbors=32)
    assert krig.neighbors == 2 and len(krig.xy_m) == 2  # fewer samples than neighbours: all
    np.testing.assert_allclose(krig.predict([[25.0, 0.0]]), [0.443409 * (4 + 2)], atol=1e-5)
    # batched queries give the same numbers one by one
    q = np.array([[25.0, 0.0], [10.0, 5.0], [300.0, 200.0]])
    np.testing.assert_allclose(krig.predict(q), [krig.predict(p[None])[0] for p in q], rtol=1e-12)
    with pytest.raises(UserError, match="kriging"):
        ExponentialKriging([[0.0, 0.0]], [1.0], corr_m=0.0)


# ------------------------------------------------------------------------------------------ floors
@pytest.fixture(scope="module")
def city():
    """A random city, its world, 40 training users x 5 links and 30 test links."""
    rng = np.random.default_rng(7)
    scene = Scene.random(SceneParams(n_buildings=30, n_plants=10), rng)
    world = World(scene)

    def links(n_users, per_user):
        gu = np.repeat(scene.sample_ground_users(n_users, rng, height_m=(0.0, 250.0)), per_user, axis=0)
        uav = np.column_stack([rng.uniform(0, 1000, len(gu)), rng.uniform(0, 1000, len(gu))])
        uav = np.column_stack([uav, rng.uniform(250, 750, len(gu))])
        cols = dict(zip(UAV_COLUMNS + GU_COLUMNS, np.hstack([uav, gu]).T, strict=True))
        terms = world.terms(uav, gu)
        return pd.DataFrame({**cols, "gain_db": terms.gain_db, "los": terms.los})

    return scene, world, links(40, 5), links(30, 1)


def test_geometry_floor_is_the_shadow_free_world_gain_at_the_reported_position(city):
    scene, world, _, test = city
    kw = dict(ceps_m=[0.0, 5.0], convention="paper", size_m=scene.size_m, keep_samples=len(test))
    sweep, samples = cep_sweep(
        {"ref-geometry": GeometryReference(world)}, test, rng=np.random.default_rng(3), **kw
    )
    # the same reported positions, drawn again from the same generator sequence
    rng = np.random.default_rng(3)
    rng.choice(len(test), size=len(test), replace=False)
    uav, gu = test[UAV_COLUMNS].to_numpy(), test[GU_COLUMNS].to_numpy()
    for cep in (0.0, 5.0):
        reported = report_positions(gu, cep, "paper", rng, scene.size_m)
        terms = world.terms(uav, reported)
        free = terms.gain_db - terms.shadow_db
        got = samples[samples.cep_m == cep].sort_values("row").predicted_gain_db.to_numpy()
        np.testing.assert_allclose(got, free, rtol=0, atol=1e-9)
        row = sweep[sweep.cep_m == cep].iloc[0]
        assert row.reference and row.rmse_db == pytest.approx(np.sqrt(np.mean((free - test.gain_db) ** 2)))
    assert np.any(np.abs(world.gain_db(uav, gu) - free) > 0.1)  # the shadowing is really left out


def test_kriging_floor_reproduces_training_labels_and_shrinks_far_away(city):
    _, world, train, _ = city
    ref = KrigingReference(world, shadowing_kriging(world, train, neighbors=8))
    uav, gu = train[UAV_COLUMNS].to_numpy(), train[GU_COLUMNS].to_numpy()
    # at a training user's own position the kriged shadowing is its own: the label comes back
    np.testing.assert_allclose(ref.predict_gain_db(uav, gu), train.gain_db, atol=1e-6)
    # z is sigma-standardised: the same user's links in LoS and NLoS give one value of z
    terms = world.terms(uav, gu)
    z = terms.shadow_db / world.params.shadow_sigma_db(terms.los)
    assert np.ptp(z.reshape(-1, 5), axis=1).max() < 1e-5
    # one sample 600 m away: the weight is its correlation e^-12, so far away kriging returns the mean 0
    krig = ExponentialKriging(gu[:1, :2], [1.0], corr_m=50.0)
    assert krig.predict(gu[:1, :2] + [600.0, 0.0])[0] == pytest.approx(math.exp(-12), rel=1e-9)


# ------------------------------------------------------------------------------------------ posterior
def test_posterior_of_a_zero_error_is_the_point_value(city):
    scene, world, train, test = city
    uav, gu = test[UAV_COLUMNS].to_numpy(), test[GU_COLUMNS].to_numpy()
    draws = sample_true_positions(gu, 0.0, "paper", 8, None, low_m=(0, 0, 0), high_m=(1000, 1000, 250))
    assert draws.shape == (len(gu), 8, 3) and np.array_equal(draws, np.repeat(gu[:, None], 8, axis=1))
    refs = make_references(
        ["ref-kriging", "ref-kriging-posterior"],
        world=world,
        train_df=train,
        user_height_m=(0.0, 250.0),
        convention="paper",
        neighbors=8,
        draws=16,
        rng=np.random.default_rng(0),
    )
    assert isinstance(refs["ref-kriging-posterior"], PosteriorKrigingReference)
    ctx = QueryContext(cep_m=0.0)
    point = refs["ref-kriging"].predict_gain_db(uav, gu, ctx=ctx)
    np.testing.assert_array_equal(refs["ref-kriging-posterior"].predict_gain_db(uav, gu, ctx=ctx), point)
    # under error the posterior mean differs from the point value (it averages K draws)
    noisy = refs["ref-kriging-posterior"].predict_gain_db(uav, gu, ctx=QueryContext(cep_m=5.0))
    assert np.all(np.isfinite(noisy)) and np.abs(noisy - point).max() > 0.1


def test_posterior_draws_follow_the_truncated_gaussian():
    rng = np.random.default_rng(1)
    s = error_sigma_m(5.0, "paper")  # 7.41 m per axis
    low, high = np.array([0.0, 0.0, 0.0]), np.array([1000.0, 1000.0, 250.0])
    # inside: N(reported, s^2) per axis; at z = 0 (the box edge): half-normal, mean s sqrt(2/pi)
    reported = np.array([[500.0, 400.0, 0.0]])
    d = sample_true_positions(reported, 5.0, "paper", 40_000, rng, low_m=low, high_m=high)[0]
    se = s / math.sqrt(len(d))
    assert abs(d[:, 0].mean() - 500.0) < 4 * se and abs(d[:, 1].std() - s) < 0.02 * s
    assert d[:, 2].min() >= 0 and abs(d[:, 2].mean() - s * math.sqrt(2 / math.pi)) < 4 * se
    # a reported height 10 sigma above the box: the truncated tail (mirrored inverse CDF keeps precision)
    top = np.array([[500.0, 500.0, 250.0 + 10 * s]])
    z = sample_true_positions(top, 5.0, "paper", 20_000, rng, low_m=low, high_m=high)[0][:, 2]
    want = 250.0 + 10 * s - s * truncnorm.mean(10.0, 10.0 + 250.0 / s)  # mirrored about the mean
    assert z.max() <= 250.0 and abs(z.mean() - want) < 0.01 * s
    # circular convention: no height error, so the draws keep the reported height
    c = sample_true_positions(reported, 5.0, "circular", 100, rng, low_m=low, high_m=high)[0]
    assert np.all(c[:, 2] == 0.0) and c[:, 0].std() > 1.0


def test_posterior_draws_avoid_forbidden_regions():
    scene = Scene(buildings=[(480.0, 480.0, 520.0, 520.0, 60.0)], size_m=(1000.0, 1000.0, 750.0))
    rng = np.random.default_rng(2)
    reported = np.array([[500.0, 500.0, 10.0], [470.0, 500.0, 10.0]])  # in the building / beside it
    d = sample_true_positions(
        reported,
        5.0,
        "paper",
        3000,
        rng,
        low_m=(0, 0, 0),
        high_m=(1000, 1000, 250),
        allowed=lambda p: ~scene.inside_building(p),
    )
    assert not scene.inside_building(d.reshape(-1, 3)).any()
    # beside the wall (10 m = 1.35 sigma from it) the cut-off tail moves the mean away from the
    # building by sigma phi(1.35) / Phi(1.35) = 1.3 m (standard error 0.14 m)
    assert d[1, :, 0].mean() < 470.0 - 0.6


# ------------------------------------------------------------------------------------------ table
def test_cep_sweep_table_round_trip_and_old_tables(tmp_path):
    row = dict(method="x", cep_m=0.0, convention="paper", rmse_db=1.0, mae_db=0.5, p90_abs_error_db=1.5)
    row |= dict(bias_db=0.0, decision_accuracy=0.9, n=10)
    df = pd.DataFrame(
        [row | {"method": "robust", "reference": False}, row | {"method": "ref-kriging", "reference": True}]
    )
    back, _ = read_table(
        write_table(df, tmp_path / "s.parquet", schema="cep_sweep", meta={}), schema="cep_sweep"
    )
    pd.testing.assert_frame_equal(back, df)
    # a table written before the column existed reads with reference False
    import pyarrow as pa
    import pyarrow.parquet as pq

    old = pa.Table.from_pandas(df.drop(columns="reference"), preserve_index=False)
    old = old.replace_schema_metadata({b"ckmtool": b'{"schema": "cep_sweep"}'})
    pq.write_table(old, tmp_path / "old.parquet")
    back, _ = read_table(tmp_path / "old.parquet", schema="cep_sweep")
    assert list(back.columns) == list(df.columns) and not back.reference.any()


def test_format_table_puts_references_last_and_marks_them():
    from ckmtool.pipeline.eval_ckm import format_table

    rows = [("ref-geometry", True, 4.0), ("robust", False, 6.0), ("knn", False, 7.0)]
    sweep = pd.DataFrame(
        [dict(method=m, cep_m=c, rmse_db=v + c, reference=r) for m, r, v in rows for c in (0.0, 5.0)]
    )
    lines = format_table(sweep).splitlines()
    assert lines[2].startswith("| robust | 6.00 | 11.00 |") and lines[3].startswith("| knn |")
    assert lines[4] == "| ref-geometry *(reference)* | 4.00 | 9.00 |"


def test_references_parameter():
    from ckmtool.ckm.params import EvalCkmParams
    from ckmtool.config import ConfigError

    assert EvalCkmParams().references == ("ref-geometry", "ref-kriging", "ref-kriging-posterior")
    assert EvalCkmParams(references=()).references == ()  # no reference rows
    for bad in (("ref-magic",), ("ref-kriging", "ref-kriging")):
        with pytest.raises(ConfigError, match="eval_ckm.references"):
            EvalCkmParams(references=bad)
    with pytest.raises(ConfigError, match="reference_draws"):
        EvalCkmParams(reference_draws=0)


def test_rmse_figure_draws_references_dashed_and_labelled():
    import matplotlib

    matplotlib.use("Agg")
    from ckmtool.plotting import cep_sweep_figure

    rows = [("robust", False), ("ref-kriging", True)]
    sweep = pd.DataFrame(
        [
            dict(method=m, cep_m=c, rmse_db=1.0 + c, convention="paper", reference=r)
            for m, r in rows
            for c in (0, 5)
        ]
    )
    lines = {ln.get_label(): ln for ln in cep_sweep_figure(sweep).axes[0].get_lines()}
    ref = [ln for label, ln in lines.items() if label.startswith("reference:")]
    assert len(ref) == 1 and ref[0].get_linestyle() == "--"
    assert lines["robust CKM (PEC)"].get_linestyle() == "-"
    # an old table without the column: no reference lines
    old = cep_sweep_figure(sweep.drop(columns="reference")).axes[0].get_lines()
    assert all(ln.get_linestyle() == "-" for ln in old)


# ---------------------------------------------------------------------- seed statistics (eval-ckm)
def test_seed_statistics_hand_values():
    """Three seeds, every link with the same |error| per map: RMSE = |error| exactly, the seed interval
    is the Student t interval of the per-seed differences, and resampling users changes nothing."""
    from scipy import stats

    from ckmtool.ckm.evaluation import seed_statistics

    users = np.repeat(np.arange(10), 3)  # 10 users x 3 links
    sign = np.where(np.arange(30) % 2, 1.0, -1.0)
    errors = {}
    for s, r in zip((0, 1, 2), (1.0, 1.1, 1.2), strict=True):
        errors[("robust", s, 5.0)] = r * sign
        errors[("plain", s, 5.0)] = 2.0 * sign
    t = seed_statistics(errors, users, rng=np.random.default_rng(0)).set_index("method")
    assert list(t.index) == ["robust", "plain", "robust-plain"]
    d = t.loc["robust-plain"]
    assert d.rmse_db == pytest.approx(-0.9, abs=1e-12)  # mean of -1.0, -0.9, -0.8
    half = stats.t.ppf(0.975, 2) * 0.1 / np.sqrt(3)  # 4.3027 x sd 0.1 / sqrt(3) = 0.2484
    assert half == pytest.approx(0.2484, abs=1e-4)
    assert (d.seed_low, d.seed_high) == (pytest.approx(-0.9 - half), pytest.approx(-0.9 + half))
    assert (d.users_low, d.users_high) == (pytest.approx(-0.9), pytest.approx(-0.9))
    assert t.loc["robust"].rmse_db == pytest.approx(1.1) and t.loc["plain"].seed_low == pytest.approx(2.0)
    assert (t.n_seeds == 3).all() and (t.n == 30).all() and (t.seeds == "0,1,2").all()


def test_seed_statistics_bootstrap_over_users():
    """One seed, two users with errors 0 and 2 dB: a resample holds both (RMSE sqrt 2), or one user
    twice (0 or 2, probability 1/4 each), so the 95 % percentile interval is [0, 2]; one seed has a
    zero-width seed interval."""
    from ckmtool.ckm.evaluation import seed_statistics

    errors = {("robust", 0, 5.0): np.array([0.0, 2.0])}
    t = seed_statistics(errors, np.array([7, 9]), rng=np.random.default_rng(1), n_boot=4000).iloc[0]
    assert t.rmse_db == pytest.approx(np.sqrt(2.0))
    assert (t.users_low, t.users_high) == (0.0, 2.0)
    assert t.seed_low == t.seed_high == t.rmse_db and t.n_seeds == 1
