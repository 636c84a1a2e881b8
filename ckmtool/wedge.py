"""The uniform theory of diffraction (UTD) of a finitely conducting wedge, compiled: the power of one
diffracted ray in the form Sionna RT 2.2 uses (Kouyoumjian & Pathak's coefficient with Luebbers'
reflection matrices, the field vanishing on both faces), and an angle-only upper bound of it.

:func:`wedge_power` is the compiled twin of :func:`ckmtool.channel.formulas.wedge_diffraction_power`
(the float64 NumPy reference, whose docstring derives the form). Pure electromagnetics of one ray
-- no scene, no search -- shared by the world model's ray searches (:mod:`ckmtool.channel._edges`,
:mod:`ckmtool.channel._polygon_edges`) and the maps' ray features (:mod:`ckmtool.ckm._ray_search`),
so that a map reads a diffracted ray exactly as the world and Sionna RT price it.
"""

from __future__ import annotations

import cmath
import math

import numpy as np
from numba import njit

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
