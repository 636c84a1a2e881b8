"""The World object: same numbers as the functional API, config factory, protocol, received-power bound."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from ckmtool.channel import (
    KNIFE_EDGE,
    ChannelModel,
    ChannelParams,
    World,
    foliage_depth_m,
    shadowing_field,
    world_channel,
    world_gain_db,
)
from ckmtool.config import ChannelOptions, ConfigError, Radio, build, to_dict
from ckmtool.scene import Scene, SceneParams
from ckmtool.units import free_space_path_loss_db

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]
TERMS = ("gain_db", "los", "fspl_db", "diffraction_db", "vegetation_db", "shadow_db", "reflection_db")


@pytest.fixture(scope="module")
def city():
    rng = np.random.default_rng(3)
    scene = Scene.random(SceneParams(n_buildings=40, n_plants=30), rng)
    n = 3000
    uav = np.column_stack([rng.uniform(0, 1000, n), rng.uniform(0, 1000, n), rng.uniform(250, 750, n)])
    gu = scene.sample_ground_users(n, rng, height_m=(0.0, 250.0))
    gu[::3, 2] = 1.5
    return scene, uav, gu


@pytest.mark.parametrize(
    "shadowing, vegetation, ground_reflection", list(itertools.product([False, True], repeat=3))
)
def test_world_equals_world_gain_db_bit_for_bit(city, shadowing, vegetation, ground_reflection):
    scene, uav, gu = city
    opts = dict(shadowing=shadowing, vegetation=vegetation, ground_reflection=ground_reflection)
    world = World(scene, 3.5e9, dataclasses.replace(KNIFE_EDGE, **opts))
    opts["options"] = KNIFE_EDGE  # the shortcuts: single switches override the options given
    old = world_gain_db(scene, uav, gu, frequency_hz=3.5e9, **opts)
    new = world.gain_db(uav, gu)
    assert new.dtype == old.dtype == np.float64
    assert new.tobytes() == old.tobytes()
    terms, ref = world.terms(uav, gu), world_channel(scene, uav, gu, frequency_hz=3.5e9, **opts)
    for name in TERMS:
        assert getattr(terms, name).tobytes() == getattr(ref, name).tobytes(), name
    # the switches do what they say
    assert (np.any(terms.shadow_db != 0)) == shadowing
    assert (np.any(terms.vegetation_db != 0)) == vegetation
    assert (np.any(terms.reflection_db != 0)) == ground_reflection


@pytest.mark.parametrize("ground_reflection", [False, True])
def test_without_shadowing_drops_only_the_shadowing_term(city, ground_reflection):
    scene, uav, gu = city
    world = World(scene, frequency_hz=2e9).with_options(ground_reflection=ground_reflection)
    free = world.without_shadowing()
    assert (free.options.shadowing, free.scene, free.params) == (False, world.scene, world.params)
    assert free.options == dataclasses.replace(world.options, shadowing=False)
    assert world.options.shadowing  # the original is unchanged
    terms = world.terms(uav, gu)
    assert terms.los.any() and not terms.los.all()  # both sigmas are exercised
    # the shadow-free gain is the full gain less its shadowing term, link by link
    np.testing.assert_allclose(free.gain_db(uav, gu), terms.gain_db - terms.shadow_db, rtol=0, atol=1e-9)
    # and that term is sigma(LoS flag) times the unit field of the user's position
    sigma = np.where(terms.los, 4.0, 6.0)
    assert np.array_equal(world.params.shadow_sigma_db(terms.los), sigma)
    np.testing.assert_allclose(terms.shadow_db, sigma * shadowing_field(scene, gu[:, :2]), atol=1e-6)


def test_from_config_reads_radio_and_channel_options(city):
    scene, uav, gu = city
    radio = Radio(frequency_hz=5.8e9, p_max_dbm=20.0)
    opts = ChannelOptions(
        shadowing=False,
        vegetation=True,
        ground_reflection=True,
        wall_reflections=False,
        diffraction="epstein",
    )
    world = World.from_config(scene, radio, opts)
    assert (world.frequency_hz, world.options) == (5.8e9, opts)
    other = World.from_config(scene, radio, ChannelOptions())
    assert (other.options.wall_reflections, other.options.diffraction) == (True, "utd")
    assert world.params == ChannelParams()
    ref = world_gain_db(
        scene, uav, gu, frequency_hz=5.8e9, options=KNIFE_EDGE, shadowing=False, ground_reflection=True
    )
    assert world.gain_db(uav, gu).tobytes() == ref.tobytes()
    custom = ChannelParams(sigma_los_db=2.0)
    assert World.from_config(scene, radio, opts, custom).params is custom


def test_world_is_a_channel_model_and_compares_by_identity():
    world = World(Scene())
    assert isinstance(world, ChannelModel)
    assert world != World(Scene()) and world == world
    assert hash(world) == hash(world)  # usable as a dict key without hashing the scene
    with pytest.raises(dataclasses.FrozenInstanceError):
        world.frequency_hz = 1e9
    assert World(Scene(), params=None).params == ChannelParams()


@pytest.mark.parametrize("bad", [0.0, -1e9, float("nan"), float("inf")])
def test_world_rejects_a_bad_frequency(bad):
    with pytest.raises(ValueError, match="frequency_hz"):
        World(Scene(), frequency_hz=bad)
    with pytest.raises(ValueError, match="frequency_hz"):
        world_channel(Scene(), [0, 0, 100.0], [0, 0, 0.0], frequency_hz=bad)


@pytest.mark.parametrize(
    "shadowing, ground_reflection, walls", list(itertools.product([False, True], repeat=3))
)
def test_rx_upper_bound_by_hand_and_holds(city, shadowing, ground_reflection, walls):
    scene, uav, gu = city
    radio = Radio()
    opts = ChannelOptions(shadowing=shadowing, ground_reflection=ground_reflection, wall_reflections=walls)
    low, high = np.array([0.0, 0.0, 250.0]), np.array([1000.0, 1000.0, 750.0])
    users = gu[:15]
    world = World.from_config(scene, radio, opts)
    bound = world.rx_upper_bound_dbm(users, radio.p_max_dbm, low, high)
    # by hand: P_max - FSPL(distance to the box) + max(sigma_LoS z, sigma_NLoS z) + 3.01 dB
    d_min = np.maximum(np.linalg.norm(users - np.clip(users, low, high), axis=-1), 1.0)
    expected = radio.p_max_dbm - free_space_path_loss_db(d_min, radio.frequency_hz)
    if shadowing:
        z = shadowing_field(scene, users[:, :2])
        expected = expected + np.maximum(4.0 * z, 6.0 * z)
    if ground_reflection:
        expected = expected + 10.0 * np.log10(2.0)
    if walls:  # at most 2 walls per building reflect a pair, each ray no stronger than free space
        base = 2.0 if ground_reflection else 1.0
        expected = expected + 10.0 * np.log10(1.0 + 2.0 * len(scene.buildings) / base)
    np.testing.assert_allclose(bound, expected, rtol=0, atol=1e-12)
    # no UAV position in the volume receives more than the bound
    rx = radio.p_max_dbm + world.gain_db(np.repeat(uav[:200], 15, axis=0), np.tile(users, (200, 1)))
    assert np.all(rx.reshape(200, 15) <= bound[None, :] + 1e-9)


def test_foliage_depth_takes_params_and_does_not_depend_on_them(city):
    scene, uav, gu = city
    ref = foliage_depth_m(scene, uav, gu)
    small = foliage_depth_m(scene, uav, gu, params=ChannelParams(chunk_pairs=64, workers=2))
    assert small.tobytes() == ref.tobytes()
    assert np.any(ref > 0)


def test_channel_params_build_from_a_params_mapping():
    p = build(
        ChannelParams, {"sigma_nlos_db": 8, "ground_material": [30.0, -0.4, 0.15, 1.30], "workers": None}
    )
    assert p.sigma_nlos_db == 8.0 and p.ground_material == (30.0, -0.4, 0.15, 1.30) and p.workers is None
    assert build(ChannelParams, to_dict(ChannelParams())) == ChannelParams()
    with pytest.raises(ConfigError, match="shadow_corr_m"):
        build(ChannelParams, {"shadow_corr_m": 0})
    with pytest.raises(ConfigError, match="unknown"):
        build(ChannelParams, {"sigma_db": 1.0})


@pytest.mark.parametrize(
    "bad",
    [
        {"sigma_los_db": -1.0},
        {"shadow_grid_m": 0.0},
        {"shadow_features": 0},
        {"chunk_pairs": 0},
        {"workers": 0},
        {"ground_material": (15.0, -0.1, 0.035)},
        {"ground_material": (0.0, 0.0, 0.0, 0.0)},
        {"ground_material": (15.0, -0.1, float("nan"), 1.63)},
    ],
)
def test_channel_params_validation(bad):
    with pytest.raises(ValueError):
        ChannelParams(**bad)


def test_every_channel_params_field_has_a_docstring():
    import ast
    import inspect

    from ckmtool.channel import params as module

    tree = ast.parse(inspect.getsource(module))
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "ChannelParams")
    documented = {
        stmt.target.id
        for stmt, nxt in zip(cls.body, cls.body[1:], strict=False)
        if isinstance(stmt, ast.AnnAssign)
        and isinstance(nxt, ast.Expr)
        and isinstance(nxt.value, ast.Constant)
    }
    assert documented == {f.name for f in dataclasses.fields(ChannelParams)}


def test_public_names_are_importable_from_the_package():
    import ckmtool.channel as channel
    import ckmtool.units as units

    missing = [name for name in channel.__all__ if not hasattr(channel, name)]
    assert missing == []
    assert channel.free_space_path_loss_db is units.free_space_path_loss_db
    assert channel.free_space_path_loss_db(100.0, 2e9) == pytest.approx(78.46, abs=0.01)


def test_the_default_world_is_the_pipelines_world(city):
    """``World(scene)``, ``world_gain_db`` and ``world_channel`` default to params.yaml's ``base.channel``
    (the world gen-data simulates), bit for bit; the knife-edge world is the named option."""
    import yaml

    from ckmtool.config import read_params_file, resolve

    scene, uav, gu = city
    raw = read_params_file(ROOT / "params.yaml")
    base, _ = resolve(raw, "gen_data")
    from_file = yaml.safe_load((ROOT / "params.yaml").read_text())["base"]["channel"]
    assert ChannelOptions() == base.channel == build(ChannelOptions, from_file)
    assert World(scene).options == base.channel and World(scene).params == base.channel_model
    pipeline = World.from_config(scene, base.radio, base.channel, base.channel_model)
    expected = pipeline.gain_db(uav[:400], gu[:400])
    assert World(scene).gain_db(uav[:400], gu[:400]).tobytes() == expected.tobytes()
    assert world_gain_db(scene, uav[:400], gu[:400]).tobytes() == expected.tobytes()
    assert world_channel(scene, uav[:400], gu[:400]).gain_db.tobytes() == expected.tobytes()
    knife = World(scene, options=KNIFE_EDGE).gain_db(uav[:400], gu[:400])
    assert np.any(knife != expected)  # the two worlds differ on this city
    with pytest.raises(ValueError, match="unknown channel switch"):
        world_gain_db(scene, uav[:1], gu[:1], walls=True)


def test_rx_upper_bound_with_double_wall_reflections_by_hand_and_holds(city):
    """With the two-wall rays: every ordered pair of the walls that can face an end (2 per box) adds
    at most free space at the nearest distance."""
    scene, uav, gu = city
    radio = Radio()
    opts = ChannelOptions(shadowing=False, double_wall_reflections=True)
    low, high = np.array([0.0, 0.0, 250.0]), np.array([1000.0, 1000.0, 750.0])
    users = gu[:15]
    world = World.from_config(scene, radio, opts)
    bound = world.rx_upper_bound_dbm(users, radio.p_max_dbm, low, high)
    d_min = np.maximum(np.linalg.norm(users - np.clip(users, low, high), axis=-1), 1.0)
    walls = 2.0 * len(scene.buildings)
    expected = (
        radio.p_max_dbm
        - free_space_path_loss_db(d_min, radio.frequency_hz)
        + 10.0 * np.log10(2.0)
        + 10.0 * np.log10(1.0 + (walls + walls**2) / 2.0)
    )
    np.testing.assert_allclose(bound, expected, rtol=0, atol=1e-12)
    rx = radio.p_max_dbm + world.gain_db(np.repeat(uav[:200], 15, axis=0), np.tile(users, (200, 1)))
    assert np.all(rx.reshape(200, 15) <= bound[None, :] + 1e-9)
