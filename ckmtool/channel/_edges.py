"""Compiled search of the single-edge diffracted rays (``diffraction: utd``,
:func:`ckmtool.channel._kernel._utd_edge_power`).

Every building contributes eight straight edges: its four vertical corners (``z`` in ``[0, h]``) and
its four roof edges (at ``z = h``). For each pair and edge the diffraction point is found by
Keller's law (the point of the edge's line where the unfolded path is straight: at the fraction
``r_a / (r_a + r_b)`` of the way along the edge, ``r`` the ends' distances to the line); it must lie
on the edge, with both ends outside the wedge (not behind both faces). Its UTD power is
:func:`wedge_power` (the form of :func:`ckmtool.channel.formulas.wedge_diffraction_power`, which is
the float64 reference the tests compare this with). An angle-only :func:`power_bound` orders a
pair's rays; they are traced (both legs tested against the buildings,
:func:`ckmtool.channel._reflections._blocked_grid`, then the exact power) until what the bounds
leave is negligible (:func:`edge_power`).

Buildings are rows ``(x_min, y_min, x_max, y_max, height)`` sorted tallest first, in float64.
"""

from __future__ import annotations

import cmath
import math

import numpy as np
from numba import njit

from ckmtool.channel._reflections import WALL_OFFSET_M, _blocked_grid

_SURE = 1e-9
"""Relative margin of the cheap pre-tests (:func:`_corners_possible`, :func:`_wedge`): outside it they
decide what the exact ``hypot`` forms decide, inside it those forms are evaluated. [-]"""

# Boersma (1960) coefficients of the Fresnel integral (ITU-R P.526-15 section 2.7)
_A = np.array(
    [
        1.595769140, -0.000001702, -6.808508854, -0.000576361, 6.920691902, -0.016898657,
        -3.050485660, -0.075752419, 0.850663781, -0.025639041, -0.150230960, 0.034404779,
    ]
)  # fmt: skip
_B = np.array(
    [
        -0.000000033, 4.255387524, -0.000092810, -7.780020400, -0.009520895, 5.075161298,
        -0.138341947, -1.363729124, -0.403349276, 0.702222016, -0.216195929, 0.019547031,
    ]
)  # fmt: skip
_C = np.array(
    [
        0.000000000, -0.024933975, 0.000003936, 0.005770956, 0.000689892, -0.009497136,
        0.011948809, -0.006748873, 0.000246420, 0.002102967, -0.001217930, 0.000233939,
    ]
)  # fmt: skip
_D = np.array(
    [
        0.199471140, 0.000000023, -0.009351341, 0.000023006, 0.004851466, 0.001903218,
        -0.017122914, 0.029064067, -0.027928955, 0.016497308, -0.005598515, 0.000838386,
    ]
)  # fmt: skip


@njit(cache=True, nogil=True)
def _fresnel(x, phase):
    """``C + jS`` of the Fresnel integral ``int_0^sqrt(2x/pi) exp(j pi s^2 / 2) ds``, ``x >= 0``
    (Boersma's approximation, |error| < 1e-9); ``phase = exp(jx)``."""
    small = x < 4.0
    arg = x / 4.0 if small else 4.0 / x
    re, im, pw = 0.0, 0.0, 1.0
    for i in range(12):
        re += (_A[i] if small else _C[i]) * pw
        im -= (_B[i] if small else _D[i]) * pw
        pw *= arg
    root = math.sqrt(arg)
    v = phase * complex(re * root, im * root)
    return v if small else v + complex(0.5, 0.5)


@njit(cache=True, nogil=True)
def _transition(x):
    """UTD transition function ``F(x) = sqrt(pi x / 2) e^{jx} (1 + j - 2j conj(Fc(x)))``, ``x >= 0``."""
    if x <= 0.0:
        return 0j
    phase = complex(math.cos(x), math.sin(x))  # = cmath.exp(1j * x), bit for bit
    return math.sqrt(math.pi * x / 2.0) * phase * (1.0 + 1.0j - 2.0j * _fresnel(x, phase).conjugate())


