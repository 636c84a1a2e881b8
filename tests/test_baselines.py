"""Tests of ckmtool.baselines: LoS-probability model, KNN / ANN radio maps and the shared interface."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from sklearn.exceptions import NotFittedError

from ckmtool.baselines import (
    BASELINE_NAMES,
    LOS_PRESETS,
    AnnGainModel,
    KnnGainModel,
    LosProbabilityModel,
    geometry,
    los_probability_from_elevation,
    make_baseline,
)
from ckmtool.predictor import GainPredictor
from ckmtool.units import free_space_path_loss_db

C = 299_792_458.0


def _links(n, seed=0, uav_z=(50.0, 300.0)):
    """Random UAVs over a 1 km x 1 km city and ground users on the street (z = 0)."""
    rng = np.random.default_rng(seed)
    uav = np.column_stack([rng.uniform(0, 1000, n), rng.uniform(0, 1000, n), rng.uniform(*uav_z, n)])
    gu = np.column_stack([rng.uniform(0, 1000, n), rng.uniform(0, 1000, n), np.zeros(n)])
    return uav, gu


def _fspl_gain(uav, gu, f=2e9):
    return -free_space_path_loss_db(np.linalg.norm(uav - gu, axis=1), f)


def _at_elevation(theta_deg, r=100.0):
    """One UAV-GU link with elevation angle theta (degrees) and horizontal distance r (m)."""
    h = r * math.tan(math.radians(theta_deg))
    return np.array([r, 0.0, h]), np.array([0.0, 0.0, 0.0])


# ----------------------------------------------------------------------------------- LoS model
def test_los_probability_hand_value_urban_45deg():
    m = LosProbabilityModel.preset("urban")
    uav, gu = np.array([0.0, 0.0, 100.0]), np.array([[100.0, 0.0, 0.0]])  # h = r -> 45 deg
    expected = 1.0 / (1.0 + 9.61 * math.exp(-0.16 * (45.0 - 9.61)))
    assert m.los_probability(uav, gu)[0] == pytest.approx(expected, abs=1e-9)
    assert los_probability_from_elevation(45.0, 9.61, 0.16) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("preset", list(LOS_PRESETS))
def test_los_probability_high_at_zenith_and_monotonic(preset):
    m = LosProbabilityModel.preset(preset)
    theta = np.linspace(0.0, 90.0, 181)
    p = los_probability_from_elevation(theta, m.a, m.b)
    assert np.all(np.diff(p) > 0)
    assert np.all((p > 0) & (p < 1))
    assert p[-1] > 0.84  # high-rise is the lowest: 1 / (1 + 27.23 exp(-0.08 * 62.77)) = 0.848
    overhead = m.los_probability(np.array([5.0, 5.0, 120.0]), np.array([[5.0, 5.0, 0.0]]))  # theta = 90
    assert overhead[0] == pytest.approx(p[-1], abs=1e-12)
    uav, gu = _at_elevation(30.0)
    assert m.los_probability(uav, gu)[0] == pytest.approx(p[60], abs=1e-9)


def test_los_probability_no_overflow_for_extreme_parameters():
    p = los_probability_from_elevation(np.array([0.0, 90.0]), a=50.0, b=100.0)
    assert np.all(np.isfinite(p)) and p[0] < 1e-100 and p[1] == pytest.approx(1.0)


def test_mean_path_loss_hand_value():
    m = LosProbabilityModel.preset("urban", frequency_hz=2e9)
    uav, gu = np.array([0.0, 0.0, 100.0]), np.array([[100.0, 0.0, 0.0]])
    d = 100.0 * math.sqrt(2.0)
    fspl = 20.0 * math.log10(4.0 * math.pi * d * 2e9 / C)
    p = 1.0 / (1.0 + 9.61 * math.exp(-0.16 * (45.0 - 9.61)))
    pl = fspl + 1.0 * p + 20.0 * (1.0 - p)
    assert m.path_loss_db(uav, gu)[0] == pytest.approx(pl, abs=1e-9)
    assert m.predict_gain_db(uav, gu)[0] == pytest.approx(-pl, abs=1e-9)


def test_elevation_uses_height_difference_and_abs():
    d, r, theta = geometry(
        np.array([[0.0, 0.0, 110.0], [0.0, 0.0, 10.0]]), np.array([[100.0, 0.0, 10.0]] * 2)
    )
    assert theta[0] == pytest.approx(45.0)
    assert theta[1] == pytest.approx(0.0) and r[1] == pytest.approx(100.0)
    # A user above the UAV: same geometry as mirrored below, finite result.
    m = LosProbabilityModel.preset("urban")
    above = m.predict_gain_db(np.array([0.0, 0.0, 10.0]), np.array([[100.0, 0.0, 110.0]]))
    below = m.predict_gain_db(np.array([0.0, 0.0, 110.0]), np.array([[100.0, 0.0, 10.0]]))
    assert above == pytest.approx(below)
    # Co-located ends: distance clamped to min_distance_m, still finite.
    assert np.isfinite(m.predict_gain_db(np.zeros(3), np.zeros((1, 3))))[0]


def test_los_fit_recovers_parameters_noise_free():
    truth = LosProbabilityModel(7.0, 0.25, 0.5, 15.0)  # not one of the starting presets
    uav, gu = _links(2000, seed=1, uav_z=(30.0, 500.0))
    fitted = make_baseline("los-fit").fit(uav, gu, truth.predict_gain_db(uav, gu))
    np.testing.assert_allclose(fitted.params, truth.params, rtol=1e-4, atol=1e-4)
    assert fitted.fit_cost_ < 1e-10


def test_los_fit_with_noise():
    truth = LosProbabilityModel.preset("dense-urban")
    uav, gu = _links(3000, seed=2, uav_z=(30.0, 500.0))
    y = truth.predict_gain_db(uav, gu) + np.random.default_rng(3).normal(0.0, 2.0, len(uav))
    fitted = make_baseline("los-fit").fit(uav, gu, y)
    a, b, eta_los, eta_nlos = fitted.params
    # Tolerances: ~5 standard errors at sigma = 2 dB, n = 3000.
    assert a == pytest.approx(12.08, abs=2.0)
    assert b == pytest.approx(0.11, abs=0.02)
    assert eta_los == pytest.approx(1.6, abs=1.0)
    assert eta_nlos == pytest.approx(23.0, abs=1.0)
    # The fitted mean path loss is within 0.3 dB (RMSE) of the true one on fresh links.
    ut, gt = _links(1000, seed=4, uav_z=(30.0, 500.0))
    err = fitted.predict_gain_db(ut, gt) - truth.predict_gain_db(ut, gt)
    assert np.sqrt(np.mean(err**2)) < 0.3


def test_los_fit_respects_bounds():
    uav, gu = _links(500, seed=5)
    y = _fspl_gain(uav, gu) + 5.0  # "better than free space": excess losses would want to be negative
    fitted = make_baseline("los-fit").fit(uav, gu, y)
    assert fitted.a > 0 and fitted.b > 0 and fitted.eta_los_db >= 0 and fitted.eta_nlos_db >= 0


def test_preset_fit_keeps_parameters():
    uav, gu = _links(200, seed=6)
    m = make_baseline("los-suburban")
    assert m.fit(uav, gu, _fspl_gain(uav, gu) - 40.0) is m
    assert m.params == LOS_PRESETS["suburban"]
    lp = make_baseline("los-preset", preset="high-rise")
    assert lp.name == "los-preset" and lp.params == LOS_PRESETS["high-rise"] and not lp.trainable


def test_los_to_dict_round_trip():
    m = LosProbabilityModel(7.0, 0.25, 0.5, 15.0, frequency_hz=3.5e9, name="los-fit")
    data = json.loads(json.dumps(m.to_dict()))
    back = LosProbabilityModel.from_dict(data)
    assert back.params == m.params and back.frequency_hz == 3.5e9 and back.name == "los-fit"
    uav, gu = _links(50, seed=7)
    np.testing.assert_array_equal(back.predict_gain_db(uav, gu), m.predict_gain_db(uav, gu))
    with pytest.raises(ValueError, match="kind"):
        LosProbabilityModel.from_dict({**data, "kind": "knn"})


@pytest.mark.parametrize("bad", [(0.0, 0.16, 1.0, 20.0), (9.61, -1.0, 1.0, 20.0), (9.61, 0.16, -1.0, 20.0)])
def test_los_invalid_parameters(bad):
    with pytest.raises(ValueError):
        LosProbabilityModel(*bad)


def test_unknown_preset():
    with pytest.raises(ValueError, match=r"unknown LoS preset 'rural'; choose one of suburban, urban"):
        LosProbabilityModel.preset("rural")


# ------------------------------------------------------------------------------- KNN and ANN
@pytest.fixture(scope="module")
def fspl_map():
    uav, gu = _links(2000, seed=10)
    ut, gt = _links(500, seed=11)
    return uav, gu, _fspl_gain(uav, gu), ut, gt, _fspl_gain(ut, gt)


@pytest.mark.parametrize(("name", "bound_db"), [("knn", 1.5), ("ann", 0.5)])
def test_learned_maps_fit_smooth_fspl_map(fspl_map, name, bound_db):
    uav, gu, y, ut, gt, yt = fspl_map
    m = make_baseline(name).fit(uav, gu, y)
    rmse = float(np.sqrt(np.mean((m.predict_gain_db(ut, gt) - yt) ** 2)))
    # Gains span about -80 ... -100 dB; a constant predictor would be ~4 dB off.
    assert rmse < bound_db, f"{name} RMSE {rmse:.3f} dB"


@pytest.mark.parametrize("name", ["knn", "ann"])
def test_learned_maps_deterministic(fspl_map, name):
    uav, gu, y, ut, gt, _ = fspl_map
    p1 = make_baseline(name).fit(uav[:500], gu[:500], y[:500]).predict_gain_db(ut, gt)
    p2 = make_baseline(name).fit(uav[:500], gu[:500], y[:500]).predict_gain_db(ut, gt)
    np.testing.assert_array_equal(p1, p2)


@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
def test_ann_random_state_matters(fspl_map):
    uav, gu, y, ut, gt, _ = fspl_map
    p0 = AnnGainModel(random_state=0, max_iter=20).fit(uav[:300], gu[:300], y[:300]).predict_gain_db(ut, gt)
    p1 = AnnGainModel(random_state=1, max_iter=20).fit(uav[:300], gu[:300], y[:300]).predict_gain_db(ut, gt)
    assert not np.array_equal(p0, p1)


def test_knn_uses_scene_size_for_features():
    uav, gu = _links(100, seed=12)
    y = _fspl_gain(uav, gu)
    m = KnnGainModel(n_neighbors=1, size_m=(2000.0, 2000.0, 1500.0)).fit(uav, gu, y)
    np.testing.assert_allclose(m.predict_gain_db(uav, gu), y)  # 1-NN reproduces training data
    with pytest.raises(ValueError, match="n_neighbors"):
        KnnGainModel(n_neighbors=200).fit(uav, gu, y)
    with pytest.raises(ValueError, match="size_m"):
        KnnGainModel(size_m=(1000.0, 0.0, 750.0))


@pytest.mark.parametrize("cls", [KnnGainModel, AnnGainModel])
def test_predict_before_fit(cls):
    with pytest.raises(NotFittedError, match="not fitted"):
        cls().predict_gain_db(np.zeros(3), np.ones((2, 3)))


# --------------------------------------------------------------------------- shared interface
@pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
@pytest.mark.parametrize("name", BASELINE_NAMES)
def test_shared_interface(name):
    uav, gu = _links(300, seed=20)
    y = LosProbabilityModel.preset("urban").predict_gain_db(uav, gu)
    kw = {"max_iter": 30} if name == "ann" else {}
    m = make_baseline(name, **kw)
    assert isinstance(m, GainPredictor)
    assert m.name == name
    assert m.fit(uav, gu, y) is m
    pred = m.predict_gain_db(uav[:7], gu[:7])
    assert pred.shape == (7,) and pred.dtype == float and np.all(np.isfinite(pred))
    # A single [3] UAV position broadcasts against [n, 3] users, and equals the tiled call.
    one = m.predict_gain_db(uav[0], gu[:5])
    assert one.shape == (5,)
    np.testing.assert_allclose(one, m.predict_gain_db(np.tile(uav[0], (5, 1)), gu[:5]), rtol=0, atol=1e-9)
    # Lists work too.
    assert m.predict_gain_db(uav[0].tolist(), gu[:2].tolist()).shape == (2,)


def test_unknown_method():
    with pytest.raises(ValueError, match=r"unknown method 'x'; choose one of knn, ann, gp, los-fit"):
        make_baseline("x")
    with pytest.raises(ValueError, match="unknown method 'los-rural'"):
        make_baseline("los-rural")


@pytest.mark.parametrize("name", ["knn", "ann", "los-fit", "los-urban"])
def test_nan_inputs_rejected(name):
    uav, gu = _links(50, seed=21)
    y = _fspl_gain(uav, gu)
    m = make_baseline(name)
    bad_gu = gu.copy()
    bad_gu[3, 1] = np.nan
    with pytest.raises(ValueError, match=r"gu_m contains NaN or infinite values \(first at row 3\)"):
        m.fit(uav, bad_gu, y)
    bad_y = y.copy()
    bad_y[5] = np.nan
    with pytest.raises(ValueError, match=r"gain_db contains NaN or infinite values \(first at index 5\)"):
        m.fit(uav, gu, bad_y)
    m.fit(uav, gu, y)
    with pytest.raises(ValueError, match="uav_m contains NaN"):
        m.predict_gain_db(np.array([np.nan, 0.0, 100.0]), gu)


def test_shape_errors():
    m = make_baseline("los-urban")
    with pytest.raises(ValueError, match=r"uav_m must have shape \[3\] or \[n, 3\]"):
        m.predict_gain_db(np.zeros(2), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="do not broadcast"):
        m.predict_gain_db(np.zeros((3, 3)), np.zeros((4, 3)))
    uav, gu = _links(10)
    with pytest.raises(ValueError, match=r"gain_db must have shape \[10\]"):
        m.fit(uav, gu, np.zeros(9))
