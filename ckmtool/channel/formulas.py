"""The world model's closed-form propagation formulas (float64, array in, array out).

Free-space loss, single knife-edge diffraction, Weissberger foliage loss and the Fresnel power
reflection coefficient of the ground. The vectorised float32 kernel (``_kernel.py``) evaluates the
same formulas inline for speed; the tests check the two against each other.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ckmtool.materials import ITU_P2040, complex_permittivity
from ckmtool.units import free_space_path_loss_db

__all__ = [
    "KNIFE_EDGE_V_MIN",
    "free_space_path_loss_db",
    "knife_edge_loss_db",
    "weissberger_loss_db",
    "ground_reflection_coefficient",
    "utd_transition",
    "wedge_diffraction_power",
]

KNIFE_EDGE_V_MIN = -0.78
"""Below this Fresnel-Kirchhoff parameter the knife-edge loss is zero (ITU-R P.526-15 eq. 31)."""

MEDIUM_DRY_GROUND = ITU_P2040["medium_dry_ground"][(1.0, 10.0)]
"""ITU-R P.2040-3 Table 3 "medium dry ground" ``(a, b, c, d)`` (1-10 GHz), the default ground."""

# Weissberger (1982) coefficients, f in GHz and depth d in m
_WB_LINEAR = 0.45  # L = 0.45 f^0.284 d            (0 <= d <= 14 m)
_WB_POWER = 1.33  # L = 1.33 f^0.284 d^0.588      (14 < d <= 400 m)
_WB_FEXP, _WB_DEXP = 0.284, 0.588
_WB_BREAK_M = (_WB_POWER / _WB_LINEAR) ** (1.0 / (1.0 - _WB_DEXP))  # 13.88 m: the two branches meet


def knife_edge_loss_db(v):
    """Single knife-edge diffraction loss ``J(v)``. [dB]

    Parameters
    ----------
    v : array_like
        Fresnel-Kirchhoff diffraction parameter ``v = h sqrt(2 (d1 + d2) / (lambda d1 d2))``, with
        ``h`` the clearance (positive: the ray is obstructed) and ``d1, d2`` the distances from the
        two ends to the edge. [-]

    Returns
    -------
    numpy.ndarray
        Loss ``J(v) >= 0``, same shape as ``v``. [dB]

    Notes
    -----
    .. math::

        J(v) = \\begin{cases} 6.9 + 20\\log_{10}\\left(\\sqrt{(v-0.1)^2+1}+v-0.1\\right) & v > -0.78\\\\
        0 & \\text{otherwise} \\end{cases}

    Reference points: ``J(0) = 6.03 dB`` (grazing), ``J(1) = 13.93 dB``, ``J(2.4) = 20.54 dB``.

    References
    ----------
    .. [1] ITU-R P.526-15 (2019), *Propagation by diffraction*, section 4.1, eq. (31).
    """
    v = np.asarray(v, dtype=float)
    a = np.maximum(v, KNIFE_EDGE_V_MIN) - 0.1
    return np.where(v > KNIFE_EDGE_V_MIN, 6.9 + 20.0 * np.log10(np.sqrt(a * a + 1.0) + a), 0.0)


def weissberger_loss_db(depth_m, frequency_hz: float = 2e9, *, cap_db: float | None = None):
    """Foliage loss of Weissberger's modified exponential decay model. [dB]

    Parameters
    ----------
    depth_m : array_like
        Path length through foliage, >= 0 (negative values count as 0). [m]
    frequency_hz : float
        Carrier frequency; the model is fitted for 230 MHz-95 GHz. [Hz]
    cap_db : float, optional
        Upper limit of the loss (``ChannelParams.max_vegetation_db`` in the world model). [dB]

    Returns
    -------
    numpy.ndarray
        Loss, same shape as ``depth_m``. [dB]

    Notes
    -----
    With ``f`` in GHz and the foliage depth ``d`` in metres:

    .. math::

        L = \\begin{cases} 0.45\\, f^{0.284}\\, d & 0 \\le d \\le 14\\ \\mathrm{m}\\\\
        1.33\\, f^{0.284}\\, d^{0.588} & 14 < d \\le 400\\ \\mathrm{m} \\end{cases}

    **(choice)** The two branches are joined where they meet (``d = 13.88 m``, a 0.03 dB difference
    from the literal 14 m break) so that the loss is continuous and non-decreasing. At 2 GHz:
    10 m gives 5.48 dB, 100 m gives 24.29 dB.

    References
    ----------
    .. [1] M. A. Weissberger (1982), "An initial critical summary of models for predicting the
       attenuation of radio waves by trees", ESD-TR-81-101, Electromagnetic Compatibility Analysis
       Center, Annapolis.
    """
    d = np.asarray(depth_m, dtype=float)
    lin, power = weissberger_factors(frequency_hz)
    cap = np.inf if cap_db is None else float(cap_db)
    return _weissberger_loop(np.ascontiguousarray(d).ravel(), lin, power, cap).reshape(d.shape)


def weissberger_factors(frequency_hz: float) -> tuple[float, float]:
    """``(0.45 f^0.284, 1.33 f^0.284)``, ``f`` in GHz: the two branches' factors of
    :func:`weissberger_loss_db` (:func:`weissberger_db` takes them). [dB/m, dB/m^0.588]"""
    ff = (frequency_hz / 1e9) ** _WB_FEXP
    return _WB_LINEAR * ff, _WB_POWER * ff


@njit(cache=True, nogil=True)
def weissberger_db(d, lin, power, cap):
    """:func:`weissberger_loss_db` of one depth ``d`` (compiled; ``lin, power`` from
    :func:`weissberger_factors`, ``cap`` the upper limit, ``inf`` for none). [dB]"""
    d = max(d, 0.0)
    loss = power * d**_WB_DEXP if d > _WB_BREAK_M else lin * d
    return min(loss, cap)


@njit(cache=True, nogil=True)
def _weissberger_loop(d, lin, power, cap):
    out = np.empty(d.shape[0])
    for i in range(d.shape[0]):
        out[i] = weissberger_db(d[i], lin, power, cap)
    return out


def ground_reflection_coefficient(grazing_rad, frequency_hz: float, material=MEDIUM_DRY_GROUND):
    """Polarisation-averaged Fresnel power reflection coefficient of flat ground. [-]

    Parameters
    ----------
    grazing_rad : array_like
        Grazing angle ``psi`` between the ray and the ground. [rad]
    frequency_hz : float
        Carrier frequency. [Hz]
    material : tuple of 4 floats
        ITU-R P.2040 ``(a, b, c, d)`` of the ground (:data:`ckmtool.materials.ITU_P2040`);
        default "medium dry ground".

    Returns
    -------
    numpy.ndarray
        ``(|Gamma_TE|^2 + |Gamma_TM|^2) / 2`` in ``[0, 1]``, same shape as ``grazing_rad``. [-]

    Notes
    -----
    Fresnel coefficients of a dielectric half-space with complex relative permittivity
    ``eta = eps_r - j sigma / (2 pi f eps0)`` (:func:`~ckmtool.materials.complex_permittivity`):

    .. math::

        \\Gamma_\\mathrm{TE} = \\frac{\\sin\\psi - \\sqrt{\\eta - \\cos^2\\psi}}
                                    {\\sin\\psi + \\sqrt{\\eta - \\cos^2\\psi}}, \\qquad
        \\Gamma_\\mathrm{TM} = \\frac{\\eta\\sin\\psi - \\sqrt{\\eta - \\cos^2\\psi}}
                                    {\\eta\\sin\\psi + \\sqrt{\\eta - \\cos^2\\psi}}

    References
    ----------
    .. [1] ITU-R P.2040-3 (2023), *Effects of building materials and structures on radiowave
       propagation above about 100 MHz*, section 2.2.1 and Table 3.
    """
    psi = np.asarray(grazing_rad, dtype=float)
    te, tm = _fresnel_reflection(np.sin(psi), complex_permittivity(material, frequency_hz), np.cos(psi) ** 2)
    return 0.5 * (np.abs(te) ** 2 + np.abs(tm) ** 2)


def _fresnel_reflection(sin_psi, eta, cos2=None):
    """Complex Fresnel coefficients ``(Gamma_TE, Gamma_TM)`` of a half-space at grazing sine ``sin_psi``
    (``cos2``: ``cos^2 psi`` when the caller has it; default ``1 - sin^2 psi``)."""
    cos2 = 1.0 - sin_psi * sin_psi if cos2 is None else cos2
    root = np.sqrt(eta - cos2)
    return (sin_psi - root) / (sin_psi + root), (eta * sin_psi - root) / (eta * sin_psi + root)


def utd_transition(x):
    """Kouyoumjian-Pathak transition function ``F(X)`` of the UTD. [complex]

    .. math::

        F(X) = 2 j \\sqrt{X} e^{jX} \\int_{\\sqrt{X}}^{\\infty} e^{-j t^2} dt
             = \\sqrt{2 \\pi X} \\left(f(z) + j g(z)\\right), \\quad z = \\sqrt{2 X / \\pi}

    with ``f, g`` the auxiliary Fresnel functions (Abramowitz & Stegun 7.3.5-7.3.6), computed from
    ``scipy.special.fresnel``. ``F(0) = 0`` and ``F -> 1`` for large ``X``; reference values:
    ``F(0.3) = 0.5717 + 0.2730j``, ``F(1) = 0.8095 + 0.2322j``, ``F(5.5) = 0.9797 + 0.0828j``
    (Kouyoumjian & Pathak 1974, Fig. 4).

    References
    ----------
    .. [1] R. G. Kouyoumjian, P. H. Pathak (1974), "A uniform geometrical theory of diffraction
       for an edge in a perfectly conducting surface", *Proc. IEEE* 62 (11), 1448-1461.
    .. [2] ITU-R P.526-15 (2019), *Propagation by diffraction*, section 6, eq. (94).
    """
    from scipy.special import fresnel

    x = np.maximum(np.asarray(x, dtype=float), 0.0)
    z = np.sqrt(2.0 * x / np.pi)
    s, c = fresnel(z)
    cos, sin = np.cos(x), np.sin(x)  # pi z^2 / 2 = X
    f = (0.5 - s) * cos - (0.5 - c) * sin
    g = (0.5 - c) * cos + (0.5 - s) * sin
    big = x > 1e4  # asymptotic series: 0.5 - S, 0.5 - C lose their digits there
    xb = np.where(big, x, 1.0)
    asym = 1.0 + 0.5j / xb - 0.75 / xb**2
    return np.where(big, asym, np.sqrt(2.0 * np.pi * x) * (f + 1j * g))


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _dot(a, b):
    return np.einsum("...i,...i->...", a, b)


def _jones_rotator(k, s_from, s_to):
    """``[..., 2, 2]`` change of a Jones vector's basis from ``(s_from, k x s_from)`` to ``(s_to, k x s_to)``."""
    c, s = _dot(s_from, s_to), _dot(k, np.cross(s_from, s_to))
    return np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)