@njit(cache=True, nogil=True)
def _cot_f(psi, x, n, kl):
    """``cot(psi) F(x)`` with its finite limit at a shadow or reflection boundary."""
    s, c = math.sin(psi), math.cos(psi)
    x = max(x, 0.0)
    root = math.sqrt(x)
    if abs(s) <= 3.5e-4 and x <= 3.5e-4:
        r = n * math.sqrt(2.0 * kl) * (1.0 if s >= 0 else -1.0)
    else:
        r = root / s
    g = _transition(x) / root if x > 1e-10 else complex(math.sqrt(math.pi / 2), math.sqrt(math.pi / 2))
    return c * r * g


@njit(cache=True, nogil=True)
def _fresnel_coefficients(cos_t, eta):
    """``(Gamma_TE, Gamma_TM)`` of a half-space of permittivity ``eta`` at incidence cosine ``cos_t``."""
    root = cmath.sqrt(eta - (1.0 - cos_t * cos_t))
    return (cos_t - root) / (cos_t + root), (eta * cos_t - root) / (eta * cos_t + root)


# 3-vectors are tuples (no allocation in the loops)
@njit(cache=True, nogil=True, inline="always")
def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@njit(cache=True, nogil=True, inline="always")
def _axpy(s, a, b):
    """``s a + b``."""
    return (s * a[0] + b[0], s * a[1] + b[1], s * a[2] + b[2])


@njit(cache=True, nogil=True, inline="always")
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True, nogil=True, inline="always")
def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit(cache=True, nogil=True, inline="always")
def _unit(v):
    r = 1.0 / math.sqrt(_dot(v, v))
    return (v[0] * r, v[1] * r, v[2] * r)


@njit(cache=True, nogil=True, inline="always")
def _angle(d, sign, edge, n0, t0):
    """Angle round the edge from face 0 of the direction ``sign d``, in ``[0, 2 pi)``."""
    p = _unit(_axpy(-_dot(d, edge), edge, d))
    a = math.acos(min(1.0, max(-1.0, sign * _dot(p, t0))))
    return a if sign * _dot(p, n0) >= 0 else 2.0 * math.pi - a


@njit(cache=True, nogil=True)
def _face(ki, normal, edge, phi_in, eta):
    """The face's Fresnel matrix in the edge-fixed bases: ``(m00, m01, m10, m11)``."""
    te, tm = _fresnel_coefficients(abs(_dot(ki, normal)), eta)
    basis = _unit(_cross(ki, normal))
    k_sb = _axpy(-2.0 * _dot(ki, normal), normal, ki)
    phi_sb = _unit(_cross(edge, k_sb))
    ci, si = _dot(phi_in, basis), _dot(ki, _cross(phi_in, basis))
    co, so = _dot(basis, phi_sb), _dot(k_sb, _cross(basis, phi_sb))
    # [[co, so], [-so, co]] @ diag(te, tm) @ [[ci, si], [-si, ci]]
    return (
        co * te * ci - so * tm * si,
        co * te * si + so * tm * ci,
        -so * te * ci - co * tm * si,
        -so * te * si + co * tm * ci,
    )


@njit(cache=True, nogil=True, inline="always")
def _frame(ki, ko, edge, n0, nn, n):
    """``(edge, n0, nn, t0, phi_i, phi_d)`` with face 0 the face the source sees more squarely."""
    t0 = _unit(_cross(n0, edge))
    phi_i = _angle(ki, -1.0, edge, n0, t0)
    if phi_i > n * math.pi / 2.0:
        n0, nn, edge = nn, n0, (-edge[0], -edge[1], -edge[2])
        t0 = _unit(_cross(n0, edge))
        phi_i = _angle(ki, -1.0, edge, n0, t0)
    return edge, n0, nn, t0, phi_i, _angle(ko, 1.0, edge, n0, t0)


