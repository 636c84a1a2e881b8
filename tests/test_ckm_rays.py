"""Tests of the field CKM's ray features (:mod:`ckmtool.ckm.rays`) and its error-scale input.

Hand geometry (every coordinate + 200 m, so that the scene holds it):

* **Roof edge.** One box ``x 0-20, y 0-20``, roof 30 m; user ``a = (10, -10, 1.5)``, UAV
  ``b = (10, 100, 300)``. The segment is below the roof at the south face (``z = 28.6 m`` at
  ``y = 0``): blocked. Its only clear single-edge ray goes over the south roof edge at ``P = (10, 0,
  30)`` (symmetry puts Keller's point at ``x = 10``): ``a -> P`` stays south of the box, ``P -> b``
  is 84 m high over the north face. The north roof edge's leg from ``a`` cuts the box; both side
  roof edges' legs from ``a`` enter it at ``y = 0`` below the roof; Keller's point on each vertical
  corner lies above the roof (38.2 and 85.6 m). No wall has both ends in front of it.
* **Wall.** A box ``x 40-60, y -5..5``, 700 m tall, blocks ``a = (0, 0, 1.5) -> b = (100, 0, 101.5)``
  (every corner ray has one leg through it; the roof rays are 60 dB down); the south wall ``y = 30``
  of a second box ``x 0-100, y 30-40``, 300 m tall, reflects: ``du = dg = 30``, image ``b' = (100,
  60)``, specular point ``(50, 30, 51.5)``, ``d_r = sqrt(100^2 + 60^2 + 100^2)``, ``sin psi = 60 /
  d_r``. The first box's own walls reflect only through itself; the second box's two south
  corners diffract (``a`` and ``b`` both in front of them: v about 26).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from polygon_support import block_city, sky_and_street, turned_city

from ckmtool.ckm._ray_search import segment_clear
from ckmtool.ckm.city import CityGeometry, city_features, knife_edge_j_db, segments_clear
from ckmtool.ckm.field import SIGMA_INPUT_SCALE_M, FieldArchitecture, FieldNet
from ckmtool.ckm.rays import NO_RAY, RAY_FEATURES, RayGeometry, ray_features
from ckmtool.scene import Scene
from ckmtool.units import wavelength_m

LAM = wavelength_m(2e9)
R = {name: i for i, name in enumerate(RAY_FEATURES)}
SHIFT = 200.0  # offset of the hand geometry


def _scene(boxes):
    boxes = [[x0 + SHIFT, y0 + SHIFT, x1 + SHIFT, y1 + SHIFT, top] for x0, y0, x1, y1, top in boxes]
    return Scene(buildings=boxes, size_m=(1000.0, 1000.0, 750.0), seed=0)


def _rays(scene, a, b):
    a = np.asarray(a, float).reshape(-1, 3) + [SHIFT, SHIFT, 0.0]
    b = np.asarray(b, float).reshape(-1, 3) + [SHIFT, SHIFT, 0.0]
    city = CityGeometry.from_scene(scene)
    blocked = city_features(city, a, b, wavelength_m=LAM)[:, 0] < 0.5
    return ray_features(RayGeometry.from_scene(scene, city), a, b, blocked, wavelength_m=LAM), blocked


def test_roof_edge_ray_by_hand():
    a, b, p = np.array([10.0, -10.0, 1.5]), np.array([10.0, 100.0, 300.0]), np.array([10.0, 0.0, 30.0])
    out, blocked = _rays(_scene([[0, 0, 20, 20, 30.0]]), a, b)
    assert blocked[0]
    d, s = np.linalg.norm(b - a), np.linalg.norm(p - a) + np.linalg.norm(b - p)
    v = 2.0 * math.sqrt((s - d) / LAM)
    loss = float(knife_edge_j_db(np.float32(v))) - 20.0 * math.log10(d / s)
    assert out[0, R["n_edge_rays"]] == 1
    assert out[0, R["edge_v"]] == pytest.approx(v, rel=1e-6)
    assert out[0, R["edge_loss_db"]] == pytest.approx(loss, abs=1e-4)
    # angles round the edge from the roof face (pointing into the roof) over the top: a below the
    # roof outside the south wall, b above the roof beyond it; a roof edge is a right-angled wedge
    assert out[0, R["edge_phi_low"]] == pytest.approx(
        (math.pi + math.atan2(28.5, 10.0)) / (1.5 * math.pi), abs=1e-3
    )
    assert out[0, R["edge_phi_high"]] == pytest.approx(
        (math.pi - math.atan2(270.0, -100.0)) / (1.5 * math.pi), abs=1e-3
    )
    assert out[0, R["edge_wedge_n"]] == pytest.approx(1.5)
    assert out[0, R["edge_vertical"]] == 0
    assert out[0, R["n_wall_rays"]] == 0 and out[0, R["wall_gain_db"]] == NO_RAY[R["wall_gain_db"]]


def test_wall_ray_by_hand():
    a, b = np.array([0.0, 0.0, 1.5]), np.array([100.0, 0.0, 101.5])
    out, blocked = _rays(_scene([[40, -5, 60, 5, 700.0], [0, 30, 100, 40, 300.0]]), a, b)
    assert blocked[0]
    d, d_r = np.linalg.norm(b - a), math.sqrt(100.0**2 + 60.0**2 + 100.0**2)
    # the reflecting box's two south corners diffract too, far out of the shadow (v ~ 26: each > 40 dB down)
    assert out[0, R["n_edge_rays"]] == 2 and out[0, R["edge_loss_db"]] > 40.0 - 10 * math.log10(2)
    assert out[0, R["n_wall_rays"]] == 1
    assert out[0, R["wall_gain_db"]] == pytest.approx(20.0 * math.log10(d / d_r), abs=1e-4)
    assert out[0, R["wall_sin_psi"]] == pytest.approx(60.0 / d_r, abs=1e-5)
    # without the reflecting box, nothing reaches b round the first one
    alone, _ = _rays(_scene([[40, -5, 60, 5, 700.0]]), a, b)
    np.testing.assert_array_equal(alone[0], NO_RAY)


def test_clear_links_get_no_ray_and_rows_are_independent():
    scene = Scene.random(rng=np.random.default_rng(4))
    rng = np.random.default_rng(0)
    n = 400
    a = np.column_stack([rng.uniform(0, 1000, n), rng.uniform(0, 1000, n), rng.uniform(0, 30, n)])
    b = np.column_stack([rng.uniform(0, 1000, n), rng.uniform(0, 1000, n), rng.uniform(250, 750, n)])
    city = CityGeometry.from_scene(scene)
    blocked = city_features(city, a, b, wavelength_m=LAM)[:, 0] < 0.5
    geometry = RayGeometry.from_scene(scene, city)
    out = ray_features(geometry, a, b, blocked, wavelength_m=LAM)
    assert blocked.any() and (~blocked).any()
    np.testing.assert_array_equal(out[~blocked], np.tile(NO_RAY, ((~blocked).sum(), 1)))
    assert (out[blocked, R["n_edge_rays"]] > 0).mean() > 0.5  # most blocked links find a way round
    half = ray_features(geometry, a[::2], b[::2], blocked[::2], wavelength_m=LAM)
    np.testing.assert_array_equal(half, out[::2])


def test_segments_clear_is_the_los_feature():
    scene = Scene.random(rng=np.random.default_rng(5))
    city = CityGeometry.from_scene(scene)
    rng = np.random.default_rng(1)
    n = 20_000
    p = np.column_stack([rng.uniform(0, 1000, n), rng.uniform(0, 1000, n), rng.uniform(0, 250, n)])
    q = np.column_stack([rng.uniform(0, 1000, n), rng.uniform(0, 1000, n), rng.uniform(0, 750, n)])
    los = city_features(city, p, q, wavelength_m=LAM)[:, 0] > 0.5
    assert 0.05 < (~los).mean() < 0.95
    np.testing.assert_array_equal(segments_clear(city, p, q), los)
    np.testing.assert_array_equal(segments_clear(city, q, p), los)  # either end may be the lower


@pytest.mark.parametrize("turned", [False, True], ids=["boxes", "turned-polygons"])
def test_compiled_leg_test_is_segments_clear(turned):
    scene = turned_city(120, seed=2) if turned else Scene.random(rng=np.random.default_rng(5))
    city = CityGeometry.from_scene(scene)
    g = RayGeometry.from_scene(scene, city)
    rng = np.random.default_rng(4)
    n = 4000
    p = np.column_stack([rng.uniform(0, 1000, n), rng.uniform(0, 1000, n), rng.uniform(0, 60, n)])
    q = np.column_stack([rng.uniform(0, 1000, n), rng.uniform(0, 1000, n), rng.uniform(0, 300, n)])
    q[:50, :2] = p[:50, :2]  # vertical segments: the point-in-footprint rule
    expected = segments_clear(city, p, q)
    assert 0.05 < (~expected).mean() < 0.95 and (~expected[:50]).any()
    nb = len(g.building_top)
    stamp, found = np.full(nb, -1, np.int64), np.empty(nb, np.int64)
    cross = np.empty(int(np.diff(g.first).max()) + 1)
    got = [
        segment_clear(
            *p[i], *q[i], g.vertex, g.first, g.bbox, g.building_top, *g.index, stamp, i, found, cross
        )
        for i in range(n)
    ]
    np.testing.assert_array_equal(np.array(got), expected)


@pytest.mark.parametrize("city_kind", ["blocks", "turned"])
def test_the_horizon_leaves_out_only_blocked_rays(city_kind):
    """The search with the lower ends' horizons (a city of >= PRUNE_MIN_BUILDINGS buildings) finds
    the rays of the exhaustive search bit for bit: street-level and raised users, repeated lower
    ends (a mission's users), the map's search settings and the legacy ones, the horizons swept in
    the call or kept from an earlier one."""
    from ckmtool.horizon import PRUNE_MIN_BUILDINGS

    scene = block_city(seed=3) if city_kind == "blocks" else turned_city(260, seed=4)
    assert len(scene.footprints) >= PRUNE_MIN_BUILDINGS
    city = CityGeometry.from_scene(scene)
    g = RayGeometry.from_scene(scene, city)
    rng = np.random.default_rng(2)
    n = 600
    uav, street = sky_and_street(scene, n, rng, n_users=n // 2)
    users = np.concatenate([street, scene.sample_ground_users(n // 2, rng)])
    uav, users = np.concatenate([uav, uav[:60] + 5.0]), np.concatenate([users, users[:60]])
    blocked = city_features(city, users, uav, wavelength_m=LAM)[:, 0] < 0.5
    assert blocked.sum() > 60
    for search_m, min_power in ((1000.0, 1e-9), (200.0, 1e-6)):
        kw = {"wavelength_m": LAM, "search_m": search_m, "min_power": min_power}
        pruned = ray_features(g, users, uav, blocked, **kw)
        exhaustive = ray_features(g, users, uav, blocked, exhaustive=True, **kw)
        np.testing.assert_array_equal(pruned, exhaustive)
        assert (pruned[blocked, R["n_edge_rays"]] > 0).mean() > 0.5
        # the horizons kept from the call before, and a cache too small for one call (it starts afresh)
        np.testing.assert_array_equal(ray_features(g, users, uav, blocked, **kw), exhaustive)
        small = RayGeometry.from_scene(scene, city)
        small.horizons.capacity = 16
        np.testing.assert_array_equal(ray_features(small, users, uav, blocked, **kw), exhaustive)


def test_error_input_values():
    arch = FieldArchitecture()
    assert arch.error_value("plain", 5.0, "paper") == 0.0
    assert arch.error_value("robust", 0.0, "paper") == 0.0
    # paper convention: sigma = CEP / 0.6745 per axis; circular: CEP / 1.1774
    assert arch.error_value("robust", 5.0, "paper") == pytest.approx(
        5.0 / 0.6745 / SIGMA_INPUT_SCALE_M, rel=1e-4
    )
    assert arch.error_value("robust", 5.0, "circular") == pytest.approx(
        5.0 / 1.1774 / SIGMA_INPUT_SCALE_M, rel=1e-4
    )
    assert (
        FieldArchitecture(error_input="flag", kriged_field=False, exact_average=False).error_value(
            "robust", 5.0, "paper"
        )
        == 1.0
    )


def test_a_ckm_json_without_the_new_fields_is_the_earlier_map():
    old = FieldArchitecture.from_json(
        {"grid_cells_m": [100.0], "grid_features": 2, "hidden": [8], "jitter_m": 3.0}
    )
    assert old.rays is False and old.error_input == "flag"
    assert len(old.link_features) == len(FieldArchitecture().link_features) - len(RAY_FEATURES)


def test_field_average_over_the_error_by_hand():
    """A grid that is linear in x and a quadratic one: the Gauss-Hermite average is the mean of the
    field over N(xy, sigma^2 I) -- the value at xy, and that plus sigma^2 for x^2 (3 nodes per axis
    are exact to degree 5); rows with sigma 0 read the grid at xy."""
    arch = FieldArchitecture(grid_cells_m=(10.0,), grid_features=2, hidden=(4,))
    net = FieldNet(arch, (1000.0, 1000.0, 750.0))
    x = torch.arange(net.grids[0].shape[-1], dtype=torch.float32) * 10.0
    with torch.no_grad():
        net.grids[0][0, 0] = x[None, :] / 100.0  # f0 = x / 100
        net.grids[0][0, 1] = (
            x[None, :] - 500.0
        ) ** 2 / 1e4  # f1 = (x - 500)^2 / 1e4 (bilinear: exact at nodes)
    xy = torch.tensor([[500.0, 400.0], [500.0, 400.0], [300.0, 600.0]])
    sigma = torch.tensor([0.0, 20.0, 30.0])
    out = net._average_values(xy, sigma).detach().numpy()
    assert out[0] == pytest.approx([5.0, 0.0], abs=1e-5)
    assert out[1, 0] == pytest.approx(5.0, abs=1e-4)
    # the grid is piecewise linear between nodes 10 m apart: its x^2 average differs from the
    # smooth one by at most (10 m)^2 / 4 / 1e4
    assert out[1, 1] == pytest.approx(20.0**2 / 1e4, abs=25.0 / 1e4 + 1e-5)
    assert out[2, 0] == pytest.approx(3.0, abs=1e-4)
    assert out[2, 1] == pytest.approx(((300.0 - 500.0) ** 2 + 30.0**2) / 1e4, abs=25.0 / 1e4 + 1e-4)


@pytest.mark.parametrize("h", [1.0, 3.0, 10.0, 30.0])
def test_utd_of_a_half_plane_is_the_knife_edge_in_its_shadow(h):
    """A perfectly conducting half-plane (n = 2), source 100 m before it at the edge's height, the
    observer 100 m behind it and ``h`` below: in the paraxial shadow the UTD and ITU-R P.526's
    ``J(v)`` (``v = (h / 2) sqrt(2 d / (lambda d1 d2))``, the straight line passes ``h / 2`` under
    the edge) agree to 0.2 dB (measured: 0.02-0.08 dB)."""
    from ckmtool.ckm.rays import utd_wedge_power

    s1, s2 = 100.0, math.hypot(100.0, h)
    # angles from the screen's face below the edge, counter-clockwise: the source at 3 pi / 2 (level),
    # the observer below the edge's level behind it
    power = utd_wedge_power(
        np.array([1.5 * math.pi]),
        np.array([0.5 * math.pi - math.atan2(h, 100.0)]),
        np.array([2.0]),
        s1,
        s2,
        1.0,
        LAM,
    )
    d = math.hypot(200.0, h)
    loss = -10.0 * math.log10(float(power[0]) * (d / (s1 + s2)) ** 2)
    v = (h / 2.0) * math.sqrt(2.0 * (s1 + s2) / (LAM * s1 * s2))
    assert loss == pytest.approx(float(knife_edge_j_db(np.float32(v))), abs=0.2)


def test_kriging_weights_with_a_nugget_by_hand():
    from ckmtool.ckm.kriging import simple_kriging_weights

    # one neighbour 30 m away, range 50 m, nugget 0.25 (over the sill): w = exp(-30 / 50) / 1.25
    w = simple_kriging_weights(np.array([[[30.0, 0.0]]]), np.array([[0.0, 0.0]]), 50.0, nugget=0.25)
    assert w[0, 0] == pytest.approx(math.exp(-0.6) / 1.25, rel=1e-12)
    # no nugget at the neighbour itself: exact interpolation
    w = simple_kriging_weights(np.array([[[30.0, 0.0], [0.0, 40.0]]]), np.array([[30.0, 0.0]]), 50.0)
    np.testing.assert_allclose(w[0], [1.0, 0.0], atol=1e-12)


def test_gp_baseline_recovers_a_field_and_averages_it_over_the_error():
    """Open ground, gain = -FSPL + 3 sin(x / 100 m): users on a 10-m grid, two links each. At exact
    positions the GP recovers the field (RMSE well under its 2.1 dB spread); at CEP c its field is
    the Gaussian average, ``3 sin(x / L) exp(-sigma^2 / (2 L^2))`` (sigma of the paper convention)."""
    from ckmtool.baselines import make_baseline
    from ckmtool.positioning import error_sigma_m
    from ckmtool.predictor import QueryContext
    from ckmtool.units import free_space_path_loss_db

    scene = Scene(buildings=[], size_m=(1000.0, 1000.0, 750.0), seed=0)
    gx, gy = np.meshgrid(np.arange(205.0, 800.0, 10.0), np.arange(205.0, 800.0, 10.0))
    gu = np.repeat(np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, 1.5)]), 2, axis=0)
    rng = np.random.default_rng(0)
    uav = np.column_stack(
        [rng.uniform(0, 1000, len(gu)), rng.uniform(0, 1000, len(gu)), rng.uniform(250, 750, len(gu))]
    )
    field = lambda x: 3.0 * np.sin(x / 100.0)  # noqa: E731
    fspl = free_space_path_loss_db(np.linalg.norm(uav - gu, axis=1), 2e9)
    model = make_baseline("gp", scene=scene).fit(uav, gu, -fspl + field(gu[:, 0]))
    q = np.column_stack([rng.uniform(300, 700, 2000), rng.uniform(300, 700, 2000), np.full(2000, 1.5)])
    qu = np.column_stack(
        [rng.uniform(0, 1000, 2000), rng.uniform(0, 1000, 2000), rng.uniform(250, 750, 2000)]
    )
    base = -free_space_path_loss_db(np.linalg.norm(qu - q, axis=1), 2e9)
    exact = model.predict_gain_db(qu, q) - base
    assert np.sqrt(np.mean((exact - field(q[:, 0])) ** 2)) < 0.3
    sigma = error_sigma_m(20.0, "paper")
    smooth = model.predict_gain_db(qu, q, ctx=QueryContext(cep_m=20.0)) - base
    expected = field(q[:, 0]) * math.exp(-(sigma**2) / (2 * 100.0**2))
    assert np.sqrt(np.mean((smooth - expected) ** 2)) < 0.3
    assert np.sqrt(np.mean((smooth - field(q[:, 0])) ** 2)) > 0.05  # it did smooth


def test_ray_features_refuse_mismatched_rows_and_a_bad_wavelength():
    from ckmtool.errors import UserError

    geometry = RayGeometry.from_scene(_scene([[0, 0, 20, 20, 30.0]]))
    with pytest.raises(UserError, match="as many"):
        ray_features(geometry, np.zeros((3, 3)), np.ones((2, 3)), np.ones(3, bool), wavelength_m=LAM)
    with pytest.raises(UserError, match="wavelength_m"):
        ray_features(geometry, np.zeros((2, 3)), np.ones((2, 3)), np.ones(2, bool), wavelength_m=0.0)