def _cot_times_f(psi, x, n, kl):
    """``cot(psi) F(x)`` with its finite limit ``sign(sin psi) n sqrt(2 pi kL) e^{j pi / 4}`` at a
    shadow or reflection boundary (``x = kL a(psi) -> 0`` as ``sin psi -> 0``)."""
    sin, cos = np.sin(psi), np.cos(psi)
    x = np.maximum(x, 0.0)
    root = np.sqrt(x)
    g = np.where(x > 1e-10, utd_transition(x) / np.where(root > 0, root, 1.0), np.sqrt(np.pi / 2) * (1 + 1j))
    pole = (np.abs(sin) <= 3.5e-4) & (x <= 3.5e-4)
    r = np.where(
        pole, n * np.sqrt(2.0 * kl) * np.where(sin >= 0, 1.0, -1.0), root / np.where(sin != 0, sin, 1e-300)
    )
    return cos * r * g


def wedge_diffraction_power(ki, ko, edge, n0, nn, s1, s2, wavelength_m, eta, n=1.5):
    r"""Polarisation-averaged power of the ray diffracted by a finitely conducting wedge (UTD). [-]

    Parameters
    ----------
    ki, ko : array_like [..., 3]
        Unit directions of the incident ray (source -> diffraction point) and of the diffracted
        ray (diffraction point -> receiver).
    edge, n0, nn : array_like [..., 3]
        The wedge: unit edge direction ``edge = n0 x nn`` and the outward unit normals of its two
        faces (``n0 x edge`` points from the edge into face 0).
    s1, s2 : array_like
        Distances source -> diffraction point and diffraction point -> receiver. [m]
    wavelength_m : float
        Wavelength. [m]
    eta : complex
        Complex relative permittivity of both faces
        (:func:`~ckmtool.materials.complex_permittivity`).
    n : float
        Exterior angle over pi: 1.5 for a right-angled building corner.

    Returns
    -------
    numpy.ndarray
        ``||D||_F^2 / 2 * (s1 + s2) / (s1 s2)``: the diffracted power, averaged over the source's
        two polarisations and summed over the receiver's, over the free-space power at the
        unfolded length ``s1 + s2``. [-]

    Notes
    -----
    The form Sionna RT 2.2 uses (``RadioMaterial._diffraction_matrix``, after Kouyoumjian &
    Pathak's UTD with Luebbers' reflection coefficients), so that ``validate-world`` compares like
    with like. With ``phi'`` and ``phi`` the angles of the source and the receiver round the
    edge from face 0, ``L = s1 s2 sin^2(beta_0) / (s1 + s2)``, ``a^pm(b) = 2 cos^2(n pi N^pm - b / 2)``
    (``N^pm`` the integers nearest to ``(b pm pi) / (2 n pi)``) and ``F`` = :func:`utd_transition`:

    .. math::

        d_{1,2} = c \cot\tfrac{\pi \pm (\phi - \phi')}{2n} F(kLa^\pm(\phi - \phi')), \quad
        d_{3,4} = c \cot\tfrac{\pi \pm (\phi + \phi')}{2n} F(kLa^\pm(\phi + \phi')), \quad
        c = \frac{-e^{-j\pi/4}}{2n\sqrt{2\pi k}\sin\beta_0}

        \mathbf D = \mathbf R_0 (d_1 - d_4) + \mathbf R_n (d_2 - d_3)

    ``R_0, R_n``: each face's Fresnel matrix ``diag(Gamma_TE, Gamma_TM)`` at the incident ray's
    angle to it, rotated from the edge-fixed basis of the incident ray (``phi' = ki x edge``) to
    that face's TE/TM basis (``ki x n``) and from there to the edge-fixed basis of the ray
    reflected by the face (Hashimoto et al.'s shadow-boundary basis); ``R_n = -I`` where the source
    does not see face n (``n pi > pi + phi'``). Because ``d_1 = d_4`` and ``d_2 = d_3`` on a face,
    the diffracted field vanishes on both faces for both polarisations -- unlike ITU-R P.526's
    form ``d_1 + d_2 + R_0 d_4 + R_n d_3``. Face 0 is taken as the face the source sees more
    squarely (``phi' <= n pi / 2``; the expression is symmetric in the faces otherwise). Fresnel
    coefficients of a half-space (Sionna uses a slab of the wall's thickness; for the 1 m concrete
    of ``validate-world`` the two differ by ``e^{-13}``).

    References
    ----------
    .. [1] R. G. Kouyoumjian, P. H. Pathak (1974), *Proc. IEEE* 62 (11), 1448-1461.
    .. [2] R. J. Luebbers (1984), *IEEE Trans. Antennas Propag.* 32 (1), 70-76.
    .. [3] NVIDIA Sionna RT 2.2.0 (Apache-2.0), ``sionna/rt/radio_materials/radio_material.py``.
    """
    k = 2.0 * np.pi / wavelength_m
    ext = n * np.pi
    ki, ko, edge, n0, nn = (np.asarray(a, float) for a in (ki, ko, edge, n0, nn))
    s1, s2 = np.asarray(s1, float), np.asarray(s2, float)

    def angle(d, sign):  # round the edge from face 0, in [0, 2 pi)
        t0 = _unit(np.cross(n0, edge))
        dp = _unit(d - _dot(d, edge)[..., None] * edge)
        a = np.arccos(np.clip(sign * _dot(dp, t0), -1.0, 1.0))
        return np.where(sign * _dot(dp, n0) >= 0, a, 2.0 * np.pi - a)

    swap = angle(ki, -1.0) > ext / 2  # face 0: the face the source sees more squarely
    n0, nn = np.where(swap[..., None], nn, n0), np.where(swap[..., None], n0, nn)
    edge = np.where(swap[..., None], -edge, edge)
    phi_i, phi_d = angle(ki, -1.0), angle(ko, 1.0)
    sin_b = np.sqrt(np.maximum(1.0 - _dot(ki, edge) ** 2, 1e-30))
    kl = k * s1 * s2 / (s1 + s2) * sin_b**2
    c = -np.exp(-0.25j * np.pi) / (2 * n * np.sqrt(2 * np.pi * k) * sin_b)

    def term(sign, beta):
        nearest = np.round((beta + sign * np.pi) / (2 * ext))
        a = 2.0 * np.cos(ext * nearest - beta / 2) ** 2
        return c * _cot_times_f((np.pi + sign * beta) / (2 * n), kl * a, n, kl)

    minus, plus = phi_d - phi_i, phi_d + phi_i
    d14 = term(1, minus) - term(-1, plus)
    d23 = term(-1, minus) - term(1, plus)
    phi_in = _unit(np.cross(ki, edge))

    def face_matrix(normal):
        te, tm = _fresnel_reflection(np.abs(_dot(ki, normal)), eta)
        fresnel = np.zeros(te.shape + (2, 2), complex)
        fresnel[..., 0, 0], fresnel[..., 1, 1] = te, tm
        basis = _unit(np.cross(ki, normal))
        k_sb = ki - 2.0 * _dot(ki, normal)[..., None] * normal
        phi_sb = -_unit(np.cross(k_sb, edge))
        return _jones_rotator(k_sb, basis, phi_sb) @ fresnel @ _jones_rotator(ki, phi_in, basis)

    r_0, r_n = face_matrix(n0), face_matrix(nn)
    r_n = np.where((ext > np.pi + phi_i)[..., None, None], -np.eye(2), r_n)
    d = r_0 * d14[..., None, None] + r_n * d23[..., None, None]
    return 0.5 * np.sum(np.abs(d) ** 2, axis=(-2, -1)) * (s1 + s2) / (s1 * s2)