@njit(cache=True, nogil=True, inline="always")
def _d_term(beta, sign, ext, n, kl, c):
    """One of the four terms ``d1 .. d4`` of the wedge coefficient (``sign`` +1 for d1, d3; ``beta``
    ``phi_d - phi_i`` for d1, d2, ``phi_d + phi_i`` for d3, d4)."""
    nearest = round((beta + sign * math.pi) / (2.0 * ext))
    a = 2.0 * math.cos(ext * nearest - beta / 2.0) ** 2
    return c * _cot_f((math.pi + sign * beta) / (2.0 * n), kl * a, n, kl)


@njit(cache=True, nogil=True)
def wedge_power(ki, ko, edge, n0, nn, s1, s2, k, eta, n):
    """:func:`ckmtool.channel.formulas.wedge_diffraction_power` of one ray (same arguments as
    3-tuples and scalars, the wavenumber ``k`` for the wavelength). [-]"""
    return _wedge_power_framed(ki, _frame(ki, ko, edge, n0, nn, n), s1, s2, k, eta, n)


@njit(cache=True, nogil=True)
def _wedge_power_framed(ki, frame, s1, s2, k, eta, n):
    """:func:`wedge_power` from the ray's :func:`_frame` (``ko`` enters only through it)."""
    ext = n * math.pi
    edge, n0, nn, t0, phi_i, phi_d = frame
    sin_b = math.sqrt(max(1.0 - _dot(ki, edge) ** 2, 1e-30))
    kl = k * s1 * s2 / (s1 + s2) * sin_b * sin_b
    c = -cmath.exp(-0.25j * math.pi) / (2.0 * n * math.sqrt(2.0 * math.pi * k) * sin_b)
    minus, plus = phi_d - phi_i, phi_d + phi_i
    d14, d23 = _d_term(minus, 1.0, ext, n, kl, c), _d_term(minus, -1.0, ext, n, kl, c)
    d14 -= _d_term(plus, -1.0, ext, n, kl, c)
    d23 -= _d_term(plus, 1.0, ext, n, kl, c)
    phi_in = _unit(_cross(ki, edge))
    r0 = _face(ki, n0, edge, phi_in, eta)
    if ext > math.pi + phi_i:  # the source does not see face n
        rn = (-1.0 + 0j, 0j, 0j, -1.0 + 0j)
    else:
        rn = _face(ki, nn, edge, phi_in, eta)
    total = 0.0
    for j in range(4):
        total += abs(r0[j] * d14 + rn[j] * d23) ** 2
    return 0.5 * total * (s1 + s2) / (s1 * s2)


@njit(cache=True, nogil=True, inline="always")
def power_bound(ki, ko, edge, n0, nn, s1, s2, k, n):
    """An upper bound of :func:`wedge_power` from the angles alone (no transition function):
    ``|c|^2 (sum_i min(1.05 |cot psi_i|, 1.1 n sqrt(2 pi kL)))^2 (s1 + s2) / (s1 s2)``, using
    ``|F| <= 1.05``, the boundary limit of ``cot psi F`` and ``||R||_F <= sqrt 2``. [-]"""
    return _power_bound_framed(ki, _frame(ki, ko, edge, n0, nn, n), s1, s2, k, n)


@njit(cache=True, nogil=True, inline="always")
def _power_bound_framed(ki, frame, s1, s2, k, n):
    """:func:`power_bound` from the ray's :func:`_frame`."""
    edge, n0, nn, t0, phi_i, phi_d = frame
    sin2 = max(1.0 - _dot(ki, edge) ** 2, 1e-30)
    kl = k * s1 * s2 / (s1 + s2) * sin2
    pole = 1.1 * n * math.sqrt(2.0 * math.pi * kl)
    minus, plus = phi_d - phi_i, phi_d + phi_i
    total = 0.0
    for j in range(4):
        sign = 1.0 if j % 2 == 0 else -1.0
        beta = minus if j < 2 else plus
        psi = (math.pi + sign * beta) / (2.0 * n)
        sn = abs(math.sin(psi))
        total += pole if 1.05 * abs(math.cos(psi)) >= pole * sn else 1.05 * abs(math.cos(psi)) / sn
    return total * total / (4.0 * n * n * 2.0 * math.pi * k * sin2) * (s1 + s2) / (s1 * s2)


