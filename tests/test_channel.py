"""World channel model: hand-computed reference values, geometry cases, shadowing statistics and a
cross-check of the vectorised model against a slow scalar re-implementation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ckmtool import channel
from ckmtool.channel import (
    KNIFE_EDGE,
    ChannelParams,
    foliage_depth_m,
    ground_reflection_coefficient,
    knife_edge_loss_db,
    shadowing_field,
    weissberger_loss_db,
)
from ckmtool.scene import Scene, SceneParams
from ckmtool.units import free_space_path_loss_db, wavelength_m

NO_RANDOM = dict(shadowing=False, vegetation=False)


def world_channel(scene, uav_m, gu_m, **kw):
    """The knife-edge world (``KNIFE_EDGE``, switches in ``kw`` on top): this module's hand values are
    knife-edge values; the project's default world adds the UTD, wall and ground rays."""
    return channel.world_channel(scene, uav_m, gu_m, **{"options": KNIFE_EDGE, **kw})


def world_gain_db(scene, uav_m, gu_m, **kw):
    """:func:`world_channel`'s gain."""
    return world_channel(scene, uav_m, gu_m, **kw).gain_db


F = 2e9
LAM = wavelength_m(F)


def v_param(h, d1, d2, lam=LAM):
    """Fresnel-Kirchhoff v = h sqrt(2 (d1 + d2) / (lambda d1 d2))."""
    return h * math.sqrt(2 * (d1 + d2) / (lam * d1 * d2))


# ------------------------------------------------------------------ formulas
def test_fspl_reference_value():
    # 20 log10(4 pi 100 2e9 / 299792458) = 78.4609 dB (ITU-R P.525)
    assert free_space_path_loss_db(100.0, F) == pytest.approx(78.46, abs=0.01)
    r = world_channel(Scene(), [0, 0, 100.0], [0, 0, 0.0], **NO_RANDOM)
    assert r.fspl_db[0] == pytest.approx(78.46, abs=0.01)


def test_fspl_guards_zero_distance():
    r = world_channel(Scene(), [5, 5, 5.0], [5, 5, 5.0], **NO_RANDOM)
    # d -> max(d, 1 m): FSPL(1 m, 2 GHz) = 78.46 - 40 = 38.46 dB
    assert r.fspl_db[0] == pytest.approx(38.46, abs=0.01)
    assert np.isfinite(r.gain_db).all()


@pytest.mark.parametrize(
    "v, expected, tol",
    [
        # 6.9 + 20 log10(sqrt(0.01 + 1) - 0.1) = 6.9 + 20 log10(0.904988) = 6.0323
        (0.0, 6.03, 0.05),
        # 6.9 + 20 log10(sqrt(0.7744 + 1) - 0.88) = 6.9 + 20 log10(0.452065) = 0.0036
        (-0.78, 0.0, 0.01),
        (-1.0, 0.0, 1e-12),
        # 6.9 + 20 log10(sqrt(0.81 + 1) + 0.9) = 6.9 + 20 log10(2.245356) = 13.9257
        (1.0, 13.93, 0.01),
        # 6.9 + 20 log10(sqrt(5.29 + 1) + 2.3) = 6.9 + 20 log10(4.807987) = 20.5393
        (2.4, 20.54, 0.01),
    ],
)
def test_knife_edge_reference_points(v, expected, tol):
    assert float(knife_edge_loss_db(v)) == pytest.approx(expected, abs=tol)


def test_knife_edge_is_monotone_and_stable():
    v = np.linspace(-50, 1e4, 20001)
    j = knife_edge_loss_db(v)
    assert np.isfinite(j).all() and (np.diff(j) >= -1e-9).all()


def test_weissberger_hand_values():
    ff = 2.0**0.284  # f = 2 GHz: 1.21757
    # 0 <= d <= 14 m: 0.45 f^0.284 d ; 14 < d <= 400 m: 1.33 f^0.284 d^0.588
    assert float(weissberger_loss_db(10.0, F)) == pytest.approx(0.45 * ff * 10, abs=1e-9)  # 5.479 dB
    assert float(weissberger_loss_db(10.0, F)) == pytest.approx(5.479, abs=0.001)
    assert float(weissberger_loss_db(100.0, F)) == pytest.approx(1.33 * ff * 100**0.588, abs=1e-9)  # 24.29
    assert float(weissberger_loss_db(100.0, F)) == pytest.approx(24.29, abs=0.01)
    assert float(weissberger_loss_db(0.0, F)) == 0.0
    d = np.linspace(0, 400, 4001)
    loss = weissberger_loss_db(d, F)
    assert (np.diff(loss) >= 0).all()  # continuous, non-decreasing across the 14 m break
    assert float(weissberger_loss_db(1000.0, F, cap_db=30.0)) == 30.0


