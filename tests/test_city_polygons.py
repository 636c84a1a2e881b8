"""City features of the field map on footprint polygons (ckmtool.ckm.city): hand-computed
geometry on a rotated wall and a concave L, and agreement with the box formulas on boxes."""

import math

import numpy as np
import pytest
from polygon_support import boxes_as_polygons, random_pairs

from ckmtool.ckm.city import FEATURES, CityGeometry, city_features
from ckmtool.scene import Scene, SceneParams

LAM = 0.15
COL = {name: i for i, name in enumerate(FEATURES)}


def _features(buildings, uav, gu, size=(1000, 1000, 750)):
    scene = Scene(buildings=buildings, size_m=size)
    return city_features(
        CityGeometry.from_scene(scene), np.atleast_2d(uav), np.atleast_2d(gu), wavelength_m=LAM
    )


def test_rotated_wall_by_hand():
    """A 2 m thick wall of 40 m turned by 30 degrees across a level path at 20 m, 200 m long: one
    building crossed over 2 m, its roof 20 m above the path at t = 99 / 200 (the near face),
    v = h sqrt(2 / (lambda d t (1 - t)))."""
    th = math.radians(30.0)
    c, s = math.cos(th), math.sin(th)
    rot = lambda p: [500 + c * p[0] - s * p[1], 500 + s * p[0] + c * p[1]]  # noqa: E731
    wall = [rot(p) for p in ([-1, -150], [1, -150], [1, 150], [-1, 150])]
    f = _features([{"footprint_m": wall, "height_m": 40.0}], [*rot([-100, 0]), 20.0], [*rot([100, 0]), 20.0])[
        0
    ]
    assert f[COL["los"]] == 0 and f[COL["n_crossed"]] == 1
    assert f[COL["inside_m"]] == pytest.approx(2.0, abs=1e-3)
    t = 99.0 / 200.0
    v = 20.0 * math.sqrt(2.0 / (LAM * 200.0 * t * (1 - t)))
    assert f[COL["roof_clearance_m"]] == pytest.approx(20.0, abs=1e-3)
    assert f[COL["v_roof"]] == pytest.approx(v, rel=1e-4)
    # the sides: the corners 150 m off the path at t = 99/200 and 101/200, v = 150 / 20 * v_roof
    assert f[COL["v_side_near"]] == pytest.approx(min(150.0 / 20.0 * v, 30.0), rel=1e-4)


def test_concave_l_notch_and_arm():
    ell = [[100, 100], [140, 100], [140, 120], [120, 120], [120, 140], [100, 140]]
    b = [{"footprint_m": ell, "height_m": 30.0}]
    notch = _features(b, [125.0, 200.0, 10.0], [125.0, 125.0, 10.0], size=(300, 300, 100))[0]
    arm = _features(b, [110.0, 200.0, 10.0], [110.0, 60.0, 10.0], size=(300, 300, 100))[0]
    assert notch[COL["los"]] == 1 and notch[COL["inside_m"]] == 0
    assert arm[COL["los"]] == 0 and arm[COL["inside_m"]] == pytest.approx(40.0, abs=1e-3)
    # through both arms of a U-like path: x = 130 crosses only the lower arm (y in [100, 120])
    low = _features(b, [130.0, 200.0, 10.0], [130.0, 60.0, 10.0], size=(300, 300, 100))[0]
    assert low[COL["inside_m"]] == pytest.approx(20.0, abs=1e-3) and low[COL["n_crossed"]] == 1


def test_boxes_as_polygons_give_the_box_features():
    """Within float32 rounding (1e-3 in every column) on 20 000 random pairs of a random city."""
    scene = Scene.random(SceneParams(), np.random.default_rng(4))
    polys = boxes_as_polygons(scene, "brick")
    rng = np.random.default_rng(9)
    uav, gu = random_pairs(rng, 20000)
    a = city_features(CityGeometry.from_scene(scene), uav, gu, wavelength_m=LAM)
    b = city_features(CityGeometry.from_scene(polys), uav, gu, wavelength_m=LAM)
    np.testing.assert_array_equal(a[:, COL["los"]], b[:, COL["los"]])
    np.testing.assert_array_equal(a[:, COL["n_crossed"]], b[:, COL["n_crossed"]])
    assert np.abs(a - b).max() < 1e-3
    assert (a[:, COL["los"]] == 0).sum() > 2000