@njit(cache=True, nogil=True, inline="always")
def _maybe_between(ua, va, ug, vg, la, lg, e0, e1):
    """False only when the Keller point ``l = la + (lg - la) r_a / (r_a + r_g)``, ``r = |(u, v)|``, lies
    off ``[e0, e1]`` by more than the relative margin ``_SURE``: the ``sqrt`` form of the
    ``hypot`` test of :func:`_wedge`, which it lets through whenever that test could pass."""
    ra, rg = math.sqrt(ua * ua + va * va), math.sqrt(ug * ug + vg * vg)
    lq = la + (lg - la) * ra / max(ra + rg, 1e-9)
    tol = _SURE * (abs(la) + abs(lg) + abs(e0) + abs(e1) + 1.0)
    return e0 - tol <= lq <= e1 + tol


@njit(cache=True, nogil=True, inline="always")
def _wedge(b, j, e, a, g):
    """Edge ``e`` (0-3 vertical corners, 4-7 roof edges) of building ``j`` as seen by the ends
    ``a, g``: ``(ok, q, edge, n0, nn)``, ``q`` the Keller point, ``ok`` False when it is off the edge
    or an end lies behind both faces."""
    x0, y0, x1, y1, h = b[j, 0], b[j, 1], b[j, 2], b[j, 3], b[j, 4]
    up = (0.0, 0.0, 1.0)
    if e < 4:  # corners (x0, y0), (x1, y0), (x1, y1), (x0, y1)
        sx = -1.0 if e == 0 or e == 3 else 1.0
        sy = -1.0 if e < 2 else 1.0
        cx, cy = (x0 if sx < 0 else x1), (y0 if sy < 0 else y1)
        n0, nn = (sx, 0.0, 0.0), (0.0, sy, 0.0)
        edge = (0.0, 0.0, sx * sy)
        if ((a[0] - cx) * sx < 0 and (a[1] - cy) * sy < 0) or ((g[0] - cx) * sx < 0 and (g[1] - cy) * sy < 0):
            return False, up, edge, n0, nn
        if not _maybe_between(a[0] - cx, a[1] - cy, g[0] - cx, g[1] - cy, a[2], g[2], 0.0, h):
            return False, up, edge, n0, nn
        ra, rg = math.hypot(a[0] - cx, a[1] - cy), math.hypot(g[0] - cx, g[1] - cy)
        zq = a[2] + (g[2] - a[2]) * ra / max(ra + rg, 1e-9)
        return 0.0 <= zq <= h, (cx, cy, zq), edge, n0, nn
    along_x = e < 6  # roof edges: along x at y0, y1; along y at x0, x1
    s = -1.0 if e % 2 == 0 else 1.0
    if along_x:
        e0, e1, wall = x0, x1, (y0 if s < 0 else y1)
        pa, pg, la, lg = a[1] - wall, g[1] - wall, a[0], g[0]
        nn = (0.0, s, 0.0)
    else:
        e0, e1, wall = y0, y1, (x0 if s < 0 else x1)
        pa, pg, la, lg = a[0] - wall, g[0] - wall, a[1], g[1]
        nn = (s, 0.0, 0.0)
    edge = _cross(up, nn)
    if (pa * s < 0 and a[2] < h) or (pg * s < 0 and g[2] < h):
        return False, up, edge, up, nn
    if not _maybe_between(pa, a[2] - h, pg, g[2] - h, la, lg, e0, e1):
        return False, up, edge, up, nn
    ra, rg = math.hypot(pa, a[2] - h), math.hypot(pg, g[2] - h)
    lq = la + (lg - la) * ra / max(ra + rg, 1e-9)
    q = (lq, wall, h) if along_x else (wall, lq, h)
    return e0 <= lq <= e1, q, edge, up, nn