def test_reflection_coefficient_hand_values():
    lossless_eps4 = (4.0, 0.0, 0.0, 0.0)
    # normal incidence: Gamma_TE = Gamma_TM (magnitude) = (1 - 2) / (1 + 2) -> |Gamma|^2 = 1/9
    assert float(ground_reflection_coefficient(math.pi / 2, F, lossless_eps4)) == pytest.approx(
        1 / 9, abs=1e-9
    )
    # grazing incidence: |Gamma| -> 1
    assert float(ground_reflection_coefficient(1e-6, F, lossless_eps4)) == pytest.approx(1.0, abs=1e-4)
    # Brewster angle tan(psi_B) = 1 / sqrt(eps): Gamma_TM = 0, Gamma_TE = (s - r) / (s + r)
    psi = math.atan(1 / 2)
    s, r = math.sin(psi), math.sqrt(4 - math.cos(psi) ** 2)
    assert float(ground_reflection_coefficient(psi, F, lossless_eps4)) == pytest.approx(
        0.5 * ((s - r) / (s + r)) ** 2, abs=1e-9
    )


# ------------------------------------------------------------------ geometry
def test_empty_scene_is_free_space():
    rng = np.random.default_rng(0)
    uav = rng.uniform([0, 0, 250], [1000, 1000, 750], (500, 3))
    gu = rng.uniform([0, 0, 0], [1000, 1000, 250], (500, 3))
    r = world_channel(Scene(), uav, gu, shadowing=False)
    assert (r.diffraction_db == 0).all() and (r.vegetation_db == 0).all() and r.los.all()
    d = np.linalg.norm(uav - gu, axis=1)
    np.testing.assert_allclose(r.gain_db, -free_space_path_loss_db(d, F), atol=1e-9)


def test_wall_blocks_the_path():
    wall = Scene(buildings=[[200, 0, 210, 1000, 200.0]])  # tall, 1 km wide wall between the two
    r = world_channel(wall, [100, 500, 300], [300, 500, 1.5], **NO_RANDOM)
    assert r.diffraction_db[0] > 15 and not r.los[0]
    assert r.gain_db[0] < -(r.fspl_db[0] + 15)


def test_grazing_over_a_roof_gives_six_db():
    # ray z = 400 - x from (0, 500, 400) to (400, 500, 0); the roof's far edge (x = 200) is at z = 200
    s = Scene(buildings=[[100, 0, 200, 1000, 200.0]])
    r = world_channel(s, [0, 500, 400], [400, 500, 0], **NO_RANDOM)
    assert r.diffraction_db[0] == pytest.approx(6.03, abs=0.1)
    # 10 m clearance -> v = -10 sqrt(2 D / (lam d1 d2)) << -0.78 -> no loss; 10 m deficit -> loss
    clear = world_channel(
        Scene(buildings=[[100, 0, 200, 1000, 190.0]]), [0, 500, 400], [400, 500, 0], **NO_RANDOM
    )
    assert clear.diffraction_db[0] == 0 and clear.los[0]
    deep = world_channel(
        Scene(buildings=[[100, 0, 200, 1000, 210.0]]), [0, 500, 400], [400, 500, 0], **NO_RANDOM
    )
    d = 400 * math.sqrt(2)
    expected = float(knife_edge_loss_db(v_param(10.0, d / 2, d / 2)))  # 22.6 dB, side paths negligible
    assert deep.diffraction_db[0] == pytest.approx(expected, abs=0.05) and not deep.los[0]


