"""The cheap pre-tests of the compiled world (project issue 14, speed) decide exactly what the tests
they stand in front of decide: the ``sqrt`` forms of the UTD edge search's ``hypot`` tests
(:func:`ckmtool.channel._edges._corners_possible`, :func:`~ckmtool.channel._edges._maybe_between`)
are checked against the plain ``hypot`` forms, written out here, on random configurations and on
configurations placed exactly on, and one float step either side of, the decision boundary. The plain
forms are compiled too (Numba's ``hypot`` is the C library's, not CPython's)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit

from ckmtool.channel import _edges


@njit(cache=True)
def _corners_possible_hypot(b, a, g) -> bool:
    """The plain form: ``z_lo + (z_hi - z_lo) d_lo / (d_lo + d_hi) <= h`` with ``hypot`` distances."""
    x0, y0, x1, y1, h = b
    lo, hi = (g, a) if g[2] <= a[2] else (a, g)
    if lo[2] > h:
        return False
    d_lo = math.hypot(max(x0 - lo[0], 0.0, lo[0] - x1), max(y0 - lo[1], 0.0, lo[1] - y1))
    d_hi = math.hypot(max(abs(hi[0] - x0), abs(hi[0] - x1)), max(abs(hi[1] - y0), abs(hi[1] - y1)))
    return lo[2] + (hi[2] - lo[2]) * d_lo / max(d_lo + d_hi, 1e-9) <= h


@njit(cache=True)
def _keller_hypot(ua, va, ug, vg, la, lg):
    ra, rg = math.hypot(ua, va), math.hypot(ug, vg)
    return la + (lg - la) * ra / max(ra + rg, 1e-9)


@njit(cache=True)
def _bound(b, a, g):
    """The height the plain form compares with the roof."""
    x0, y0, x1, y1, _ = b
    lo, hi = (g, a) if g[2] <= a[2] else (a, g)
    d_lo = math.hypot(max(x0 - lo[0], 0.0, lo[0] - x1), max(y0 - lo[1], 0.0, lo[1] - y1))
    d_hi = math.hypot(max(abs(hi[0] - x0), abs(hi[0] - x1)), max(abs(hi[1] - y0), abs(hi[1] - y1)))
    return lo[2] + (hi[2] - lo[2]) * d_lo / max(d_lo + d_hi, 1e-9)


def _random_case(rng):
    x0, y0 = rng.uniform(0, 900, 2)
    box = (float(x0), float(y0), x0 + rng.uniform(5, 100), y0 + rng.uniform(5, 100), rng.uniform(5, 80))
    a = (*map(float, rng.uniform(-100, 1100, 2)), rng.uniform(0, 750))
    g = (*map(float, rng.uniform(-100, 1100, 2)), float(rng.choice([0.0, 1.5, rng.uniform(0, 250)])))
    return box, a, g


def test_corner_pretest_equals_the_hypot_form_at_random():
    rng = np.random.default_rng(0)
    for _ in range(20_000):
        box, a, g = _random_case(rng)
        b = np.array([box])
        assert _edges._corners_possible(b, 0, a, g) == _corners_possible_hypot(box, a, g)


@pytest.mark.parametrize("seed", range(5))
def test_corner_pretest_equals_the_hypot_form_on_the_boundary(seed):
    """The roof height set to the bound itself and to its neighbouring floats: the pre-test must
    defer to the exact form there (both answers occur)."""
    rng = np.random.default_rng(seed)
    answers = set()
    for _ in range(400):
        box, a, g = _random_case(rng)
        x0, y0, x1, y1, _ = box
        lo, hi = (g, a) if g[2] <= a[2] else (a, g)
        z = _bound(box, a, g)
        for h in (z, np.nextafter(z, -np.inf), np.nextafter(z, np.inf)):
            edge_case = (x0, y0, x1, y1, float(h))
            want = _corners_possible_hypot(edge_case, a, g)
            assert _edges._corners_possible(np.array([edge_case]), 0, a, g) == want
            answers.add(want)
    assert answers == {True, False}


def test_keller_pretest_never_rejects_a_point_on_the_edge():
    """``_maybe_between`` is False only when the hypot form's Keller point is off ``[e0, e1]``: with the
    edge ending exactly at that point (or one float beyond it) it must let it through, and it must
    reject points clearly off the edge (else it would save nothing)."""
    rng = np.random.default_rng(1)
    rejected = 0
    for _ in range(20_000):
        ua, va, ug, vg = rng.uniform(-300, 300, 4)
        la, lg = rng.uniform(-100, 1100, 2)
        lq = _keller_hypot(ua, va, ug, vg, la, lg)
        for e0, e1 in ((lq, lq + 10.0), (lq - 10.0, lq), (np.nextafter(lq, np.inf), lq + 1.0)):
            inside = e0 <= lq <= e1
            got = _edges._maybe_between(ua, va, ug, vg, la, lg, e0, e1)
            assert got or not inside
        e0 = rng.uniform(-100, 1100)
        e1 = e0 + rng.uniform(0, 50)
        if not _edges._maybe_between(ua, va, ug, vg, la, lg, e0, e1):
            assert not e0 <= lq <= e1
            rejected += 1
    assert rejected > 10_000
