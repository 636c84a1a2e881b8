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
    eta = complex_permittivity(material, frequency_hz)
    psi = np.asarray(grazing_rad, dtype=float)
    sin, cos2 = np.sin(psi), np.cos(psi) ** 2
    root = np.sqrt(eta - cos2)
    te = (sin - root) / (sin + root)
    tm = (eta * sin - root) / (eta * sin + root)
    return 0.5 * (np.abs(te) ** 2 + np.abs(tm) ** 2)
