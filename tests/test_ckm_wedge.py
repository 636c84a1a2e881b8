"""The field map's ``utd_loss_db`` prices a diffracted ray as the world model and Sionna RT do.

The map's ray search (:mod:`ckmtool.ckm._ray_search`) and the world's (:mod:`ckmtool.channel._edges`
for boxes, :mod:`ckmtool.channel._polygon_edges` for polygons) are two independent searches of the
same rays -- the clear single-edge rays round corners and roof edges -- and both price a ray with
:func:`ckmtool.wedge.wedge_power`, of the building's material. On a scene small enough that the
map's search radius holds every edge, the two sums must agree to rounding; the world's is
:func:`ckmtool.channel._kernel.single_edge_power` (exhaustive below 200 buildings).
"""

from __future__ import annotations

import numpy as np
import pytest
from polygon_support import turned_city

from ckmtool.channel import ChannelParams
from ckmtool.channel._kernel import single_edge_power
from ckmtool.ckm.city import CityGeometry, city_features, lower_higher
from ckmtool.ckm.field import FieldArchitecture
from ckmtool.ckm.rays import EDGE_LOSS_CAP_DB, RAY_FEATURES, RayGeometry, ray_features
from ckmtool.errors import UserError
from ckmtool.scene import Scene, SceneParams
from ckmtool.units import wavelength_m

F_HZ = 2e9
LAM = wavelength_m(F_HZ)
UTD = RAY_FEATURES.index("utd_loss_db")


def _blocked_links(scene, n, seed, gu_height=(1.5, 1.5)):
    rng = np.random.default_rng(seed)
    lx, ly, _ = scene.size_m
    uav = np.column_stack([rng.uniform(0, lx, n), rng.uniform(0, ly, n), rng.uniform(60, 400, n)])
    gu = scene.sample_ground_users(n, rng, height_m=gu_height)
    city = CityGeometry.from_scene(scene)
    blocked = city_features(city, uav, gu, wavelength_m=LAM)[:, 0] < 0.5
    return uav[blocked], gu[blocked], city


def _map_loss(scene, city, uav, gu, **kw):
    lo, hi = lower_higher(gu, uav)
    geometry = RayGeometry.from_scene(scene, city, **kw)
    out = ray_features(
        geometry, lo, hi, np.ones(len(lo), bool), wavelength_m=LAM, search_m=5000.0, min_power=0.0
    )
    return out[:, UTD]


def _world_loss(scene, uav, gu):
    power = single_edge_power(scene, uav, gu, frequency_hz=F_HZ, params=ChannelParams())
    return np.where(power > 0, -10.0 * np.log10(np.maximum(power, 1e-300)), np.inf)


@pytest.mark.parametrize("turned", [False, True])
def test_map_edge_rays_cost_what_the_world_charges(turned):
    scene = turned_city(20, seed=4) if turned else Scene.random(SceneParams(), np.random.default_rng(4))
    uav, gu, city = _blocked_links(scene, 3000, seed=5)
    mine, world = _map_loss(scene, city, uav, gu), _world_loss(scene, uav, gu)
    has = np.isfinite(world) & (world < EDGE_LOSS_CAP_DB)  # the map caps its loss there
    assert has.sum() >= 50
    # within 0.05 dB: the world stops tracing a link's rays once the bounds of those left are under
    # 1 % (0.04 dB) of its sum. A few links differ by more: the two searches test a ray's legs from
    # a point moved off its edge, the map by 5 cm (ckmtool.ckm.rays.OFFSET_M), the world by 1 cm,
    # so a leg that grazes a building by less than that is clear in one and blocked in the other
    # (one case, looked at: a corner ray clear from 5 and 10 cm, blocked from 2 cm, in both)
    agree = np.abs(mine[has] - world[has]) < 0.05
    assert agree.mean() >= 0.98, np.sort(np.abs(mine[has] - world[has]))[-10:]


def test_the_building_material_prices_the_wedge():
    # one tall box between a street-level user and a UAV: metal faces diffract more than concrete
    # (Luebbers' coefficients: a conductor's |Gamma| is 1 at every angle), and the map follows
    # the scene's material as the world does; a scene without one takes the map's default
    def scene(material):
        box = {"footprint_m": [[480, 480], [520, 480], [520, 520], [480, 520]], "height_m": 40.0}
        if material:
            box["material"] = material
        return Scene(buildings=[box], size_m=(1000.0, 1000.0, 750.0), seed=0)

    uav = np.array([[500.0, 700.0, 60.0], [560.0, 700.0, 45.0]])
    gu = np.array([[500.0, 470.0, 1.5], [470.0, 460.0, 1.5]])
    losses = {}
    for material in ("", "concrete", "metal"):
        sc = scene(material)
        city = CityGeometry.from_scene(sc)
        assert (city_features(city, uav, gu, wavelength_m=LAM)[:, 0] < 0.5).all()
        losses[material] = _map_loss(sc, city, uav, gu)
        np.testing.assert_allclose(losses[material], _world_loss(sc, uav, gu), atol=0.01)
    np.testing.assert_array_equal(losses[""], losses["concrete"])
    assert (np.abs(losses["metal"] - losses["concrete"]) > 0.05).all()
    # the map's default material names the walls a scene leaves unnamed
    sc = scene("")
    other = _map_loss(sc, CityGeometry.from_scene(sc), uav, gu, default_material="metal")
    np.testing.assert_array_equal(other, losses["metal"])


def test_maps_written_before_the_material_wedge_keep_their_features():
    legacy = FieldArchitecture.from_json({"rays": True})
    assert (legacy.ray_wedge, legacy.ray_search_m, legacy.ray_min_power) == ("pec", 200.0, 1e-6)
    now = FieldArchitecture()
    assert (now.ray_wedge, now.ray_wall_material) == ("wedge", "concrete")


@pytest.mark.parametrize(
    "field, value",
    [
        ("ray_wedge", "copper"),
        ("ray_wall_material", "cheese"),
        ("ray_search_m", -1.0),
        ("ray_search_m", float("nan")),
        ("ray_min_power", 2.0),
        ("ray_min_power", True),
    ],
)
def test_bad_ray_settings_are_refused(field, value):
    with pytest.raises(UserError, match=f"field.{field}"):
        FieldArchitecture(**{field: value})
