"""The world model's closed-form propagation formulas (float64, array in, array out).

Free-space loss, single knife-edge diffraction, Weissberger foliage loss and the Fresnel power
reflection coefficient of the ground. The vectorised float32 kernel (``_kernel.py``) evaluates the
same formulas inline for speed; the tests check the two against each other.
"""

from __future__ import annotations

import numpy as np

from ckmtool.channel.materials import ITU_P2040, complex_permittivity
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
    d = np.maximum(np.asarray(depth_m, dtype=float), 0.0)
    ff = (frequency_hz / 1e9) ** _WB_FEXP
    loss = np.atleast_1d(_WB_LINEAR * ff * d)
    deep = np.atleast_1d(d > _WB_BREAK_M)
    loss[deep] = _WB_POWER * ff * np.power(np.atleast_1d(d)[deep], _WB_DEXP)
    loss = loss.reshape(d.shape)
    return loss if cap_db is None else np.minimum(loss, cap_db)


def ground_reflection_coefficient(grazing_rad, frequency_hz: float, material=MEDIUM_DRY_GROUND):
    """Polarisation-averaged Fresnel power reflection coefficient of flat ground. [-]

    Parameters
    ----------
    grazing_rad : array_like
        Grazing angle ``psi`` between the ray and the ground. [rad]
    frequency_hz : float
        Carrier frequency. [Hz]
    material : tuple of 4 floats
        ITU-R P.2040 ``(a, b, c, d)`` of the ground (:data:`ckmtool.channel.materials.ITU_P2040`);
        default "medium dry ground".

    Returns
    -------
    numpy.ndarray
        ``(|Gamma_TE|^2 + |Gamma_TM|^2) / 2`` in ``[0, 1]``, same shape as ``grazing_rad``. [-]

    Notes
    -----
    Fresnel coefficients of a dielectric half-space with complex relative permittivity
    ``eta = eps_r - j sigma / (2 pi f eps0)`` (:func:`~ckmtool.channel.materials.complex_permittivity`):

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


def wedge_diffraction_power(phi_i, phi_d, s1, s2, sin_beta, wavelength_m, eta, n=1.5):
    """Polarisation-averaged power of the ray diffracted by a finitely conducting wedge (UTD). [-]

    Parameters
    ----------
    phi_i, phi_d : array_like
        Angles of the source and of the receiver round the edge, measured from face 0 through the
        open space, in ``[0, n pi]``. [rad]
    s1, s2 : array_like
        Distances source -> diffraction point and diffraction point -> receiver. [m]
    sin_beta : array_like
        Sine of the angle ``beta_0`` between the incident ray and the edge. [-]
    wavelength_m : float
        Wavelength. [m]
    eta : complex
        Complex relative permittivity of both faces
        (:func:`~ckmtool.channel.materials.complex_permittivity`).
    n : float
        Exterior angle over pi: 1.5 for a right-angled building corner, 2 for a half-plane.

    Returns
    -------
    numpy.ndarray
        ``(|D_perp|^2 + |D_par|^2) / 2 * (s1 + s2) / (s1 s2)``: the diffracted power over the
        free-space power at the unfolded length ``s1 + s2``. [-]

    Notes
    -----
    ITU-R P.526-15 section 6 (Luebbers' coefficient for a lossy wedge):

    .. math::

        D = \\frac{-e^{-j\\pi/4}}{2n\\sqrt{2\\pi k}\\sin\\beta_0}\\Big[
            \\cot\\tfrac{\\pi + (\\phi - \\phi')}{2n} F(kLa^+(\\phi - \\phi'))
          + \\cot\\tfrac{\\pi - (\\phi - \\phi')}{2n} F(kLa^-(\\phi - \\phi'))
          + R_0 \\cot\\tfrac{\\pi - (\\phi + \\phi')}{2n} F(kLa^-(\\phi + \\phi'))
          + R_n \\cot\\tfrac{\\pi + (\\phi + \\phi')}{2n} F(kLa^+(\\phi + \\phi'))\\Big]

    with ``L = s1 s2 sin^2(beta_0) / (s1 + s2)``, ``a^pm(b) = 2 cos^2((2 n pi N^pm - b) / 2)``,
    ``N^pm`` the integers nearest to ``(b pm pi) / (2 n pi)``, ``F`` = :func:`utd_transition`, and
    ``R_0, R_n`` the Fresnel coefficients (perpendicular, parallel) of face 0 at the source's angle
    ``phi'`` and of face n at the receiver's angle ``n pi - phi``. The grazing sine on a face is
    taken as ``|sin(angle)| sin(beta_0)`` (the ray's angle to the face's plane, so ``|R| <= 1``
    also where P.526's angle exceeds ``pi / 2``). A cotangent at a shadow or reflection boundary
    exactly is evaluated a hair off it (``cot F`` has a finite limit there). For a perfectly
    conducting half-plane (``n = 2``) in the paraxial shadow this is the knife edge's ``J(v)``
    within 0.2 dB for ``v <= 2`` (tests).

    References
    ----------
    .. [1] R. G. Kouyoumjian, P. H. Pathak (1974), *Proc. IEEE* 62 (11), 1448-1461.
    .. [2] R. J. Luebbers (1984), "Finite conductivity uniform GTD versus knife edge diffraction in
       prediction of propagation path loss", *IEEE Trans. Antennas Propag.* 32 (1), 70-76.
    .. [3] ITU-R P.526-15 (2019), *Propagation by diffraction*, section 6.
    """
    k = 2.0 * np.pi / wavelength_m
    pi = np.pi
    phi_i, phi_d = np.asarray(phi_i, float), np.asarray(phi_d, float)
    s1, s2, sin_beta = (np.asarray(a, float) for a in (s1, s2, sin_beta))
    kl = k * s1 * s2 * sin_beta**2 / (s1 + s2)

    def term(sign, beta):
        nn = np.round((beta + sign * pi) / (2 * n * pi))
        a = 2.0 * np.cos((2 * n * pi * nn - beta) / 2) ** 2
        tan = np.tan((pi + sign * beta) / (2 * n))
        tan = np.where(np.abs(tan) < 1e-12, 1e-12, tan)
        return utd_transition(kl * a) / tan

    minus, plus = phi_d - phi_i, phi_d + phi_i
    incident = term(1, minus) + term(-1, minus)
    face_0, face_n = term(-1, plus), term(1, plus)
    r0 = _fresnel_reflection(np.abs(np.sin(phi_i)) * sin_beta, eta)
    rn = _fresnel_reflection(np.abs(np.sin(n * pi - phi_d)) * sin_beta, eta)
    scale = 1.0 / (2 * n * np.sqrt(2 * pi * k) * sin_beta) ** 2
    power = sum(np.abs(incident + a * face_0 + b * face_n) ** 2 for a, b in zip(r0, rn, strict=True)) / 2
    return scale * power * (s1 + s2) / (s1 * s2)
