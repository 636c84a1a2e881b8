"""The pruned ray searches of the polygon world (``ckmtool.channel._polygon_direct.wall_rays``,
``ckmtool.channel._polygon_edges.edge_power``) against the exhaustive ones, which examine every wall
and edge of the city: on random turned cities and imported scenes, with users and UAVs at many
heights (the UAV below the user too)."""

import pickle
from pathlib import Path

import numpy as np
import pytest
from polygon_support import block_city, turned_city

from ckmtool import horizon
from ckmtool.channel import World, _kernel
from ckmtool.channel.params import ChannelOptions
from ckmtool.scene_import import import_scene

DATA = Path(__file__).parent / "data"
F_HZ = 3.5e9
WALLS = ChannelOptions(diffraction="deygout", wall_reflections=True, ground_reflection=True, shadowing=False)


def _scene(name):
    if name == "geojson":
        return import_scene(str(DATA / "footprints.geojson"), crs="metres")[0]
    if name == "canyon":
        return import_scene(str(DATA / "sionna_simple_street_canyon" / "simple_street_canyon.xml"))[0]
    if name == "blocks":
        return block_city()
    return turned_city(int(name), seed=int(name) % 7)


def _pairs(scene, n, seed=0):
    """UAVs at 2-400 m and users at 1.5-60 m (half at street level) over the scene, outside buildings."""
    rng = np.random.default_rng(seed)
    lx, ly, _ = scene.size_m
    uav = np.column_stack([rng.uniform(0, lx, n), rng.uniform(0, ly, n), rng.uniform(2, 400, n)])
    gu = scene.sample_ground_users(n, rng, height_m=(1.5, 60.0))
    gu[: n // 2, 2] = 1.5
    keep = ~scene.inside_building(uav)
    return uav[keep], gu[keep]


def _both(monkeypatch, world, uav, gu):
    pruned = world.terms(uav, gu)
    monkeypatch.setattr(_kernel, "_EXHAUSTIVE", True)
    full = world.terms(uav, gu)
    monkeypatch.setattr(_kernel, "_EXHAUSTIVE", False)
    return pruned, full


@pytest.mark.parametrize("name", ["60", "400", "geojson", "canyon"])
def test_wall_rays_of_the_pruned_search_are_those_of_every_wall(monkeypatch, name):
    """Bit for bit: the reach pruning leaves out only walls whose specular point is above the roof,
    and the rays of a pair come in the order of the walls."""
    scene = _scene(name)
    assert not scene.is_boxes
    uav, gu = _pairs(scene, 3000 if name in ("geojson", "canyon") else 1500)
    world = World(scene, F_HZ, options=WALLS)
    pruned, full = _both(monkeypatch, world, uav, gu)
    no_walls = world.with_options(wall_reflections=False).terms(uav, gu)
    has = full.reflection_db != no_walls.reflection_db
    assert has.sum() > 50  # many pairs have a wall ray: the comparison means something
    np.testing.assert_array_equal(pruned.reflection_db, full.reflection_db)
    np.testing.assert_array_equal(pruned.gain_db, full.gain_db)


@pytest.mark.parametrize("name", ["60", "400", "geojson", "canyon", "blocks"])
def test_double_wall_rays_of_the_pruned_search_are_those_of_every_pair_of_walls(monkeypatch, name):
    """Bit for bit: the reach of both specular points (``double_reach_m``, each wall's own roof)
    leaves out only pairs of walls whose rays have a point above a roof, and the lower end's horizon
    only second walls it hides (engaged on the dense block city: it keeps a few of its buildings)."""
    scene = _scene(name)
    uav, gu = _pairs(scene, 3000 if name in ("geojson", "canyon") else 600, seed=1)
    world = World(scene, F_HZ, options=WALLS).with_options(double_wall_reflections=True)
    pruned, full = _both(monkeypatch, world, uav, gu)
    single = world.with_options(double_wall_reflections=False).terms(uav, gu)
    has = (full.reflection_db != single.reflection_db).sum()  # NLoS pairs with such a ray
    assert has >= (3 if name == "geojson" else 10), has
    np.testing.assert_array_equal(pruned.reflection_db, full.reflection_db)
    if name == "blocks":
        n_kept = _kernel._model_for(scene, F_HZ, world.params, False).horizons().arrays[2]
        kept = n_kept[n_kept >= 0]
        assert len(kept) > 50 and np.median(kept) < scene.n_buildings / 4, kept


def _edge_powers(scene, uav, gu, rows, exhaustive, rtol):
    from ckmtool.channel import _polygon_edges

    model = _kernel._model_for(scene, F_HZ, World(scene, F_HZ).params, True)
    # one horizon per lower end, shared by the rows that have it
    lows = np.where((gu[rows, 2] <= uav[rows, 2])[:, None], gu[rows], uav[rows])
    lows, slots = np.unique(lows, axis=0, return_inverse=True)
    arrays = horizon.horizon_arrays(len(lows), len(model.polygons))
    verts = model.verts64
    index = model.polygon_index
    _polygon_edges.horizons(lows, np.arange(len(lows)), verts, model.offsets, model.polygons, *index, *arrays)
    return _polygon_edges.edge_power(
        uav,
        gu,
        rows,
        model.verts64,
        model.offsets,
        model.polygons,
        *model.polygon_index,
        *model.height_tiers,
        2.0 * np.pi / model.lam,
        model.wall_etas,
        _kernel.EDGE_MIN_POWER,
        exhaustive,
        slots.ravel(),
        *arrays,
        rtol,
    )


@pytest.mark.parametrize("name", ["60", "400", "geojson", "canyon"])
def test_utd_rays_left_out_by_the_pruned_search_are_blocked(name):
    """Traced to the last, the pruned search finds the clear single-edge rays of every edge (the
    buildings the horizon hides have only blocked rays); with the trace's stop rule (``rtol`` =
    1 %) both searches are within 1 % of that full sum (0.043 dB), and agree on most pairs."""
    scene = _scene(name)
    uav, gu = _pairs(scene, 3000 if name in ("geojson", "canyon") else 1500, seed=1)
    los = World(scene, F_HZ, options=WALLS).terms(uav, gu).los
    rows = np.flatnonzero(~los)
    assert len(rows) > 100
    full = _edge_powers(scene, uav, gu, rows, True, -np.inf)
    assert (full > 0).mean() > 0.3  # many NLoS pairs have a clear single-edge ray
    pruned_full = _edge_powers(scene, uav, gu, rows, False, -np.inf)
    np.testing.assert_allclose(pruned_full, full, rtol=1e-12, atol=0)
    pruned = _edge_powers(scene, uav, gu, rows, False, 0.01)
    old = _edge_powers(scene, uav, gu, rows, True, 0.01)
    for got in (pruned, old):
        assert np.all(got <= full * (1 + 1e-12))
        assert np.all(full <= got * 1.01 * (1 + 1e-12))
    assert np.mean(pruned == old) > 0.5


def test_utd_power_of_a_pair_does_not_depend_on_the_pairs_before_it():
    """One street-level user against many UAVs (the horizon is built once and reused) gets, pair by
    pair, what each pair gets alone."""
    scene = _scene("400")
    rng = np.random.default_rng(5)
    n = 200
    uav = np.column_stack([rng.uniform(0, 1000, (n, 2)), rng.uniform(30, 300, n)])
    gu = np.tile(scene.sample_ground_users(1, rng, height_m=(1.5, 1.5)), (n, 1))
    rows = np.arange(n)
    together = _edge_powers(scene, uav, gu, rows, False, 0.01)
    alone = np.array(
        [_edge_powers(scene, uav[i : i + 1], gu[i : i + 1], rows[:1], False, 0.01)[0] for i in rows]
    )
    assert (together > 0).sum() > 10
    np.testing.assert_array_equal(together, alone)


def test_pairs_sharing_their_lower_end_give_the_same_powers_in_any_order():
    """The UTD search visits the pairs by their lower end (so that those sharing one share its
    horizon) and returns them in the caller's order: each user against many UAV positions, in a
    shuffled order, gives each pair what it gets alone."""
    scene = _scene("400")
    rng = np.random.default_rng(3)
    lx, ly, _ = scene.size_m
    users = scene.sample_ground_users(12, rng, height_m=(1.5, 1.5))
    gu = np.repeat(users, 15, axis=0)
    uav = np.column_stack(
        [rng.uniform(0, lx, len(gu)), rng.uniform(0, ly, len(gu)), rng.uniform(250, 400, len(gu))]
    )
    perm = rng.permutation(len(gu))
    world = World(scene, F_HZ)
    together = world.terms(uav[perm], gu[perm]).gain_db
    alone = np.array([world.terms(uav[i], gu[i]).gain_db[0] for i in perm])
    np.testing.assert_array_equal(together, alone)


def test_horizons_kept_across_calls_give_what_a_fresh_world_gives(monkeypatch):
    """A mission asks for the same users call after call: the horizons kept from earlier calls (and
    a cache too small for one call, which starts afresh mid-call) give bit for bit what a world that
    sweeps every horizon anew gives."""

    scene = _scene("400")
    rng = np.random.default_rng(11)
    users = scene.sample_ground_users(40, rng, height_m=(1.5, 1.5))
    calls = []
    for _ in range(4):
        uav = np.column_stack([rng.uniform(0, 1000, (40, 2)), rng.uniform(30, 300, 40)])
        calls.append((uav, users[rng.permutation(40)]))
    # a copy of the scene per call: a world of its own, no horizon kept
    fresh = [World(pickle.loads(pickle.dumps(scene)), F_HZ).terms(u, g) for u, g in calls]
    monkeypatch.setattr(horizon.HorizonCache, "capacity", 16)
    world = World(scene, F_HZ)
    for (uav, gu), want in zip(calls, fresh, strict=True):
        got = world.terms(uav, gu)
        np.testing.assert_array_equal(got.gain_db, want.gain_db)
    assert (~want.los).sum() > 10
