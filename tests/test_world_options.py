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
    x0, y0, cell, nx, ny, start, items = _reflections.footprint_grid(b)
    grid = np.array([x0, y0, cell, nx, ny], float)
    rng = np.random.default_rng(8)
    n = 20_000
    p = np.column_stack([rng.uniform(-50, 1050, (n, 2)), rng.uniform(0, 300, n)])
    q = np.column_stack([rng.uniform(-50, 1050, (n, 2)), rng.uniform(0, 300, n)])
    q[: n // 4, :2] = p[: n // 4, :2] + rng.uniform(-60, 60, (n // 4, 2))  # short legs too
    q[n // 4 : n // 2, 0] = p[n // 4 : n // 2, 0]  # axis-parallel legs
    stamp = np.full(len(b), -1, np.int64)
    walk = np.array(
        [_reflections._blocked_grid(p[i], q[i], b, grid, start, items, stamp, i) for i in range(n)]
    )
    plain = np.array([_reflections._blocked(p[i], q[i], b) for i in range(n)])
    assert 0.05 < plain.mean() < 0.95  # both outcomes are exercised
    np.testing.assert_array_equal(walk, plain)
