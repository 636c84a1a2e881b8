"""The world model on footprint polygons (ckmtool.channel._polygon_direct): a hand-computed knife
edge behind a rotated wall, concave footprints, and agreement with the box kernel where both apply."""

import math

import numpy as np
import pytest
from polygon_support import boxes_as_polygons, random_pairs

from ckmtool.channel import World
from ckmtool.channel.formulas import knife_edge_loss_db
from ckmtool.channel.params import ChannelOptions
from ckmtool.scene import Scene, SceneParams
from ckmtool.units import wavelength_m

BARE = ChannelOptions(
    diffraction="epstein", wall_reflections=False, ground_reflection=False, shadowing=False, vegetation=False
)
F_HZ = 2e9


def _rotate(points, angle, centre):
    c, s = math.cos(angle), math.sin(angle)
    p = np.asarray(points, float) - centre
    return np.column_stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]]) + centre


def test_knife_edge_of_a_rotated_wall_by_hand():
    """A 1 m thick, 400 m long wall of 110 m, turned by 30 degrees, across the middle of a level
    200 m path at 100 m (turned too). In path coordinates the wall is square to the path: the roof
    edge at its near face has v = h sqrt(2 / (lambda d t (1 - t))) with h = 10 m and
    t = (100 - 0.5) / 200 (ITU-R P.526-15 eq. 26), each side's corners lie 200 m off the path at
    the same t, so v_side = 200 / 10 v; the three edges add in power (docs/channel.md section 2)."""
    theta = math.radians(30.0)
    centre = np.array([300.0, 300.0])
    wall = _rotate([[-0.5, -200.0], [0.5, -200.0], [0.5, 200.0], [-0.5, 200.0]], theta, [0, 0]) + centre
    scene = Scene(buildings=[{"footprint_m": wall, "height_m": 110.0}], size_m=(1000, 1000, 750))
    assert not scene.is_boxes
    ends = _rotate([[-100.0, 0.0], [100.0, 0.0]], theta, [0, 0]) + centre
    uav, gu = np.r_[ends[0], 100.0], np.r_[ends[1], 100.0]
    terms = World(scene, F_HZ, options=BARE).terms(uav, gu)
    lam, d, t = wavelength_m(F_HZ), 200.0, 99.5 / 200.0
    v = 10.0 * math.sqrt(2.0 / (lam * d * t * (1 - t)))
    assert v == pytest.approx(5.1657, abs=1e-3)  # by hand: 10 sqrt(2 / (0.149896 * 200 * 0.24999))
    power = 10 ** (-float(knife_edge_loss_db(v)) / 10) + 2 * 10 ** (-float(knife_edge_loss_db(20 * v)) / 10)
    expected = -10 * math.log10(power)
    assert not terms.los[0]
    assert terms.diffraction_db[0] == pytest.approx(expected, abs=2e-3)  # float32 kernel
    assert expected == pytest.approx(27.076, abs=1e-3)  # J(v) = 27.097 dB less the sides' 2 x 1e-5


def test_concave_footprint_blocks_only_where_it_stands():
    """An L of 40 m (its upper-right quarter missing): a low path through the missing quarter is
    clear of the building's volume, one through an arm is blocked."""
    ell = [[100, 100], [140, 100], [140, 120], [120, 120], [120, 140], [100, 140]]
    scene = Scene(buildings=[{"footprint_m": ell, "height_m": 30.0}], size_m=(300, 300, 100))
    world = World(scene, F_HZ, options=BARE)
    # across the missing quarter, 5 m from the inner walls, at 10 m (below the roof)
    notch = world.terms([[125.0, 200.0, 10.0]], [[125.0, 125.0, 10.0]])
    arm = world.terms([[110.0, 200.0, 10.0]], [[110.0, 60.0, 10.0]])
    assert notch.los[0] and not arm.los[0]
    assert arm.diffraction_db[0] > 20.0


