"""Hand values of the world model's optional physics (project issue 14): wall reflections (image
method, Fresnel coefficient of concrete) and Deygout's multiple-edge diffraction. The defaults
(no wall rays, the Epstein-Peterson sum) are checked against the same hand values."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ckmtool.channel import KNIFE_EDGE, World, knife_edge_loss_db
from ckmtool.scene import Scene
from ckmtool.units import wavelength_m

F_HZ = 2e9
LAM = wavelength_m(F_HZ)
SIZE = (1000.0, 1000.0, 750.0)


def _world(buildings, params=None, **switches):
    """The knife-edge world without its random terms, ``switches`` on top (the hand values' world)."""
    options = replace(KNIFE_EDGE, shadowing=False, vegetation=False, **switches)
    return World(Scene(buildings=buildings, size_m=SIZE, seed=0), F_HZ, options, params)


def _concrete_gamma2(sin_psi: float) -> float:
    """|Gamma|^2 of concrete at 2 GHz by hand: ITU-R P.2040-3 Table 3 (a, b, c, d) = (5.24, 0, 0.0462,
    0.7822), eta = 5.24 - j 17.98 sigma / f_GHz with sigma = 0.0462 * 2^0.7822; TE/TM Fresnel, averaged."""
    eta = 5.24 - 1j * 17.98 * 0.0462 * 2.0**0.7822 / 2.0
    cos2 = 1.0 - sin_psi**2
    root = np.sqrt(eta - cos2)
    te = (sin_psi - root) / (sin_psi + root)
    tm = (eta * sin_psi - root) / (eta * sin_psi + root)
    return 0.5 * (abs(te) ** 2 + abs(tm) ** 2)


# One wall: building x in [100, 200]; both ends on its -x side.
WALL = [[100.0, 0.0, 200.0, 100.0, 50.0]]
UAV, GU = np.array([[50.0, 20.0, 30.0]]), np.array([[50.0, 80.0, 10.0]])


def test_single_wall_image_point_and_fresnel():
    # image of the user in x = 100: (150, 80, 10); the line UAV -> image meets the wall at t = 50/100,
    # i.e. at (100, 50, 20): inside the wall (y in [0, 100], z in [0, 50])
    d = np.sqrt(60.0**2 + 20.0**2)  # direct ray, clear of the building (50 m away)
    d_r = np.sqrt(100.0**2 + 60.0**2 + 20.0**2)  # |UAV - image| = 118.32 m
    gamma2 = _concrete_gamma2(100.0 / d_r)  # grazing angle: sin psi = (du + dg) / d_r
    assert gamma2 == pytest.approx(0.1585, abs=5e-4)  # by hand: |TE|^2 = 0.2052, |TM|^2 = 0.1118
    expected = 10 * np.log10(1 + gamma2 * (d / d_r) ** 2)
    t = _world(WALL, wall_reflections=True).terms(UAV, GU)
    assert t.los[0] and t.diffraction_db[0] == 0
    assert t.reflection_db[0] == pytest.approx(expected, abs=1e-6)
    assert t.gain_db[0] == pytest.approx(-t.fspl_db[0] + expected, abs=1e-9)
    default = _world(WALL).terms(UAV, GU)
    assert default.reflection_db[0] == 0 and default.gain_db[0] == pytest.approx(-default.fspl_db[0])


def test_wall_ray_blocked_or_missing():
    # a box between the UAV and the specular point (100, 50, 20) blocks the first leg
    blocker = [60.0, 30.0, 80.0, 40.0, 40.0]
    assert _world([*WALL, blocker], wall_reflections=True).terms(UAV, GU).reflection_db[0] == 0
    # a user behind the wall's plane (x > 100) has no ray off that wall
    t = _world(WALL, wall_reflections=True).terms(UAV, np.array([[250.0, 80.0, 10.0]]))
    assert t.reflection_db[0] == 0
    # a wall lower than the specular point (z = 20 m) reflects nothing
    assert (
        _world([[100.0, 0.0, 200.0, 100.0, 15.0]], wall_reflections=True).terms(UAV, GU).reflection_db[0] == 0
    )


# Two roof edges across a path along x at y = 500 (the buildings span y = 0..1000: their side edges
# are 500 m away and let no power through).
TWO = [[300.0, 0.0, 310.0, 1000.0, 15.0], [600.0, 0.0, 610.0, 1000.0, 13.0]]
A, B = np.array([[0.0, 500.0, 10.0]]), np.array([[1000.0, 500.0, 10.0]])


def _v(h, t, dist):
    return h * np.sqrt(2.0 / (LAM * dist * t * (1 - t)))


def test_two_edges_epstein_and_deygout():
    dist = 1000.0
    # each roof referred to the terminal line (z = 10 m): the end of the crossing with the larger v
    v1 = _v(5.0, 0.30, dist)  # x = 300 (t(1 - t) = 0.21 < 0.2139 at x = 310)
    v2 = _v(3.0, 0.61, dist)  # x = 610
    epstein = knife_edge_loss_db(v1) + knife_edge_loss_db(v2)
    assert _world(TWO).terms(A, B).diffraction_db[0] == pytest.approx(epstein, abs=0.05)
    # Deygout: v1 > v2, so the main edge is P = (300, 500, 15); building 2 referred to P -> B
    assert v1 > v2
    d_sub = np.hypot(700.0, 5.0)
    z_line = lambda x: 15.0 - 5.0 * (x - 300.0) / 700.0  # noqa: E731
    v2_sub = max(_v(13.0 - z_line(x), (x - 300.0) / 700.0, d_sub) for x in (600.0, 610.0))
    deygout = knife_edge_loss_db(v1) + knife_edge_loss_db(v2_sub)
    got = _world(TWO, diffraction="deygout").terms(A, B).diffraction_db[0]
    assert got == pytest.approx(deygout, abs=0.05)
    assert got < epstein - 3  # seen from the main edge, the second roof obstructs far less


def test_deygout_single_building_equals_epstein():
    one = [[300.0, 0.0, 310.0, 1000.0, 15.0]]
    a = _world(one).terms(A, B).diffraction_db
    b = _world(one, diffraction="deygout").terms(A, B).diffraction_db
    np.testing.assert_array_equal(a, b)


def test_unknown_diffraction_refused():
    from ckmtool.config import ChannelOptions, ConfigError, build
    from ckmtool.errors import UserError

    with pytest.raises(UserError, match="diffraction must be one of"):
        _world(TWO, diffraction="bullington")
    with pytest.raises(UserError, match="channel.diffraction must be one of"):
        ChannelOptions(diffraction="bullington")
    with pytest.raises(ConfigError, match="diffraction must be one of"):
        build(ChannelOptions, {"diffraction": "bullington"})


def test_grid_walk_finds_the_same_blockers_as_the_plain_loop():
    # the legs' test walks a footprint grid (2-D DDA); it must agree with testing every building
    from ckmtool.channel import _reflections
    from ckmtool.scene import SceneParams

    scene = Scene.random(SceneParams(), np.random.default_rng(7))
    b = scene.buildings[np.argsort(-scene.buildings[:, 4], kind="stable")].astype(float)
    x0, y0, cell, nx, ny, start, items, top = _reflections.footprint_grid(b)
    grid = np.array([x0, y0, cell, nx, ny], float)
    rng = np.random.default_rng(8)
    n = 20_000
    p = np.column_stack([rng.uniform(-50, 1050, (n, 2)), rng.uniform(0, 300, n)])
    q = np.column_stack([rng.uniform(-50, 1050, (n, 2)), rng.uniform(0, 300, n)])
    q[: n // 4, :2] = p[: n // 4, :2] + rng.uniform(-60, 60, (n // 4, 2))  # short legs too
    q[n // 4 : n // 2, 0] = p[n // 4 : n // 2, 0]  # axis-parallel legs
    stamp = np.full(len(b), -1, np.int64)
    walk = np.array(
        [_reflections._blocked_grid(p[i], q[i], b, grid, start, items, top, stamp, i) for i in range(n)]
    )
    plain = np.array([_reflections._blocked(p[i], q[i], b) for i in range(n)])
    assert 0.05 < plain.mean() < 0.95  # both outcomes are exercised
    np.testing.assert_array_equal(walk, plain)
    # a ground-reflected ray: both legs p -> m -> q in one walk, m at z = 0 over the fraction f
    f = p[:, 2] / (p[:, 2] + q[:, 2])
    m = np.column_stack([p[:, :2] + f[:, None] * (q[:, :2] - p[:, :2]), np.zeros(n)])
    walk = np.array(
        [
            _reflections._blocked_path(p[i], m[i], q[i], f[i], b, grid, start, items, top, stamp, n + i)
            for i in range(n)
        ]
    )
    plain = np.array(
        [_reflections._blocked(p[i], m[i], b) or _reflections._blocked(m[i], q[i], b) for i in range(n)]
    )
    assert 0.05 < plain.mean() < 0.95
    np.testing.assert_array_equal(walk, plain)


# ------------------------------------------------------------------ UTD wedges of building corners
def test_utd_transition_reference_values():
    from ckmtool.channel.formulas import utd_transition

    # Kouyoumjian & Pathak (1974): F(0.3), F(1), F(5.5); F -> 1 + j / (2X) for large X
    got = utd_transition(np.array([0.3, 1.0, 5.5, 1e4 * (1 - 1e-9), 1e4 * (1 + 1e-9)]))
    np.testing.assert_allclose(got[:3], [0.5717 + 0.2730j, 0.8095 + 0.2322j, 0.9797 + 0.0828j], atol=1e-4)
    np.testing.assert_allclose(got[3:], 1.0 + 0.5j / 1e4, atol=1e-8)  # the two branches meet
    assert utd_transition(0.0) == 0


def _wedge_power(ki, ko, edge, n0, nn, s1, s2, eta, n=1.5):
    from ckmtool.channel.formulas import wedge_diffraction_power

    args = [np.asarray(v, float) for v in (ki, ko, edge, n0, nn)]
    return float(wedge_diffraction_power(*args, s1, s2, LAM, eta, n=n))


def test_half_plane_wedge_is_the_knife_edge():
    # a perfectly conducting half-plane (n = 2): the plane x = 0 below its edge, the z axis (face 0
    # towards -x, face n towards +x, n0 x edge = -y into the screen); ends d1 = 400 m and d2 = 50 m
    # away on the line y = -h, h below the edge: UTD (both polarisations) against P.526's J(v),
    # within 0.2 dB in the paraxial shadow (v <= 2); at h = 10 m (v = 5.5, 11 degrees off the
    # shadow boundary) the two differ by 0.66 dB, so that case is left out
    d1, d2 = 400.0, 50.0
    for h in (0.01, 0.5, 1.0, 3.0):
        a, g = np.array([-d1, -h, 0.0]), np.array([d2, -h, 0.0])
        s1, s2 = np.hypot(d1, h), np.hypot(d2, h)
        p = _wedge_power(-a / s1, g / s2, [0, 0, -1], [-1, 0, 0], [1, 0, 0], s1, s2, -1e9 + 0j, n=2.0)
        loss = -10 * np.log10(p * ((d1 + d2) / (s1 + s2)) ** 2)
        v = h * np.sqrt(2 * (d1 + d2) / (LAM * d1 * d2))
        assert loss == pytest.approx(float(knife_edge_loss_db(v)), abs=0.2), h


# ------------------------------------------------------------ single-edge UTD rays (diffraction: utd)
def test_compiled_wedge_matches_the_reference():
    from ckmtool import wedge
    from ckmtool.materials import ITU_P2040, complex_permittivity

    # random corners and roof edges, ends anywhere outside the wedge: the compiled power (Boersma's
    # Fresnel integral) equals the float64 reference (scipy's) within 0.01 dB, and the angle-only
    # bound that orders the search is never below it
    eta = complex_permittivity(ITU_P2040["concrete"][(1.0, 100.0)], F_HZ)
    rng = np.random.default_rng(3)
    k = 2 * np.pi / LAM
    for _ in range(500):
        sx, sy = rng.choice([-1.0, 1.0], 2)
        n0, nn = (np.array([sx, 0, 0.0]), np.array([0, sy, 0.0]))
        if rng.random() < 0.5:  # a roof edge
            n0, nn = np.array([0, 0, 1.0]), np.array([sx, 0, 0.0])
        edge = np.cross(n0, nn)
        ends = []
        while len(ends) < 2:
            x = rng.normal(0, 100, 3)
            if not (x @ n0 < 0 and x @ nn < 0):
                ends.append(x)
        a, g = ends
        s1, s2 = np.linalg.norm(a), np.linalg.norm(g)
        ki, ko = -a / s1, g / s2
        t = [tuple(map(float, v)) for v in (ki, ko, edge, n0, nn)]
        got = wedge.wedge_power(*t, s1, s2, k, eta, 1.5)
        ref = _wedge_power(ki, ko, edge, n0, nn, s1, s2, eta)
        assert 10 * np.log10(got / ref) == pytest.approx(0.0, abs=0.01)
        assert wedge.power_bound(*t, s1, s2, k, 1.5) >= got


# Sionna RT 2.2.0 (max depth 3, 10^6 rays, concrete, medium-dry ground), traced by
# `python tools/wedge_probe.py` on 2026-12-18: excess loss -gain - FSPL [dB] behind one
# 40 m x 60 m x 100 m building, UAV at (-200, 100, 150) m, users at 1.5 m.
PROBE_BUILDING = [[200.0, 200.0, 240.0, 260.0, 100.0]]
PROBE_USERS = [(240.1, 230), (240.5, 230), (242, 230), (245, 230), (250, 230), (260, 230), (280, 230)]
PROBE_USERS += [(300, 230), (400, 250), (300, 280)]
PROBE_SIONNA_DB = [84.0, 70.0, 57.9, 49.9, 43.9, 38.0, 32.2, 28.1, 22.0, 30.7]


def test_utd_world_agrees_with_sionna_round_a_corner():
    from ckmtool.channel import ChannelParams

    # from 0.1 m off the shadowed face (where the diffracted field vanishes) to the open shadow:
    # within 0.6 dB of the ray tracer (which also traces the edge rays' ground bounces, ~0.4 dB);
    # the knife edges stay at 44 dB next to the face
    gu = np.array([[x, y, 1.5] for x, y in PROBE_USERS])
    uav = np.repeat([[-200.0, 100.0, 150.0]], len(gu), axis=0)
    kw = dict(ground_reflection=True, wall_reflections=True, params=ChannelParams(max_diffraction_db=120.0))
    world = _world(PROBE_BUILDING, diffraction="utd", **kw)
    t = world.terms(uav, gu)
    excess = -t.gain_db - t.fspl_db
    assert not t.los.any()
    np.testing.assert_allclose(excess, PROBE_SIONNA_DB, atol=0.6)
    knife = _world(PROBE_BUILDING, diffraction="deygout", **kw).terms(uav[:1], gu[:1])
    assert -knife.gain_db[0] - knife.fspl_db[0] < 45.0


def test_utd_corner_in_the_kernel():
    from ckmtool.materials import ITU_P2040, complex_permittivity

    # a tall (300 m), long building x in [100, 140], y in [0, 900]; the UAV north-west of its
    # north-east corner (140, 900), the user south-east of it: the ray round that corner, by hand
    tall = [[100.0, 0.0, 140.0, 900.0, 300.0]]
    a, g = np.array([0.0, 960.0, 60.0]), np.array([200.0, 800.0, 1.5])
    rho1, rho2 = np.hypot(140.0, 60.0), np.hypot(60.0, 100.0)
    q = np.array([140.0, 900.0, 60.0 + (1.5 - 60.0) * rho1 / (rho1 + rho2)])  # Keller: z = 26.9 m
    s1, s2 = np.linalg.norm(q - a), np.linalg.norm(g - q)
    eta = complex_permittivity(ITU_P2040["concrete"][(1.0, 100.0)], F_HZ)
    # faces: east (+x) and north (+y); edge = n0 x nn = +z (n0 x edge = -y runs into the east face)
    p = _wedge_power((q - a) / s1, (g - q) / s2, [0, 0, 1], [1, 0, 0], [0, 1, 0], s1, s2, eta)
    d = np.linalg.norm(g - a)
    expected = -10 * np.log10(p * (d / (s1 + s2)) ** 2)  # 41.3 dB
    t = _world(tall, diffraction="utd").terms(a[None], g[None])
    assert not t.los[0]
    # the other edges' rays (over the 300 m roof, round the far corners) add < 1 %
    assert t.diffraction_db[0] == pytest.approx(expected, abs=0.05)
    # a second building on the corner -> user leg blocks that ray; no single-edge ray is left, so
    # the link falls back to Deygout's knife edges
    city = tall + [[150.0, 840.0, 170.0, 870.0, 40.0]]
    blocked = _world(city, diffraction="utd").terms(a[None], g[None]).diffraction_db[0]
    assert blocked == _world(city, diffraction="deygout").terms(a[None], g[None]).diffraction_db[0]
    assert blocked != pytest.approx(expected, abs=0.5)


def test_single_edge_power_says_which_links_have_a_clear_ray():
    """World.single_edge_power on the corner link above (one ray: the UTD world's diffraction loss
    is -10 log10 of it), the same link with that ray blocked (0: the knife-edge fallback), and a
    LoS link (0)."""
    tall = [[100.0, 0.0, 140.0, 900.0, 300.0]]
    a, g = np.array([[0.0, 960.0, 60.0]]), np.array([[200.0, 800.0, 1.5]])
    world = _world(tall, diffraction="utd")
    power = world.single_edge_power(a, g)
    assert power[0] > 0
    assert -10 * np.log10(power[0]) == pytest.approx(world.terms(a, g).diffraction_db[0], abs=1e-9)
    blocked = _world(tall + [[150.0, 840.0, 170.0, 870.0, 40.0]], diffraction="utd")
    assert blocked.single_edge_power(a, g)[0] == 0.0
    los = world.single_edge_power([0.0, 960.0, 60.0], [[50.0, 990.0, 1.5], [200.0, 800.0, 1.5]])
    assert world.terms([0.0, 960.0, 60.0], [50.0, 990.0, 1.5]).los[0]
    assert los[0] == 0.0 and los[1] == power[0]  # one row against two: broadcast


def _concrete_te_tm(sin_psi: float) -> tuple[complex, complex]:
    """The complex TE and TM Fresnel coefficients of concrete at 2 GHz (as in :func:`_concrete_gamma2`)."""
    eta = 5.24 - 1j * 17.98 * 0.0462 * 2.0**0.7822 / 2.0
    root = np.sqrt(eta - (1.0 - sin_psi**2))
    return (sin_psi - root) / (sin_psi + root), (eta * sin_psi - root) / (eta * sin_psi + root)


# A street canyon: walls x = 100 (building A's east face) and x = 120 (B's west face), 50 m high,
# and a low box in it that blocks the direct ray near the user (the double rays are searched for
# NLoS pairs only) but none of the double rays' legs.
CANYON = [[0.0, 0.0, 100.0, 100.0, 50.0], [120.0, 0.0, 220.0, 100.0, 50.0], [113.5, 84.0, 115.3, 86.0, 5.0]]
C_UAV, C_GU = np.array([[105.0, 10.0, 30.0]]), np.array([[115.0, 90.0, 1.5]])


def test_double_wall_reflections_in_a_street_canyon_by_hand():
    """Both second-order rays of the canyon: UAV -> x = 100 -> x = 120 -> user (the user mirrored in
    x = 120 to (125, 90), then in x = 100 to (75, 90): unfolded length sqrt(30^2 + 80^2 + 28.5^2),
    specular points (100, 23.3, 25.3) and (120, 76.7, 6.3)) and UAV -> x = 120 -> x = 100 -> user
    (images (85, 90), (155, 90): sqrt(50^2 + 80^2 + 28.5^2); points (120, 34, 21.5), (100, 66,
    10.1)). Parallel walls: both bounces at the same grazing angle, TE stays TE."""
    expected = 0.0
    for dx in (30.0, 50.0):
        d_r = np.sqrt(dx**2 + 80.0**2 + 28.5**2)
        te, tm = _concrete_te_tm(dx / d_r)
        expected += 0.5 * (abs(te) ** 4 + abs(tm) ** 4) * (LAM / (4 * np.pi * d_r)) ** 2
    d = np.linalg.norm(C_GU[0] - C_UAV[0])
    single = _world(CANYON, wall_reflections=True).terms(C_UAV, C_GU)
    double = _world(CANYON, wall_reflections=True, double_wall_reflections=True).terms(C_UAV, C_GU)
    # the wall rays are added to the direct ray's power after its knife edge
    p_geo = (LAM / (4 * np.pi * d)) ** 2 * 10 ** (-single.diffraction_db[0] / 10)
    assert not single.los[0] and double.gain_db[0] > single.gain_db[0]
    added = 10 ** (double.reflection_db[0] / 10) - 10 ** (single.reflection_db[0] / 10)
    assert added == pytest.approx(expected / p_geo, rel=1e-9)
    # building B only 60 m long (y in [0, 60]): the first ray's second point (y = 76.7) is off its
    # wall, the second ray's points (y = 34 on B, 66 on A) stay: only the second ray is left
    d_r2 = np.sqrt(50.0**2 + 80.0**2 + 28.5**2)
    te, tm = _concrete_te_tm(50.0 / d_r2)
    second = 0.5 * (abs(te) ** 4 + abs(tm) ** 4) * (LAM / (4 * np.pi * d_r2)) ** 2
    short = [CANYON[0], [120.0, 0.0, 220.0, 60.0, 50.0], CANYON[2]]
    both = _world(short, wall_reflections=True, double_wall_reflections=True).terms(C_UAV, C_GU)
    one = _world(short, wall_reflections=True).terms(C_UAV, C_GU)
    added = 10 ** (both.reflection_db[0] / 10) - 10 ** (one.reflection_db[0] / 10)
    assert not both.los[0] and added == pytest.approx(second / p_geo, rel=1e-9)
    # and a box on that ray's middle leg ((120, 34, 21.5) -> (100, 66, 10.1)), off the direct ray and
    # the first-order rays, takes it away too
    boxed = short + [[106.5, 51.0, 109.0, 55.0, 30.0]]
    none = _world(boxed, wall_reflections=True, double_wall_reflections=True).terms(C_UAV, C_GU)
    ref = _world(boxed, wall_reflections=True).terms(C_UAV, C_GU)
    assert not none.los[0] and none.reflection_db[0] == ref.reflection_db[0]


def test_double_wall_reflections_need_the_first_order():
    from ckmtool.errors import UserError

    with pytest.raises(UserError, match="double_wall_reflections needs channel.wall_reflections"):
        replace(KNIFE_EDGE, double_wall_reflections=True)