def test_side_diffraction_beats_the_roof_for_a_narrow_tower():
    # a 10 m wide, 300 m tall tower whose footprint covers the ray by 2 m (y in [498, 508])
    uav, gu = [0, 500, 400], [400, 500, 0]
    r = world_channel(Scene(buildings=[[190, 498, 200, 508, 300.0]]), uav, gu, **NO_RANDOM)
    # roof only: h = 300 - z at x = 190 (z = 210) = 90 m, d1 = 190 sqrt 2, d2 = 210 sqrt 2 -> ~41 dB
    roof_only = float(knife_edge_loss_db(v_param(90.0, 190 * math.sqrt(2), 210 * math.sqrt(2))))
    assert roof_only > 40
    assert not r.los[0]
    assert r.diffraction_db[0] < roof_only - 20  # round the 2 m side: ~11 dB
    # the 2 m side alone, at the near corner (x = 190): v = 2 sqrt(2 D / (lam d1 d2))
    side = float(knife_edge_loss_db(v_param(2.0, 190 * math.sqrt(2), 210 * math.sqrt(2))))
    assert side - 1.0 < r.diffraction_db[0] <= side + 1e-3
    # just beside the tower (1 m gap): a small grazing loss; far beside (10 m): nothing
    near = world_channel(Scene(buildings=[[190, 501, 200, 511, 300.0]]), uav, gu, **NO_RANDOM)
    far = world_channel(Scene(buildings=[[190, 510, 200, 520, 300.0]]), uav, gu, **NO_RANDOM)
    assert near.los[0] and 0 < near.diffraction_db[0] < 6.03
    assert far.diffraction_db[0] == 0


def test_loss_is_continuous_as_a_tower_slides_across_the_ray():
    offsets = np.linspace(-25, 15, 801)
    loss = [
        world_channel(
            Scene(buildings=[[190, 500 + o, 200, 510 + o, 205.0]]), [0, 500, 400], [400, 500, 0], **NO_RANDOM
        ).diffraction_db[0]
        for o in offsets[::10]
    ]
    loss = np.array(loss)
    assert loss.max() > 10 and loss[0] == 0 and loss[-1] == 0
    assert np.abs(np.diff(loss)).max() < 2.5  # 0.5 m steps, no jumps
    np.testing.assert_allclose(loss, loss[::-1], atol=1e-3)  # symmetric about the ray


def test_building_losses_add_up_and_are_capped():
    uav, gu = [0, 500, 400], [400, 500, 0]
    one = world_channel(Scene(buildings=[[100, 0, 120, 1000, 290.0]]), uav, gu, **NO_RANDOM).diffraction_db[0]
    two = world_channel(
        Scene(buildings=[[100, 0, 120, 1000, 290.0], [250, 0, 260, 1000, 155.0]]), uav, gu, **NO_RANDOM
    ).diffraction_db[0]
    assert 0 < one < two <= 40.0
    huge = world_channel(Scene(buildings=[[100, 0, 200, 1000, 390.0]]), uav, gu, **NO_RANDOM)
    assert huge.diffraction_db[0] == 40.0
    lower_cap = world_channel(
        Scene(buildings=[[100, 0, 200, 1000, 390.0]]),
        uav,
        gu,
        **NO_RANDOM,
        params=ChannelParams(max_diffraction_db=25),
    )
    assert lower_cap.diffraction_db[0] == 25.0


def test_user_on_a_roof_sees_only_the_roof_edge():
    # user standing 1 m above a 50 m roof: the ray enters the footprint 10+ m above the roof edge
    s = Scene(buildings=[[100, 400, 200, 600, 50.0]])
    r = world_channel(s, [0, 500, 300], [150, 500, 51.0], **NO_RANDOM)
    assert r.los[0] and r.diffraction_db[0] < 1.0


def test_model_is_reciprocal_and_mirror_invariant():
    scene = Scene.random(SceneParams(), np.random.default_rng(5))
    rng = np.random.default_rng(6)
    uav = rng.uniform([0, 0, 250], [1000, 1000, 750], (400, 3))
    gu = scene.sample_ground_users(400, rng, height_m=(1.5, 60.0))
    a = world_channel(scene, uav, gu, **NO_RANDOM)
    b = world_channel(scene, gu, uav, **NO_RANDOM)
    np.testing.assert_allclose(a.diffraction_db, b.diffraction_db, atol=1e-4)
    # mirror the whole city and the positions in x -> 1000 - x and y -> 1000 - y
    mb = scene.buildings.copy()
    mb[:, [0, 2]] = 1000 - scene.buildings[:, [2, 0]]
    mb[:, [1, 3]] = 1000 - scene.buildings[:, [3, 1]]
    mirrored = Scene(buildings=mb, plants=np.zeros((0, 5)), seed=scene.seed)
    flip = np.array([1000.0, 1000.0, 0.0])
    sign = np.array([-1.0, -1.0, 1.0])
    c = world_channel(mirrored, flip + sign * uav, flip + sign * gu, **NO_RANDOM)
    np.testing.assert_allclose(a.diffraction_db, c.diffraction_db, atol=2e-3)
    assert (a.los == c.los).mean() > 0.99
    assert (~a.los).sum() > 20  # the test exercised blocked links