@pytest.mark.parametrize("diffraction", ["epstein", "deygout"])
def test_boxes_as_polygons_match_the_box_kernel(diffraction):
    """A random city's boxes given as polygons (a material takes them off the box path) get the box
    kernel's terms: the same LoS on every pair, the gain within 1e-3 dB on 99.9 % of the pairs and
    within 0.1 dB on all (float32 rounding of two formulations, largest where a path grazes a
    corner with a deep loss; the box kernel also mirrors pairs into octants)."""
    scene = Scene.random(SceneParams(), np.random.default_rng(3))
    polys = boxes_as_polygons(scene, "concrete")
    rng = np.random.default_rng(13)
    uav, gu = random_pairs(rng, 6000)
    keep = ~scene.inside_building(gu)
    uav, gu = uav[keep], gu[keep]
    options = ChannelOptions(diffraction=diffraction, wall_reflections=False, ground_reflection=False)
    a = World(scene, F_HZ, options=options).terms(uav, gu)
    b = World(polys, F_HZ, options=options).terms(uav, gu)
    np.testing.assert_array_equal(a.los, b.los)
    np.testing.assert_array_equal(a.vegetation_db, b.vegetation_db)
    np.testing.assert_array_equal(a.shadow_db, b.shadow_db)
    d = np.abs(a.gain_db - b.gain_db)
    assert np.quantile(d, 0.999) < 1e-3 and d.max() < 0.1
    assert (~a.los).sum() > 1000  # the comparison covers NLoS pairs


def test_rotating_everything_changes_nothing():
    """The model is invariant under a rotation of the whole scene: a box city turned by 37 degrees
    (polygons) with its pairs turned too gives the box kernel's losses of the unturned city."""
    scene = Scene.random(SceneParams(n_plants=0), np.random.default_rng(5))
    angle, centre = math.radians(37.0), np.array([500.0, 500.0])
    recs = []
    for x0, y0, x1, y1, h in scene.buildings:
        ring = _rotate([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], angle, centre) + [300.0, 300.0]
        recs.append({"footprint_m": ring, "height_m": h})
    turned = Scene(buildings=recs, size_m=(1600, 1600, 750))
    rng = np.random.default_rng(17)
    uav, gu = random_pairs(rng, 3000, street="all")
    keep = ~scene.inside_building(gu)
    uav, gu = uav[keep], gu[keep]
    turn = lambda p: np.c_[_rotate(p[:, :2], angle, centre) + 300.0, p[:, 2]]  # noqa: E731
    for diffraction in ("epstein", "deygout"):
        options = ChannelOptions(
            diffraction=diffraction, wall_reflections=False, ground_reflection=False, shadowing=False
        )
        a = World(scene, F_HZ, options=options).terms(uav, gu)
        b = World(turned, F_HZ, options=options).terms(turn(uav), turn(gu))
        np.testing.assert_array_equal(a.los, b.los)
        d = np.abs(a.diffraction_db - b.diffraction_db)
        assert np.quantile(d, 0.999) < 1e-3 and d.max() < 0.1


def test_utd_ray_round_a_sharp_corner_by_hand():
    """A 700 m tall triangular prism A(0, 0) B(100, 0) C(50, 300): its tip C has an interior angle
    of 18.9 deg, so n = 1 + turn / pi = 1.895 (not a box's 1.5). The UAV (20, 280, 10) and the user
    (80, 280, 10) see each other through the tip only round C (the rays round A and B cross the
    prism, the roof rays are 1.4 km long): the diffraction loss is that of the one UTD ray by the
    float64 reference ckmtool.channel.formulas.wedge_diffraction_power at the Keller point
    (50, 300, 10), within the 0.04 dB the ray search leaves by design."""
    from ckmtool.channel import ChannelParams
    from ckmtool.channel.formulas import wedge_diffraction_power
    from ckmtool.materials import complex_permittivity

    scene = Scene(
        buildings=[{"footprint_m": [[0, 0], [100, 0], [50, 300]], "height_m": 700.0}],
        size_m=(1000, 1000, 750),
    )
    options = ChannelOptions(
        diffraction="utd", wall_reflections=False, ground_reflection=False, shadowing=False, vegetation=False
    )
    uav, gu = np.array([20.0, 280.0, 10.0]), np.array([80.0, 280.0, 10.0])
    terms = World(scene, F_HZ, options=options).terms(uav, gu)
    q = np.array([50.0, 300.0, 10.0])
    s1, s2 = np.linalg.norm(q - uav), np.linalg.norm(gu - q)
    ki, ko = (q - uav) / s1, (gu - q) / s2
    t_prev, t_next = (
        np.array([-50.0, 300.0]) / math.hypot(50, 300),
        np.array([-50.0, -300.0]) / math.hypot(50, 300),
    )
    n0, nn = np.r_[t_prev[1], -t_prev[0], 0.0], np.r_[t_next[1], -t_next[0], 0.0]
    turn = math.atan2(t_prev[0] * t_next[1] - t_prev[1] * t_next[0], t_prev @ t_next)
    n = 1.0 + turn / math.pi
    assert n == pytest.approx(1.8949, abs=1e-4)
    eta = complex_permittivity(ChannelParams().wall_material, F_HZ)
    power = float(
        wedge_diffraction_power(ki, ko, np.array([0.0, 0.0, 1.0]), n0, nn, s1, s2, wavelength_m(F_HZ), eta, n)
    )
    expected = -10 * math.log10(power * (60.0 / (s1 + s2)) ** 2)
    assert not terms.los[0]
    assert terms.diffraction_db[0] == pytest.approx(expected, abs=0.04)