@njit(cache=True, nogil=True, inline="always")
def _ray(a, g, b, j, e, k):
    """The ray ``a -> q -> g`` round edge ``e`` of building ``j``: ``(ok, q, n0, nn, ki, s1, s2, frame,
    bound)`` with ``bound`` its :func:`power_bound` over free space at the length ``s1 + s2`` (multiply
    by ``(d / (s1 + s2))^2`` for the direct length ``d``); ``ok`` False when there is no such ray."""
    ok, q, edge, n0, nn = _wedge(b, j, e, a, g)
    zero = (0.0, 0.0, 0.0)
    if ok:
        v1, v2 = _sub(q, a), _sub(g, q)
        s1, s2 = math.sqrt(_dot(v1, v1)), math.sqrt(_dot(v2, v2))
        if s1 >= 1e-6 and s2 >= 1e-6:
            ki, ko = (v1[0] / s1, v1[1] / s1, v1[2] / s1), (v2[0] / s2, v2[1] / s2, v2[2] / s2)
            frame = _frame(ki, ko, edge, n0, nn, 1.5)
            return True, q, n0, nn, ki, s1, s2, frame, _power_bound_framed(ki, frame, s1, s2, k, 1.5)
    return False, q, n0, nn, zero, 1.0, 1.0, (zero, zero, zero, zero, 0.0, 0.0), 0.0


@njit(cache=True, nogil=True, inline="always")
def _corners_possible(b, j, a, g):
    """Whether a corner of building ``j`` can hold a Keller point below its roof: the point's height
    ``z_g + (z_a - z_g) r_g / (r_a + r_g)`` is at least its value at the footprint's nearest point to
    ``g`` and its farthest corner from ``a``.

    That value is ``z_lo + (z_hi - z_lo) d_lo / (d_lo + d_hi) <= h``, i.e. ``d_lo (z_hi - h) <=
    d_hi (h - z_lo)``: decided from ``sqrt`` distances when the two sides differ by more than the
    relative margin ``_SURE`` (far more than either form's rounding), by the ``hypot`` form otherwise,
    so the answer is the ``hypot`` form's."""
    x0, y0, x1, y1, h = b[j, 0], b[j, 1], b[j, 2], b[j, 3], b[j, 4]
    lo, hi = (g, a) if g[2] <= a[2] else (a, g)
    if lo[2] > h:
        return False
    px, py = max(x0 - lo[0], 0.0, lo[0] - x1), max(y0 - lo[1], 0.0, lo[1] - y1)
    qx, qy = max(abs(hi[0] - x0), abs(hi[0] - x1)), max(abs(hi[1] - y0), abs(hi[1] - y1))
    d_lo, d_hi = math.sqrt(px * px + py * py), math.sqrt(qx * qx + qy * qy)
    margin = d_lo * (hi[2] - h) - d_hi * (h - lo[2])  # (d_lo + d_hi) (z - h)
    tol = _SURE * (d_lo + d_hi + 1.0) * (abs(hi[2]) + abs(h) + 1.0)
    if margin < -tol:
        return True
    if margin > tol:
        return False
    d_lo, d_hi = math.hypot(px, py), math.hypot(qx, qy)
    return lo[2] + (hi[2] - lo[2]) * d_lo / max(d_lo + d_hi, 1e-9) <= h