def test_pair_result_does_not_depend_on_the_batch():
    scene = Scene.random(SceneParams(), np.random.default_rng(8))
    rng = np.random.default_rng(9)
    n = 20000  # several windows and blocks
    uav = rng.uniform([0, 0, 250], [1000, 1000, 750], (n, 3))
    gu = scene.sample_ground_users(n, rng)
    full = world_channel(scene, uav, gu)
    pick = rng.choice(n, 50, replace=False)
    part = world_channel(scene, uav[pick], gu[pick])
    single = world_channel(scene, uav[pick[0]], gu[pick[0]])
    for name in ("gain_db", "diffraction_db", "vegetation_db", "shadow_db", "los"):
        np.testing.assert_array_equal(getattr(full, name)[pick], getattr(part, name))
    assert single.gain_db[0] == full.gain_db[pick[0]]
    threaded = world_channel(scene, uav, gu, params=ChannelParams(workers=2, chunk_pairs=512))
    serial = world_channel(scene, uav, gu, params=ChannelParams(workers=1))
    np.testing.assert_array_equal(threaded.gain_db, serial.gain_db)


# ------------------------------------------------------------------ vegetation
def test_foliage_loss_grows_with_depth_and_vanishes_without_plants():
    plant = Scene(plants=[[40, 490, 80, 510, 10.0]])  # 40 m deep along x, 10 m tall
    ends = np.array([[40 + d, 500, 5.0] for d in (0, 5, 10, 20, 30, 40)])
    r = world_channel(plant, [0, 500, 5.0], ends, shadowing=False)
    assert r.vegetation_db[0] == 0
    assert (np.diff(r.vegetation_db) > 0).all()
    # a horizontal ray 10 m deep in foliage: Weissberger 0.45 f^0.284 d = 5.479 dB at 2 GHz
    assert r.vegetation_db[2] == pytest.approx(5.479, abs=0.01)
    np.testing.assert_allclose(foliage_depth_m(plant, [0, 500, 5.0], ends), [0, 5, 10, 20, 30, 40], atol=1e-3)
    assert world_channel(Scene(), [0, 500, 5.0], ends, shadowing=False).vegetation_db.max() == 0
    assert (
        world_channel(plant, [0, 500, 5.0], ends, shadowing=False, vegetation=False).vegetation_db.max() == 0
    )
    forest = Scene(plants=[[10, 0, 990, 1000, 20.0]])
    capped = world_channel(forest, [0, 500, 5.0], [1000, 500, 5.0], shadowing=False)
    assert capped.vegetation_db[0] == 30.0


def test_foliage_depth_matches_dense_sampling():
    rng = np.random.default_rng(3)
    scene = Scene.random(SceneParams(n_buildings=0, n_plants=60, plant_side_m=(20, 80)), rng)
    uav = rng.uniform([0, 0, 0], [1000, 1000, 60], (40, 3))
    gu = rng.uniform([0, 0, 0], [1000, 1000, 20], (40, 3))
    depth = foliage_depth_m(scene, uav, gu)
    t = (np.arange(20000) + 0.5) / 20000
    for i in range(len(uav)):
        pts = uav[i] + t[:, None] * (gu[i] - uav[i])
        inside = np.zeros(len(t), bool)
        for x0, y0, x1, y1, h in scene.plants:
            inside |= (
                (pts[:, 0] >= x0)
                & (pts[:, 0] <= x1)
                & (pts[:, 1] >= y0)
                & (pts[:, 1] <= y1)
                & (pts[:, 2] <= h)
            )
        d = np.linalg.norm(gu[i] - uav[i])
        assert depth[i] == pytest.approx(inside.mean() * d, abs=d / 20000 * 20 + 1e-3)
    assert (depth > 0).sum() >= 10


# ------------------------------------------------------------------ shadowing
def _grid_points(rng, n, size=1000.0):
    return rng.uniform(0, size, (n, 2))