def test_project_world_of_boxes_as_polygons_matches_the_box_kernel(monkeypatch):
    """The default world (UTD, wall and ground rays) on a random city's boxes given as polygons:
    with the polygon searches exhaustive (every wall and edge, as the box kernel's), the box
    kernel's gains within 1e-3 dB on 99.9 % of the pairs and 0.1 dB on all; with the pruned ones
    (the default), whose UTD trace may stop at another ray (both within 1 % of the sum of every
    clear ray), within 10 log10(1.01) = 0.043 dB more."""
    from ckmtool.channel import _kernel

    scene = Scene.random(SceneParams(), np.random.default_rng(2))
    polys = boxes_as_polygons(scene, "concrete")
    rng = np.random.default_rng(31)
    uav, gu = random_pairs(rng, 3000)
    keep = ~scene.inside_building(gu)
    a = World(scene, F_HZ).terms(uav[keep], gu[keep])
    b = World(polys, F_HZ).terms(uav[keep], gu[keep])
    monkeypatch.setattr(_kernel, "_EXHAUSTIVE", True)
    c = World(polys, F_HZ).terms(uav[keep], gu[keep])
    np.testing.assert_array_equal(a.los, c.los)
    d = np.abs(a.gain_db - c.gain_db)
    assert (~a.los).sum() > 500
    assert np.quantile(d, 0.999) < 1e-3 and d.max() < 0.1
    np.testing.assert_array_equal(a.los, b.los)
    d = np.abs(a.gain_db - b.gain_db)
    assert np.quantile(d, 0.999) < 1e-3 + 0.0433 and d.max() < 0.1 + 0.0433


def test_ground_ray_on_polygons():
    """The ground ray of two ends at 50 m, 200 m apart, reflects at the midpoint: a 5 m building
    turned by 45 degrees around that point blocks its legs (not the direct ray); without it the ray
    adds power. On boxes given as polygons the rays are the box kernel's, bit for bit."""
    options = ChannelOptions(
        diffraction="deygout", wall_reflections=False, ground_reflection=True, shadowing=False
    )
    diamond = [[500, 490], [510, 500], [500, 510], [490, 500]]
    low = Scene(buildings=[{"footprint_m": diamond, "height_m": 5.0}], size_m=(1000, 1000, 750))
    far = Scene(
        buildings=[{"footprint_m": [[p[0] + 300, p[1]] for p in diamond], "height_m": 5.0}],
        size_m=(1000, 1000, 750),
    )
    uav, gu = [[400.0, 500.0, 50.0]], [[600.0, 500.0, 50.0]]
    blocked = World(low, F_HZ, options=options).terms(uav, gu)
    clear = World(far, F_HZ, options=options).terms(uav, gu)
    assert blocked.los[0] and clear.los[0]
    assert blocked.reflection_db[0] == 0.0 and clear.reflection_db[0] > 0.1

    scene = Scene.random(SceneParams(), np.random.default_rng(2))
    polys = boxes_as_polygons(scene, "concrete")
    rng = np.random.default_rng(23)
    uav, gu = random_pairs(rng, 5000, street="all")
    keep = ~scene.inside_building(gu)
    a = World(scene, F_HZ, options=options).terms(uav[keep], gu[keep])
    b = World(polys, F_HZ, options=options).terms(uav[keep], gu[keep])
    assert (a.reflection_db > 0).sum() > 1000
    np.testing.assert_array_equal(a.reflection_db, b.reflection_db)


