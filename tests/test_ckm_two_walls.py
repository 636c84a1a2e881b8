"""The field map's second-order wall reflections (``field.ray_two_walls``,
:func:`ckmtool.ckm._ray_search.two_wall_search`).

Hand geometry (a street canyon, every coordinate + 200 m): two buildings ``x 0-200``, ``y 0-10`` and
``y 30-40``, 300 m tall; user ``a = (50, 20, 1.5)`` between them, UAV ``b = (150, 20, 101.5)``.
Only the canyon's two walls face ``a``, so the two-wall rays are north wall then south wall and the
reverse (with the south building 50 m tall only the first: the second's ``s_1`` would be 76.5 m up
its wall). For wall 1 at ``y = 10`` and wall 2 at ``y = 30``: ``a' = (50, 40)``, ``a'' = (50, -20)``;
the line ``b -> a''`` meets ``y = 10`` a quarter of the way, at ``s_1 = (125, 10, 76.5)``; the line
``s_1 -> a'`` meets ``y = 30`` two thirds of the way, at ``s_2 = (75, 30, 26.5)``; both on their
walls and below the roofs. ``d_r = |b - a''| = sqrt(100^2 + 40^2 + 100^2) = sqrt(21600)``, and both
grazing sines are ``40 / d_r``. The reverse order is the mirror image: the same ``d_r`` and sines.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from polygon_support import block_city, sky_and_street

from ckmtool.ckm._ray_search import two_wall_search
from ckmtool.ckm.city import CityGeometry, city_features, lower_higher
from ckmtool.ckm.field import FieldArchitecture
from ckmtool.ckm.rays import (
    _NO_HORIZON,
    NO_TWO_WALL_RAY,
    RAY_FEATURES,
    TWO_WALL_FEATURES,
    RayGeometry,
    ray_features,
)
from ckmtool.errors import UserError
from ckmtool.scene import Scene
from ckmtool.units import wavelength_m

LAM = wavelength_m(2e9)
SHIFT = 200.0


def _search(g: RayGeometry, lo, hi):
    return two_wall_search(
        lo, hi, 1000.0, 0.05, g.vertex, g.top, g.along, g.length, g.normal, g.first, g.bbox, g.building_top,
        *g.index, False, *_NO_HORIZON, np.zeros(len(lo), np.int64),
    )  # fmt: skip


def _canyon(south_top: float) -> RayGeometry:
    boxes = [[0, 0, 200, 10, 300.0], [0, 30, 200, 40, south_top]]
    scene = Scene(
        buildings=[[x0 + SHIFT, y0 + SHIFT, x1 + SHIFT, y1 + SHIFT, h] for x0, y0, x1, y1, h in boxes],
        size_m=(1000.0, 1000.0, 750.0),
        seed=0,
    )
    return RayGeometry.from_scene(scene, CityGeometry.from_scene(scene))


def test_street_canyon_two_wall_rays_by_hand():
    a = np.array([[50.0 + SHIFT, 20.0 + SHIFT, 1.5]])
    b = np.array([[150.0 + SHIFT, 20.0 + SHIFT, 101.5]])
    d_r, d2 = math.sqrt(21600.0), 20000.0  # |b - a''| and |b - a|^2
    col = {name: len(RAY_FEATURES) + i for i, name in enumerate(TWO_WALL_FEATURES)}
    # both walls 300 m tall: both orders
    g = _canyon(300.0)
    rows, ray = _search(g, a, b)
    assert rows.tolist() == [0, 0]
    np.testing.assert_allclose(ray[:, 0], [d_r, d_r], rtol=1e-12)
    np.testing.assert_allclose(ray[:, 1:], np.full((2, 2), 40.0 / d_r), rtol=1e-12)
    out = ray_features(g, a, b, np.array([True]), wavelength_m=LAM, two_walls=True)
    assert out.shape == (1, len(RAY_FEATURES) + len(TWO_WALL_FEATURES))
    # 10 log10 of 2 d^2 / d_r^2 = +2.7 dB, clipped to 0 as wall_gain_db is
    assert out[0, col["n_wall2_rays"]] == 2 and out[0, col["wall2_gain_db"]] == 0.0
    # the south building 50 m tall: s_1 on its wall would be at 76.5 m, so only the north-then-south ray
    g = _canyon(50.0)
    rows, ray = _search(g, a, b)
    assert rows.tolist() == [0]
    np.testing.assert_allclose(ray[0], [d_r, 40.0 / d_r, 40.0 / d_r], rtol=1e-12)
    out = ray_features(g, a, b, np.array([True]), wavelength_m=LAM, two_walls=True)
    assert out[0, col["wall2_gain_db"]] == pytest.approx(10 * math.log10(d2 / d_r**2), abs=1e-4)  # -0.33 dB
    assert out[0, col["n_wall2_rays"]] == 1
    assert out[0, col["wall2_sin_psi1"]] == pytest.approx(40.0 / d_r, abs=1e-6)
    assert out[0, col["wall2_sin_psi2"]] == pytest.approx(40.0 / d_r, abs=1e-6)
    # a clear link gets "no such ray"
    clear = ray_features(g, a, b, np.array([False]), wavelength_m=LAM, two_walls=True)
    np.testing.assert_array_equal(clear[0, len(RAY_FEATURES) :], NO_TWO_WALL_RAY)


def test_the_maps_two_wall_rays_are_the_worlds():
    """On the blocked street-level links of a block city, the map finds the world model's two-wall
    rays (:func:`ckmtool.channel._polygon_direct.double_wall_rays`): the same number per link and
    the same unfolded lengths."""
    from ckmtool.channel import World, _polygon_direct
    from ckmtool.channel.params import ChannelOptions, ChannelParams

    scene = block_city(seed=2)
    rng = np.random.default_rng(5)
    n = 800
    uav, gu = sky_and_street(scene, n, rng)
    found = []
    search = _polygon_direct.double_wall_rays

    def record(*args):
        out = search(*args)
        found.append((args[0].copy(), args[1].copy(), out))
        return out

    _polygon_direct.double_wall_rays = record
    try:
        World(
            scene, options=ChannelOptions(double_wall_reflections=True), params=ChannelParams(workers=1)
        ).terms(uav, gu)
    finally:
        _polygon_direct.double_wall_rays = search
    index = {np.r_[u, w].tobytes(): i for i, (u, w) in enumerate(zip(uav, gu, strict=True))}
    world = [[] for _ in range(n)]
    for u, w, (pair, d_r, *_rest) in found:
        for p, length in zip(pair, d_r, strict=True):
            world[index[np.r_[u[p], w[p]].tobytes()]].append(length)
    city = CityGeometry.from_scene(scene)
    blocked = city_features(city, uav, gu, wavelength_m=LAM)[:, 0] < 0.5
    lo, hi = lower_higher(gu, uav)
    rows, ray = _search(RayGeometry.from_scene(scene, city), lo, hi)
    mine = [sorted(ray[rows == i, 0]) for i in range(n)]
    checked = [i for i in np.flatnonzero(blocked)]
    assert sum(len(world[i]) for i in checked) >= 5  # the test sees some rays
    for i in checked:
        np.testing.assert_allclose(mine[i], sorted(world[i]), rtol=1e-6)


def test_two_wall_features_with_the_horizon_are_the_exhaustive_ones():
    scene = block_city(seed=3)
    city = CityGeometry.from_scene(scene)
    g = RayGeometry.from_scene(scene, city)
    rng = np.random.default_rng(2)
    n = 600
    uav, gu = sky_and_street(scene, n, rng)
    blocked = city_features(city, gu, uav, wavelength_m=LAM)[:, 0] < 0.5
    kw = {"wavelength_m": LAM, "search_m": 1000.0, "min_power": 1e-9, "two_walls": True}
    pruned = ray_features(g, gu, uav, blocked, **kw)
    np.testing.assert_array_equal(pruned, ray_features(g, gu, uav, blocked, exhaustive=True, **kw))
    np.testing.assert_array_equal(
        pruned[:, : len(RAY_FEATURES)], ray_features(g, gu, uav, blocked, **{**kw, "two_walls": False})
    )


def test_the_two_wall_option_of_the_map():
    assert FieldArchitecture.from_json({"rays": True}).ray_two_walls is False  # maps written before it
    with_them = FieldArchitecture(ray_two_walls=True)
    assert with_them.link_features[-len(TWO_WALL_FEATURES) :] == TWO_WALL_FEATURES
    assert len(with_them.link_features) == len(FieldArchitecture().link_features) + len(TWO_WALL_FEATURES)
    assert (
        FieldArchitecture(rays=False, ray_two_walls=True).link_features
        == FieldArchitecture(rays=False).link_features
    )
    with pytest.raises(UserError, match="field.ray_two_walls"):
        FieldArchitecture(ray_two_walls="yes")