def test_shadowing_is_deterministic_per_seed():
    scene = Scene.random(SceneParams(), np.random.default_rng(1))
    twin = Scene(buildings=scene.buildings.copy(), plants=scene.plants.copy(), seed=scene.seed)
    other = Scene(buildings=scene.buildings, plants=scene.plants, seed=scene.seed + 1)
    rng = np.random.default_rng(2)
    uav = rng.uniform([0, 0, 250], [1000, 1000, 750], (2000, 3))
    gu = scene.sample_ground_users(2000, rng)
    a, b, c = (world_channel(s, uav, gu).shadow_db for s in (scene, twin, other))
    np.testing.assert_array_equal(a, b)
    assert abs(np.corrcoef(a, c)[0, 1]) < 0.2
    assert np.abs(a - c).mean() > 1.0


def test_shadowing_std_and_mean_match_sigma():
    rng = np.random.default_rng(4)
    stds = []
    for seed in range(3):
        xy = _grid_points(rng, 20000)
        r = world_channel(
            Scene(seed=seed), [500, 500, 500], np.column_stack([xy, np.zeros(len(xy))]), vegetation=False
        )
        assert r.los.all()
        stds.append(r.shadow_db.std())
        assert abs(r.shadow_db.mean()) < 0.1 * 4.0  # zero mean: within 10 % of sigma
    # sigma_LoS = 4 dB; the field is standardised over the scene -> sample std within 5 %
    np.testing.assert_allclose(stds, 4.0, rtol=0.05)


def test_shadowing_correlation_at_d_corr_is_one_over_e():
    d_corr = ChannelParams().shadow_corr_m
    rng = np.random.default_rng(7)
    corr = {}
    for lag in (5.0, d_corr, 400.0):
        values = []
        for seed in range(4):
            scene = Scene(seed=seed)
            a = (
                rng.uniform(d_corr, 1000 - d_corr, (30000, 2))
                if lag < 100
                else rng.uniform(0, 600, (30000, 2))
            )
            theta = rng.uniform(0, 2 * np.pi, len(a))
            b = a + lag * np.column_stack([np.cos(theta), np.sin(theta)])
            b = np.clip(b, 0, 1000)
            values.append(np.corrcoef(shadowing_field(scene, a), shadowing_field(scene, b))[0, 1])
        corr[lag] = float(np.mean(values))
    # exponential correlation rho = exp(-r / d_corr); tolerances cover one finite realisation per seed
    assert corr[5.0] == pytest.approx(math.exp(-5.0 / d_corr), abs=0.05)
    assert corr[d_corr] == pytest.approx(math.exp(-1.0), abs=0.08)
    assert abs(corr[400.0]) < 0.1


def test_nlos_links_use_the_nlos_sigma():
    params = ChannelParams()
    wall = Scene(buildings=[[400, 0, 420, 1000, 240.0]], seed=11)
    rng = np.random.default_rng(12)
    gu = np.column_stack([rng.uniform(0, 1000, 400), rng.uniform(0, 1000, 400), np.zeros(400)])
    gu = gu[(gu[:, 0] < 390) | (gu[:, 0] > 430)]
    r = world_channel(wall, [100, 500, 260], gu, vegetation=False)
    unit = shadowing_field(wall, gu[:, :2])
    assert r.los.sum() > 50 and (~r.los).sum() > 50
    np.testing.assert_allclose(r.shadow_db[r.los], params.sigma_los_db * unit[r.los], atol=1e-9)
    np.testing.assert_allclose(r.shadow_db[~r.los], params.sigma_nlos_db * unit[~r.los], atol=1e-9)
    assert np.all(~r.los[gu[:, 0] > 430]) and np.all(r.los[gu[:, 0] < 390])


# ------------------------------------------------------------------ ground reflection
def test_ground_reflection_is_off_by_default_and_bounded():
    uav, gu = [0, 0, 300.0], [400, 0, 1.5]
    off = world_channel(Scene(), uav, gu, **NO_RANDOM)
    on = world_channel(Scene(), uav, gu, **NO_RANDOM, ground_reflection=True)
    assert off.reflection_db[0] == 0
    assert 0 < on.reflection_db[0] <= 10 * math.log10(2) + 1e-9
    assert on.gain_db[0] == pytest.approx(off.gain_db[0] + on.reflection_db[0])
    # hand value: d_r = sqrt(400^2 + 301.5^2), psi = atan(301.5 / 400), |Gamma|^2 from P.2040
    d, d_r = math.hypot(400, 298.5), math.hypot(400, 301.5)
    g2 = float(ground_reflection_coefficient(math.atan2(301.5, 400), F))
    assert on.reflection_db[0] == pytest.approx(10 * math.log10(1 + g2 * (d / d_r) ** 2), abs=1e-9)
    # a building standing on the specular point removes the reflected ray (direct ray stays clear)
    spec_x = 400 * 300 / 301.5
    blocked = world_channel(
        Scene(buildings=[[spec_x - 2, -0, spec_x + 2, 2, 1.0]]),
        uav,
        [400, 0.5, 1.5],
        **NO_RANDOM,
        ground_reflection=True,
    )
    assert blocked.los[0] and blocked.reflection_db[0] == 0