@pytest.mark.parametrize("material", ["", "metal", "wood"])
def test_wall_ray_off_a_rotated_wall_by_hand(material):
    """A 300 m wall (2 m thick, 60 m tall) along a line at 30 degrees; the UAV 50 m and the user 30 m
    in front of its face, 100 m apart along it, at 40 m and 1.5 m. Image method in the wall's frame:
    d_r = sqrt((50 + 30)^2 + 100^2 + 38.5^2), sin psi = 80 / d_r, and the ray adds
    |Gamma(psi)|^2 (lambda / (4 pi d_r))^2 to the free-space power of the clear direct ray, Gamma of
    the building's own material (none: ChannelParams.wall_material)."""
    from ckmtool.channel import ChannelParams
    from ckmtool.channel.formulas import ground_reflection_coefficient
    from ckmtool.materials import material_coefficients

    th = math.radians(30.0)
    t_hat, n_hat = np.array([math.cos(th), math.sin(th)]), np.array([-math.sin(th), math.cos(th)])
    o = np.array([500.0, 500.0])
    face = o + 1.0 * n_hat  # the wall's centre line through o, its face 1 m off
    wall = [o + a * t_hat + b * n_hat for a, b in ((-150, -1), (150, -1), (150, 1), (-150, 1))]
    building = {"footprint_m": np.array(wall), "height_m": 60.0, "material": material}
    scene = Scene(buildings=[building], size_m=(1000, 1000, 750))
    uav = np.r_[face + 50 * n_hat - 50 * t_hat, 40.0]
    gu = np.r_[face + 30 * n_hat + 50 * t_hat, 1.5]
    options = ChannelOptions(
        diffraction="deygout",
        wall_reflections=True,
        ground_reflection=False,
        shadowing=False,
        vegetation=False,
    )
    terms = World(scene, F_HZ, options=options).terms(uav, gu)
    d = math.sqrt(20.0**2 + 100.0**2 + 38.5**2)
    d_r = math.sqrt(80.0**2 + 100.0**2 + 38.5**2)
    coeffs = material_coefficients(material, F_HZ) if material else ChannelParams().wall_material
    gamma2 = float(ground_reflection_coefficient(math.asin(80.0 / d_r), F_HZ, coeffs))
    if material == "metal":
        assert gamma2 == pytest.approx(1.0, abs=1e-3)
    expected = 10 * math.log10(1 + gamma2 * (d / d_r) ** 2)
    assert terms.los[0] and terms.diffraction_db[0] == 0.0
    assert terms.reflection_db[0] == pytest.approx(expected, abs=1e-6)
    assert expected > 0.05


def test_wall_and_ground_rays_of_boxes_as_polygons_match_the_box_kernel():
    """Within 1e-3 dB on every pair (the rays are float64; the direct path's float32 rounding enters
    through the geometric power the wall rays are added to)."""
    scene = Scene.random(SceneParams(), np.random.default_rng(1))
    polys = boxes_as_polygons(scene, "concrete")
    rng = np.random.default_rng(29)
    uav, gu = random_pairs(rng, 4000)
    keep = ~scene.inside_building(gu)
    options = ChannelOptions(diffraction="deygout", wall_reflections=True, ground_reflection=True)
    a = World(scene, F_HZ, options=options).terms(uav[keep], gu[keep])
    b = World(polys, F_HZ, options=options).terms(uav[keep], gu[keep])
    assert (a.reflection_db > 0).sum() > 1000
    assert np.abs(a.reflection_db - b.reflection_db).max() < 1e-3
    assert np.abs(a.gain_db - b.gain_db).max() < 1e-3
