"""Hand values of the world model's optional physics (project issue 14): wall reflections (image
method, Fresnel coefficient of concrete) and Deygout's multiple-edge diffraction. The defaults
(no wall rays, the Epstein-Peterson sum) are checked against the same hand values."""

from __future__ import annotations

import numpy as np
import pytest

from ckmtool.channel import World, knife_edge_loss_db
from ckmtool.scene import Scene
from ckmtool.units import wavelength_m

F_HZ = 2e9
LAM = wavelength_m(F_HZ)
SIZE = (1000.0, 1000.0, 750.0)


def _world(buildings, **kw):
    return World(
        Scene(buildings=buildings, size_m=SIZE, seed=0), F_HZ, shadowing=False, vegetation=False, **kw
    )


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
    from ckmtool.errors import UserError

    with pytest.raises(UserError, match="diffraction must be one of"):
        _world(TWO, diffraction="bullington")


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


def test_half_plane_wedge_is_the_knife_edge():
    from ckmtool.channel.formulas import wedge_diffraction_power

    # a perfectly conducting half-plane (n = 2) hanging from an edge h above the line of two ends
    # d1 = 400 m and d2 = 50 m away: UTD (both polarisations) against ITU-R P.526's J(v)
    d1, d2 = 400.0, 50.0
    for h in (0.01, 0.5, 1.0, 3.0, 10.0):
        a1, a2 = np.arctan2(h, d1), np.arctan2(h, d2)
        s1, s2 = np.hypot(d1, h), np.hypot(d2, h)
        # angles from the lit face (the screen below the edge, source side) through the open space
        p = wedge_diffraction_power(np.pi / 2 - a1, 1.5 * np.pi + a2, s1, s2, 1.0, LAM, -1e9 + 0j, n=2.0)
        loss = -10 * np.log10(p * ((d1 + d2) / (s1 + s2)) ** 2)
        v = h * np.sqrt(2 * (d1 + d2) / (LAM * d1 * d2))
        assert loss == pytest.approx(float(knife_edge_loss_db(v)), abs=0.2), h


def test_corner_wedge_in_the_kernel():
    from ckmtool.channel.formulas import wedge_diffraction_power
    from ckmtool.channel.materials import ITU_P2040, complex_permittivity

    # a tall (300 m), long building x in [100, 140], y in [0, 900]; the UAV north-west of its
    # north-east corner (140, 900), the user south-east of it: the ray round the north goes round
    # that one corner; the south end lets nothing through, the roof a little (below)
    tall = [[100.0, 0.0, 140.0, 900.0, 300.0]]
    uav, gu = np.array([[0.0, 960.0, 60.0]]), np.array([[200.0, 800.0, 1.5]])
    # by hand: angles from face 0 (the east face, pointing south from the corner) through the air
    phi_i = np.radians(180.0 - np.degrees(np.arctan2(60.0, 140.0)) + 90.0)  # the UAV: 246.8 deg
    phi_d = np.radians(90.0 - np.degrees(np.arctan2(100.0, 60.0)))  # the user: 30.96 deg
    rho1, rho2 = np.hypot(140.0, 60.0), np.hypot(60.0, 100.0)
    zq = 60.0 + (1.5 - 60.0) * rho1 / (rho1 + rho2)  # Keller: 26.9 m, below the roof
    s1, s2 = np.hypot(rho1, 60.0 - zq), np.hypot(rho2, zq - 1.5)
    eta = complex_permittivity(ITU_P2040["concrete"][(1.0, 100.0)], F_HZ)
    p = wedge_diffraction_power(phi_i, phi_d, s1, s2, (rho1 + rho2) / (s1 + s2), LAM, eta)
    d = np.linalg.norm(uav[0] - gu[0])
    # the roof's knife edge at the crossing's far end x = 140 (t = 0.7, ray at 60 - 58.5 t = 19.05 m)
    roof = 10 ** (-knife_edge_loss_db((300.0 - 19.05) * np.sqrt(2.0 / (LAM * d * 0.7 * 0.3))) / 10)
    assert roof < 0.02 * p
    expected = -10 * np.log10(p * (d / (s1 + s2)) ** 2 + roof)
    t = _world(tall, vertical_edges="wedge").terms(uav, gu)
    assert not t.los[0]
    assert t.diffraction_db[0] == pytest.approx(expected, abs=0.05)
    assert 20 < expected < 40
    knife = _world(tall).terms(uav, gu).diffraction_db[0]
    assert abs(knife - expected) > 0.5  # the switch changes the model


def test_unknown_vertical_edges_refused():
    from ckmtool.config import ChannelOptions, ConfigError
    from ckmtool.errors import UserError

    with pytest.raises(UserError, match="vertical_edges must be one of"):
        _world(TWO, vertical_edges="cylinder")
    with pytest.raises(ConfigError, match="channel.vertical_edges"):
        ChannelOptions(vertical_edges="cylinder")