# ------------------------------------------------------------------ interface
def test_shapes_broadcasting_and_gain_alias():
    scene = Scene.random(SceneParams(), np.random.default_rng(2))
    gu = scene.sample_ground_users(7, np.random.default_rng(3))
    r = world_channel(scene, [500, 500, 400], gu)
    for name in (
        "gain_db",
        "los",
        "fspl_db",
        "diffraction_db",
        "vegetation_db",
        "shadow_db",
        "reflection_db",
    ):
        assert getattr(r, name).shape == (7,)
    assert r.los.dtype == bool and r.gain_db.dtype == np.float64
    np.testing.assert_allclose(r.gain_db, -(r.fspl_db + r.diffraction_db + r.vegetation_db) + r.shadow_db)
    np.testing.assert_array_equal(world_gain_db(scene, [500, 500, 400], gu), r.gain_db)
    np.testing.assert_array_equal(
        world_channel(scene, np.tile([500, 500, 400], (7, 1)), gu).gain_db, r.gain_db
    )
    assert world_channel(scene, [500, 500, 400], gu[0]).gain_db.shape == (1,)
    assert world_channel(scene, np.zeros((0, 3)), np.zeros((0, 3))).gain_db.shape == (0,)


@pytest.mark.parametrize(
    "uav, gu, match",
    [
        ([np.nan, 0, 300], [0, 0, 0], "uav_m contains NaN"),
        ([0, 0, 300], [[0, 0, 0], [1, np.inf, 0]], "gu_m contains NaN or infinite"),
        ([0, 0], [0, 0, 0], "uav_m must have shape"),
        (np.zeros((2, 3)), np.zeros((3, 3)), "same number of rows"),
    ],
)
def test_bad_input_raises(uav, gu, match):
    with pytest.raises(ValueError, match=match):
        world_channel(Scene(), uav, gu)


def test_bad_parameters_raise():
    with pytest.raises(ValueError, match="frequency_hz"):
        world_channel(Scene(), [0, 0, 300], [0, 0, 0], frequency_hz=0)
    with pytest.raises(ValueError, match="shadow_corr_m"):
        ChannelParams(shadow_corr_m=0)
    with pytest.raises(ValueError, match="sigma_nlos_db"):
        ChannelParams(sigma_nlos_db=-1)


# ------------------------------------------------------------------ cross-check
def _clip_polygon(poly, keep):
    """Sutherland-Hodgman: clip a polygon [(s, u)] by the half-plane keep(point) >= 0."""
    out = []
    for i, cur in enumerate(poly):
        prev = poly[i - 1]
        fc, fp = keep(cur), keep(prev)
        if fc >= 0:
            if fp < 0:
                a = fp / (fp - fc)
                out.append((prev[0] + a * (cur[0] - prev[0]), prev[1] + a * (cur[1] - prev[1])))
            out.append(cur)
        elif fp >= 0:
            a = fp / (fp - fc)
            out.append((prev[0] + a * (cur[0] - prev[0]), prev[1] + a * (cur[1] - prev[1])))
    return out