@njit(cache=True, nogil=True)
def edge_power(uav, gu, rows, b, grid, start, items, top, k, eta, min_power, rtol=0.01):
    """Summed power of the clear single-edge rays of pairs ``rows``, over free space. [-, len(rows)]

    Per pair, the :func:`power_bound` of every edge that can hold a ray; the rays are then traced
    exactly (legs, :func:`wedge_power`) in decreasing order of their bounds until the bounds left
    add up to less than ``rtol`` times the power found (so the untraced ones change the sum by less
    than ``10 log10(1 + rtol)`` = 0.04 dB). Rays bounded below ``min_power`` are never traced."""
    out = np.zeros(rows.shape[0])
    stamp = np.full(b.shape[0], -1, np.int64)
    bound = np.empty(8 * b.shape[0])
    rays = np.empty((8 * b.shape[0], 28))  # each bounded ray's geometry, for its trace
    sid = 0
    for m in range(rows.shape[0]):
        i = rows[m]
        a, g = (uav[i, 0], uav[i, 1], uav[i, 2]), (gu[i, 0], gu[i, 1], gu[i, 2])
        d = math.sqrt(_dot(_sub(g, a), _sub(g, a)))
        xl, xh, yl, yh = min(a[0], g[0]), max(a[0], g[0]), min(a[1], g[1]), max(a[1], g[1])
        n_c, left = 0, 0.0
        for j in range(b.shape[0]):
            corners = _corners_possible(b, j, a, g)
            over_x = b[j, 0] <= xh and b[j, 2] >= xl  # a roof edge's Keller point lies between the ends
            over_y = b[j, 1] <= yh and b[j, 3] >= yl
            for e in range(8):
                if (e < 4 and not corners) or (4 <= e < 6 and not over_x) or (e >= 6 and not over_y):
                    continue
                ok, q, n0, nn, ki, s1, s2, frame, p = _ray(a, g, b, j, e, k)
                if not ok:
                    continue
                p *= (d / (s1 + s2)) ** 2
                if p >= min_power:
                    bound[n_c] = p
                    _store(rays[n_c], q, n0, nn, ki, s1, s2, frame)
                    n_c += 1
                    left += p
        total = 0.0
        for c in np.argsort(-bound[:n_c]):
            if left < rtol * total:
                break
            left -= bound[c]
            q, n0, nn, ki, s1, s2, frame = _load(rays[c])
            off = _axpy(WALL_OFFSET_M, _unit((n0[0] + nn[0], n0[1] + nn[1], n0[2] + nn[2])), q)
            # the user's leg first: shorter, and blocked more often than the UAV's
            if not (
                _blocked_grid(off, g, b, grid, start, items, top, stamp, sid + 1)
                or _blocked_grid(a, off, b, grid, start, items, top, stamp, sid)
            ):
                scale = (d / (s1 + s2)) ** 2
                total += min(_wedge_power_framed(ki, frame, s1, s2, k, eta, 1.5) * scale, 1.0)
            sid += 2
        out[m] = total
    return out


@njit(cache=True, nogil=True, inline="always")
def _store(row, q, n0, nn, ki, s1, s2, frame):
    """One ray's geometry into ``row [28]`` (:func:`_load` reads it back)."""
    edge, f0, fn, t0, phi_i, phi_d = frame
    for o, v in enumerate((q, n0, nn, ki, edge, f0, fn, t0)):
        row[3 * o], row[3 * o + 1], row[3 * o + 2] = v
    row[24], row[25], row[26], row[27] = s1, s2, phi_i, phi_d


@njit(cache=True, nogil=True, inline="always")
def _load(row):
    """``(q, n0, nn, ki, s1, s2, frame)`` stored by :func:`_store`."""
    q, n0, nn, ki = _vec(row, 0), _vec(row, 3), _vec(row, 6), _vec(row, 9)
    frame = (_vec(row, 12), _vec(row, 15), _vec(row, 18), _vec(row, 21), row[26], row[27])
    return q, n0, nn, ki, row[24], row[25], frame


@njit(cache=True, nogil=True, inline="always")
def _vec(row, o):
    return (row[o], row[o + 1], row[o + 2])
