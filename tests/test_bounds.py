"""The candidate grid and the completion-time lower bound (ckmtool.bounds)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from ckmtool.bounds import (
    GRID_RX_CACHE_SIZE,
    _gain_db,
    _held_karp_paths_m,
    _level_thresholds_dbm,
    _region_distances_m,
    candidate_grid,
    grid_received_dbm,
    lower_bound,
    lower_bound_s,
    tour_bound,
    tour_bound_s,
)
from ckmtool.config import ChannelOptions, Radio
from ckmtool.env.core import default_scene, make_config
from ckmtool.evaluation import Layout, make_layouts, rollout
from ckmtool.kinematics import min_slots
from ckmtool.planners import OraclePlanner
from ckmtool.scene import Scene
from ckmtool.units import free_space_path_loss_db

FREE = ChannelOptions(shadowing=False, vegetation=False)


def _free_config(n_users: int):
    return make_config("oracle", scene=Scene(), n_users=n_users, channel_options=FREE)


# ------------------------------------------------------------------------------------ grid
def test_grid_received_power_is_one_world_call_per_layout_kept_for_the_next_reader(monkeypatch):
    """The bound and the tour planner read one layout's grid: the second reader gets the same
    (read-only) arrays without a world call; other users, another grid or another world are computed."""
    cfg = _free_config(2)
    calls = []
    cls = type(cfg.world)
    original = cls.gain_db

    def counted(self, uav_m, gu_m):
        calls.append(len(uav_m))
        return original(self, uav_m, gu_m)

    monkeypatch.setattr(cls, "gain_db", counted)
    users = np.array([[300.0, 400.0, 0.0], [800.0, 100.0, 20.0]])
    pts, cell, rx = grid_received_dbm(cfg, users, 100.0, altitude_step_m=250.0)
    np.testing.assert_array_equal(pts, candidate_grid(cfg, 100.0, altitude_step_m=250.0)[0])
    np.testing.assert_allclose(rx, cfg.radio.p_max_dbm + _gain_db(cfg, pts, users))
    assert not rx.flags.writeable and len(calls) == 2  # one for the grid, one for the check above
    again = grid_received_dbm(cfg, users.copy(), 100.0, altitude_step_m=250.0)
    assert again[2] is rx and len(calls) == 2
    grid_received_dbm(cfg, users + 1.0, 100.0, altitude_step_m=250.0)
    grid_received_dbm(cfg, users, 50.0, altitude_step_m=250.0)
    assert len(calls) == 4
    for k in range(GRID_RX_CACHE_SIZE):  # older layouts leave the cache
        grid_received_dbm(cfg, users + 2.0 + k, 100.0, altitude_step_m=250.0)
    grid_received_dbm(cfg, users, 100.0, altitude_step_m=250.0)
    assert len(calls) == 5 + GRID_RX_CACHE_SIZE
    other = _free_config(2)  # another world model object
    assert grid_received_dbm(other, users, 100.0, altitude_step_m=250.0)[2] is not rx
    assert len(calls) == 6 + GRID_RX_CACHE_SIZE


def test_candidate_grid_by_level_count_or_by_altitude_step():
    cfg = _free_config(1)  # x, y in [0, 1000], altitude in [250, 750]
    pts, cell = candidate_grid(cfg, 250.0, n_altitudes=3)
    assert pts.shape == (5 * 5 * 3, 3)
    np.testing.assert_array_equal(cell, [250.0, 250.0, 250.0])
    np.testing.assert_array_equal(np.unique(pts[:, 2]), [250.0, 500.0, 750.0])
    assert len(np.unique(candidate_grid(cfg, 250.0, n_altitudes=1)[0][:, 2])) == 2  # at least 2 levels
    pts, cell = candidate_grid(cfg, 500.0, altitude_step_m=100.0)
    assert pts.shape == (3 * 3 * 6, 3) and cell[2] == 100.0
    np.testing.assert_array_equal(pts.min(axis=0), cfg.low_m)
    np.testing.assert_array_equal(pts.max(axis=0), cfg.high_m)
    with pytest.raises(ValueError, match="exactly one"):
        candidate_grid(cfg, 250.0)
    with pytest.raises(ValueError, match="exactly one"):
        candidate_grid(cfg, 250.0, n_altitudes=3, altitude_step_m=100.0)


def test_radio_bits_per_slot_is_shannon():
    r = Radio()
    rx_w = np.array([1e-10, 1e-9])
    np.testing.assert_array_equal(
        r.bits_per_slot(rx_w, 2.0), r.bandwidth_hz * np.log2(1.0 + rx_w / r.noise_w) * 2.0
    )
    assert r.bits_per_slot(0.0, 1.0) == 0.0


# ------------------------------------------------------------------------------------ lower bound
def _service_slots(distance_m: float) -> int:
    r = Radio()
    rx_dbm = r.p_max_dbm - float(free_space_path_loss_db(distance_m, r.frequency_hz))
    rate = r.bandwidth_hz * math.log2(1 + 10 ** ((rx_dbm - r.noise_dbm) / 10))
    return max(1, math.ceil(r.payload_bits / rate))


def test_bound_of_a_user_below_home_is_its_service_time():
    cfg = _free_config(1)
    b = lower_bound(cfg, [[0.0, 0.0, 0.0]])
    # free space, 250 m below home: -60.4 dBm at P_max -> 14.5 Mbit/s -> 2 slots, no flight at all
    assert b.distance_m[0] == 0.0
    assert b.service_slots[0] == _service_slots(250.0) == 2
    assert b.time_s == 2.0
    # a user the UAV can almost touch (within 4.6 m: one slot delivers 26 Mbit) still costs one slot
    assert lower_bound_s(cfg, [[0.0, 0.0, 248.0]]) == 1.0


def test_bound_of_a_far_user_adds_the_flight_out_and_back():
    cfg = _free_config(1)
    b = lower_bound(cfg, [[1000.0, 1000.0, 0.0]])
    d = b.distance_m[0]
    assert 0 < d < math.dist((0, 0, 250), (1000, 1000, 0))  # coverage reaches ~750 m from the user
    t1 = max(1, min_slots(d))
    t2 = t1 + int(b.service_slots[0]) - 1
    assert b.time_s == t2 + min_slots(d - cfg.home_radius_m, start_slot=t2)


def test_bound_never_above_the_oracle_planner():
    scene = default_scene()
    cfg = make_config("oracle", scene=scene)
    layouts = make_layouts(scene, 10, 77, n_users=15)
    eps, _ = rollout(OraclePlanner(), cfg, layouts, batch=10)
    bounds = np.array(
        [lower_bound_s(cfg, lay.true_m, spacing_m=50.0, altitude_step_m=100.0) for lay in layouts]
    )
    ok = eps.success.to_numpy()
    assert ok.sum() >= 9
    assert np.all(bounds[ok] <= eps.flight_time_s.to_numpy()[ok])
    assert np.all(bounds >= 2.0)  # at least one service time
    fine = np.array([lower_bound_s(cfg, lay.true_m) for lay in layouts[:2]])  # the default grid
    assert np.all(fine[ok[:2]] <= eps.flight_time_s.to_numpy()[:2][ok[:2]])


# ------------------------------------------------------------------------------------ tour bound
def _small_regions_config(n_users: int):
    # P_min -62 dBm in free space: a ground user is covered only within ~340 m slant range, so at
    # the UAV's altitudes (>= 250 m) its region is a cap of a few hundred metres across
    return make_config(
        "oracle", scene=Scene(), n_users=n_users, channel_options=FREE, radio=Radio(p_min_dbm=-62.0)
    )


def test_held_karp_is_the_best_order_of_the_clamped_chain():
    rng = np.random.default_rng(3)
    n = 6
    start = rng.uniform(0, 500, n)
    between = rng.uniform(0, 400, (n, n))
    between = np.minimum(between, between.T)
    np.fill_diagonal(between, 0.0)
    paths = _held_karp_paths_m(start, between)
    brute = np.full(n, np.inf)
    for order in itertools.permutations(range(n)):
        length = start[order[0]]
        for a, b in itertools.pairwise(order):
            length = max(start[b], length + between[a, b])
        brute[order[-1]] = min(brute[order[-1]], length)
    np.testing.assert_allclose(paths, brute)


def test_region_distances_are_the_box_to_box_distances_of_the_grid():
    rng = np.random.default_rng(5)
    shape, cell = (7, 6, 4), np.array([10.0, 20.0, 30.0])
    covered = rng.random((np.prod(shape), 3)) < 0.04
    got = _region_distances_m(covered, shape, cell)
    idx = np.stack(np.meshgrid(*map(np.arange, shape), indexing="ij"), axis=-1).reshape(-1, 3)
    for i in range(3):
        for j in range(3):
            gi, gj = idx[covered[:, i]], idx[covered[:, j]]
            gap = np.maximum(np.abs(gi[:, None] - gj[None]) - 2, 0) * cell  # boxes g +- cell
            want = 0.0 if i == j else np.linalg.norm(gap, axis=2).min()
            assert got[i, j] == pytest.approx(want)


def test_tour_bound_of_one_user_is_its_level_bound():
    for cfg, user in (
        (_free_config(1), [1000.0, 1000.0, 0.0]),
        (_small_regions_config(1), [700.0, 300.0, 0.0]),
    ):
        t = tour_bound(cfg, [user])
        assert t.time_s == tour_bound_s(cfg, [user]) == max(t.level_slots[0], lower_bound_s(cfg, [user]))
        assert t.refined[0] and t.distance_m[0] >= t.per_user.distance_m[0]
        assert t.path_m[0] == t.distance_m[0]
        assert t.tour_m == 2 * t.distance_m[0] - cfg.home_radius_m


def test_service_levels_by_hand():
    # 26 Mbit in m slots of 1 MHz: 26/m bit/s/Hz, SNR 2^(26/m) - 1 over the -104 dBm noise
    rho = _level_thresholds_dbm(_free_config(1))
    np.testing.assert_allclose(rho, [-104 + 78.2678, -104 + 39.1329, -70.0], atol=1e-3)  # m=3: -77.9, floored


def _analytic_config(n_users: int):
    bare = ChannelOptions(shadowing=False, vegetation=False, ground_reflection=False, wall_reflections=False)
    return make_config("oracle", scene=Scene(), n_users=n_users, channel_options=bare)


def test_refined_level_distances_of_a_free_space_user_are_within_a_fine_cell():
    # free space only: rx >= thr within the slant range r of the user; the user at (1000, 1000, 0) is
    # below the lowest altitude (250 m), so the nearest point of the set is on the disk of radius
    # sqrt(r^2 - 250^2) around (1000, 1000, 250): D = 1414.2 - sqrt(r^2 - 250^2)
    cfg = _analytic_config(1)
    user = [1000.0, 1000.0, 0.0]
    t = tour_bound(cfg, [user])
    r = cfg.radio
    fspl_at_1m = float(free_space_path_loss_db(1.0, r.frequency_hz))
    for m, thr in enumerate(_level_thresholds_dbm(cfg)):
        reach = 10 ** ((r.p_max_dbm - thr - fspl_at_1m) / 20)
        want = math.hypot(1000, 1000) - math.sqrt(reach**2 - 250**2) if reach > 250 else np.inf
        got = t.level_distance_m[0, m]
        if not np.isfinite(want):
            assert not np.isfinite(got)
            continue
        fine_cell = math.hypot(25 / 4, 25 / 4, 50 / 4)
        assert want - fine_cell - 1e-6 <= got <= want + 1e-6, (m, got, want)
    assert t.distance_m[0] >= t.per_user.distance_m[0]  # never below the coarse grid's distance
    # the level bound: min over m of max(m slots at the region's distance, out to level m and back)
    kin, radius = cfg.kinematics, cfg.home_radius_m

    def out_back(d, slots):
        s = max(1, min_slots(d)) + slots - 1
        return s + min_slots(d - radius, start_slot=s)

    d = t.level_distance_m[0]
    m0 = int(t.per_user.service_slots[0])
    hand = min(
        max(out_back(d[-1], m), out_back(d[m - 1], 1)) for m in range(m0, len(d) + 1) if np.isfinite(d[m - 1])
    )
    assert t.level_slots[0] == hand and t.time_s == max(hand, t.per_user.time_s / kin.slot_s)


def test_tour_bound_of_collinear_users_is_out_and_back_to_the_farthest():
    cfg = _small_regions_config(3)
    users = [[300.0, 0.0, 0.0], [600.0, 0.0, 0.0], [900.0, 0.0, 0.0]]
    t = tour_bound(cfg, users)
    far = t.per_user.distance_m.max()
    assert far == t.per_user.distance_m[2] > t.per_user.distance_m[1] > t.per_user.distance_m[0]
    # the out-and-back flight to the farthest region passes the others: the bound is that flight
    assert t.time_s == lower_bound_s(cfg, users) == lower_bound(cfg, users[2:]).time_s
    far = t.distance_m.max()  # the refined distance (never below the coarse one)
    assert far == t.distance_m[2] >= t.per_user.distance_m[2]
    assert t.path_m[2] == pytest.approx(far)  # reaching the far region last costs nothing more
    # set-to-set legs are loose: the middle region touches both others, so far -> middle -> near
    # costs no more than reaching the far one, and the chain ending near home is shorter than 2 far
    assert t.set_distance_m[0, 1] == t.set_distance_m[1, 2] == 0.0 < t.set_distance_m[0, 2]
    assert t.tour_m < 2 * far - cfg.home_radius_m


def test_tour_bound_does_not_double_count_nested_or_overlapping_regions():
    cfg = _small_regions_config(2)
    nested = [[500.0, 500.0, 0.0], [500.0, 500.0, 60.0]]  # the higher user's region holds the lower's
    overlap = [[500.0, 500.0, 0.0], [560.0, 500.0, 0.0]]
    for users in (nested, overlap):
        t = tour_bound(cfg, users)
        assert t.set_distance_m[0, 1] == t.set_distance_m[1, 0] == 0.0
        assert t.per_user.time_s == max(lower_bound_s(cfg, [u]) for u in users)
        # the chain adds nothing: the bound is the per-user one with its service levels
        assert t.time_s == max(t.per_user.time_s, t.level_slots.max() * cfg.kinematics.slot_s)
        np.testing.assert_array_equal(t.path_m, t.distance_m.max())
    same = tour_bound(cfg, [nested[0], nested[0]])
    assert same.time_s == tour_bound_s(cfg, nested[:1])


def test_tour_bound_of_two_far_apart_users_adds_the_leg_between_them():
    cfg = _small_regions_config(2)
    users = [[1000.0, 0.0, 0.0], [0.0, 1000.0, 0.0]]  # opposite corners, far from each other
    t = tour_bound(cfg, users)
    d, gap, radius = t.distance_m, t.set_distance_m[0, 1], cfg.home_radius_m
    assert d[0] == d[1] and gap > 0
    # the true regions at the lowest altitude, sampled every 5 m: the grid's leg is never longer
    xy = np.stack(np.meshgrid(np.arange(0, 1001, 5.0), np.arange(0, 1001, 5.0)), axis=-1).reshape(-1, 2)
    pts = np.column_stack([xy, np.full(len(xy), cfg.low_m[2])])
    ok = cfg.radio.p_max_dbm + _gain_db(cfg, pts, np.asarray(users)) >= cfg.radio.p_min_dbm
    sampled = np.linalg.norm(pts[ok[:, 0]][:, None] - pts[ok[:, 1]][None], axis=2).min()
    assert sampled - 4 * 25.0 <= gap <= sampled  # the grid inflation gives away at most 2 cells per side
    assert t.tour_m == pytest.approx(2 * d[0] + gap - radius)
    out = min_slots(d[0] + gap)
    assert t.time_s == max(out + min_slots(d[1] - radius, start_slot=out), t.level_slots.max())
    assert t.time_s > lower_bound_s(cfg, users) + 10.0  # the per-user bound flies to one corner only
    # and the planner, which flies the tour, still needs longer
    eps, _ = rollout(OraclePlanner(), cfg, [Layout(0, np.asarray(users), np.zeros((2, 3)))], batch=1)
    assert eps.success[0] and t.time_s <= eps.flight_time_s[0]


def test_tour_bound_never_above_the_oracle_planner():
    scene = default_scene()
    for radio in (Radio(), Radio(p_min_dbm=-64.0)):  # the default regions and smaller ones
        cfg = make_config("oracle", scene=scene, radio=radio)
        layouts = make_layouts(scene, 4, 77, n_users=15)
        eps, _ = rollout(OraclePlanner(), cfg, layouts, batch=4)
        ok = eps.success.to_numpy()
        assert ok.sum() >= 3
        for lay, flown, success in zip(layouts, eps.flight_time_s.to_numpy(), ok, strict=True):
            t = tour_bound(cfg, lay.true_m, spacing_m=50.0, altitude_step_m=100.0)
            assert (
                t.time_s
                >= t.per_user.time_s
                == lower_bound_s(cfg, lay.true_m, spacing_m=50.0, altitude_step_m=100.0)
            )
            if success:
                assert t.time_s <= flown


def test_evaluate_bounds_only_the_first_bound_layouts():
    """``evaluate.bound_layouts``: the first N layouts of each city get both bounds (as tour_bound
    gives them), the others NaN; 0 bounds every layout."""
    from types import SimpleNamespace

    from ckmtool.bounds import tour_bound
    from ckmtool.env.core import make_config
    from ckmtool.evaluation import make_layouts
    from ckmtool.pipeline.evaluate import _lower_bounds

    cfg = make_config(knowledge="oracle")
    lays = make_layouts(cfg.scene, 3, 7, n_users=4)
    job = SimpleNamespace(env_kwargs={"truth": "world", "n_users": 4})
    scenes = {"original": cfg.scene}
    some = _lower_bounds([job], {"original": lays}, scenes, None, 2)["original"]
    every = _lower_bounds([job], {"original": lays}, scenes, None, 0)["original"]
    for lay in lays[:2]:
        tb = tour_bound(make_config(knowledge="oracle", n_users=4), lay.true_m)
        assert some[lay.seed] == every[lay.seed] == (tb.per_user.time_s, tb.time_s)
    assert np.isnan(some[lays[2].seed]).all() and np.isfinite(every[lays[2].seed]).all()


def test_column_chain_of_two_opposite_users_is_within_a_cell_per_leg_of_the_true_chain():
    """Free space, P_min -62 dBm: each region is the cap within 300 m slant range of its user; at the
    lowest altitude (250 m) a disk of radius sqrt(300^2 - 250^2) = 166 m, smaller higher up. The true
    shortest closed chain home -> A -> B -> home radius over points of the two disks (sampled every
    degree) bounds the column chain from above; three legs give away at most a cell diagonal each."""
    from ckmtool.bounds import _column_chains_m, _coverage

    bare = ChannelOptions(shadowing=False, vegetation=False, ground_reflection=False, wall_reflections=False)
    cfg = make_config("oracle", scene=Scene(), n_users=2, channel_options=bare, radio=Radio(p_min_dbm=-62.0))
    users = np.array([[900.0, 100.0, 0.0], [100.0, 900.0, 0.0]])
    pts, cell, _, covered, _ = _coverage(cfg, users, 25.0, 50.0)
    shape = tuple(len(np.unique(pts[:, d])) for d in range(3))
    (length,) = _column_chains_m(cfg, covered, shape, cell, [0, 1])
    r = cfg.radio
    reach = 10 ** ((r.p_max_dbm - r.p_min_dbm - float(free_space_path_loss_db(1.0, r.frequency_hz))) / 20)
    radius = math.sqrt(reach**2 - 250.0**2)
    assert 160 < radius < 170
    ang = np.radians(np.arange(360))
    ring = radius * np.column_stack([np.cos(ang), np.sin(ang)])
    a, b = users[0, :2] + ring, users[1, :2] + ring
    true = (
        np.linalg.norm(a, axis=1)[:, None]
        + np.linalg.norm(a[:, None] - b[None], axis=2)
        + np.linalg.norm(b, axis=1)[None, :]
    ).min() - cfg.home_radius_m
    assert true - 3 * math.hypot(25.0, 25.0) <= length <= true + 1e-6
    # tour_bound's chain also keeps each first and last leg at least the user's refined distance
    t = tour_bound(cfg, users)
    assert t.chain_m >= length and t.time_s >= min_slots(t.chain_m)