def _reference_diffraction(buildings, uav, gu, lam=LAM, cap=40.0):
    """Scalar re-implementation of the roof + two-side knife-edge model (float64, no pruning)."""
    a, b = (uav, gu) if uav[2] >= gu[2] else (gu, uav)
    dx, dy, dz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    dh = math.hypot(dx, dy)
    dist = math.sqrt(dh * dh + dz * dz)
    ex, ey = (dx / dh, dy / dh) if dh > 1e-4 else (1.0, 0.0)

    def v_at(h, t):
        return h * math.sqrt(2.0 / (lam * dist * max(t * (1 - t), 1e-6)))

    total, los = 0.0, True
    for x0, y0, x1, y1, top in buildings:
        corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        poly = [
            ((cx - a[0]) * ex + (cy - a[1]) * ey, (cy - a[1]) * ex - (cx - a[0]) * ey) for cx, cy in corners
        ]
        poly = _clip_polygon(poly, lambda p: p[0])
        poly = _clip_polygon(poly, lambda p: dh - p[0]) if poly else []
        if not poly:
            continue
        ts = [min(max(s / max(dh, 1e-4), 0.0), 1.0) for s, _ in poly]
        v_plus = max(v_at(u, t) for (_, u), t in zip(poly, ts, strict=True))
        v_minus = max(v_at(-u, t) for (_, u), t in zip(poly, ts, strict=True))
        us = [u for _, u in poly]
        if min(us) <= 0 <= max(us) and dh > 1e-4:
            # chord of the convex polygon on u = 0 (Cyrus-Beck style via edge crossings)
            ss = []
            for i in range(len(poly)):
                (s1, u1), (s2, u2) = poly[i - 1], poly[i]
                if u1 == 0:
                    ss.append(s1)
                if (u1 < 0 < u2) or (u2 < 0 < u1):
                    ss.append(s1 + (s2 - s1) * u1 / (u1 - u2))
            t_a, t_b = min(ss) / dh, max(ss) / dh
            h_a, h_b = top - (a[2] + t_a * dz), top - (a[2] + t_b * dz)
            v_roof = max(v_at(h_a, t_a), v_at(h_b, t_b))
            if max(h_a, h_b) > 0:
                los = False
        else:
            # the ray passes beside: roof edge at the vertex that sets the clear side's v
            sign = -1.0 if v_minus <= v_plus else 1.0
            k = max(range(len(poly)), key=lambda i: v_at(sign * us[i], ts[i]))
            v_roof = v_at(top - (a[2] + ts[k] * dz), ts[k])
        p = sum(10 ** (-float(knife_edge_loss_db(v)) / 10) for v in (v_roof, v_plus, v_minus))
        total += max(0.0, -10 * math.log10(p))
    return min(total, cap), los


def _pairs_near_edges(scene, rng, n):
    """Rays aimed within a few metres of a random building's roof corner (grazing and side cases)."""
    b = scene.buildings[rng.integers(0, len(scene.buildings), n)]
    corner = np.column_stack(
        [
            b[:, [0, 2]][np.arange(n), rng.integers(0, 2, n)],
            b[:, [1, 3]][np.arange(n), rng.integers(0, 2, n)],
            b[:, 4],
        ]
    )
    target = corner + rng.normal(0, 3.0, (n, 3))
    gu = scene.sample_ground_users(n, rng, height_m=(0.0, 5.0))
    z_uav = rng.uniform(250, 750, n)
    scale = (z_uav - gu[:, 2]) / np.maximum(target[:, 2] - gu[:, 2], 1.0)
    uav = gu + scale[:, None] * (target - gu)
    return uav, gu


def test_vectorised_diffraction_matches_scalar_reference():
    rng = np.random.default_rng(21)
    scene = Scene.random(SceneParams(n_buildings=80, n_plants=0), rng)
    n = 200
    uav_r = rng.uniform([0, 0, 250], [1000, 1000, 750], (n, 3))
    gu_r = scene.sample_ground_users(n, rng, height_m=(0.0, 80.0))
    uav_e, gu_e = _pairs_near_edges(scene, rng, 300)
    gu_v = scene.sample_ground_users(10, rng, height_m=(0.0, 5.0))
    uav_v = gu_v + [0.0, 0.0, 400.0]  # straight above: no horizontal direction
    uav, gu = np.vstack([uav_r, uav_e, uav_v]), np.vstack([gu_r, gu_e, gu_v])
    fast = world_channel(scene, uav, gu, **NO_RANDOM)
    ref = [_reference_diffraction(scene.buildings, uav[i], gu[i]) for i in range(len(uav))]
    ref_loss = np.array([r[0] for r in ref])
    ref_los = np.array([r[1] for r in ref])
    # the sample exercises blocked links, grazing (0 < L < 6 dB, LoS) and the cap
    assert (~ref_los).sum() > 50 and ((ref_loss > 0) & ref_los).sum() > 15 and (ref_loss == 40).sum() > 0
    np.testing.assert_allclose(fast.diffraction_db, ref_loss, atol=0.02)
    np.testing.assert_array_equal(fast.los, ref_los)
