"""Electrical properties of materials, ITU-R P.2040-3 Table 3 (the layout of Sionna RT's ``itu.py``).

Each material maps frequency ranges ``(f_min, f_max)`` in GHz to the four coefficients
``(a, b, c, d)`` of the P.2040 model

.. math::

    \\varepsilon_r' = a f^b, \\qquad \\sigma = c f^d \\;[\\mathrm{S/m}], \\qquad
    \\eta = \\varepsilon_r' - j\\,\\frac{\\sigma}{2\\pi f \\varepsilon_0}
         = \\varepsilon_r' - j\\,17.98\\,\\frac{\\sigma}{f_\\mathrm{GHz}}

with ``f`` in GHz. The ranges of the three ground types are hard limits of the recommendation; the
others are the ranges of the measurements behind the fits. Values outside every range of a material
are refused (:func:`material_properties` raises ``ValueError``).

References
----------
.. [1] ITU-R P.2040-3 (2023), *Effects of building materials and structures on radiowave
   propagation above about 100 MHz*, section 2.1.4, eq. (9b) and Table 3.
"""

from __future__ import annotations

import math

from ckmtool.errors import UserError
from ckmtool.units import EPSILON_0_F_PER_M

__all__ = [
    "ITU_P2040",
    "P2040_CONDUCTIVITY_FACTOR",
    "complex_permittivity",
    "material_coefficients",
    "material_properties",
]

# Structure:
#   material_name: {(min_freq [GHz], max_freq [GHz]): (a, b, c, d)}
# A subset of ITU-R P.2040-3 Table 3 (copied from Sionna RT, src/sionna/rt/radio_materials/itu.py).
ITU_P2040: dict[str, dict[tuple[float, float], tuple[float, float, float, float]]] = {
    "vacuum": {(0.001, 100.0): (1.0, 0.0, 0.0, 0.0)},
    "concrete": {(1.0, 100.0): (5.24, 0.0, 0.0462, 0.7822), (110.0, 330.0): (5.17, 0.0, 0.0145, 1.0900)},
    "brick": {(1.0, 40.0): (3.91, 0.0, 0.0238, 0.16), (110.0, 330.0): (4.15, 0.0, 0.0006, 1.5712)},
    "plasterboard": {
        (1.0, 100.0): (2.73, 0.0, 0.0085, 0.9395),
        (110.0, 330.0): (2.56, 0.0, 0.0001, 1.7799),
        (100.0, 400.0): (2.65, 0.0, 0.0002, 1.598),
    },
    "wood": {
        (0.001, 100.0): (1.99, 0.0, 0.0047, 1.0718),
        (110.0, 330.0): (1.82, 0.0, 0.0040, 1.0761),
        (100.0, 400.0): (2.1183, 0.0, 0.0055, 1.1113),
    },
    "glass": {
        (0.1, 100.0): (6.31, 0.0, 0.0036, 1.3394),
        (220.0, 450.0): (5.79, 0.0, 0.0004, 1.658),
        (100.0, 400.0): (6.5767, 0.0, 0.0012, 1.4697),
    },
    "plywood": {
        (1.0, 40.0): (2.71, 0.0, 0.33, 0.0),
        (110.0, 330.0): (1.94, 0.0, 0.0067, 0.9982),
        (100.0, 400.0): (2.17, 0.0, 0.0063, 1.045),
    },
    "marble": {
        (1.0, 60.0): (7.074, 0.0, 0.0055, 0.9262),
        (110.0, 330.0): (7.94, 0.0, 0.0001, 1.7330),
        (100.0, 400.0): (8.62, 0.0, 0.0027, 1.15),
    },
    "metal": {(1.0, 100.0): (1.0, 0.0, 1e7, 0.0)},
    "very_dry_ground": {(1.0, 10.0): (3.0, 0.0, 0.00015, 2.52)},
    "medium_dry_ground": {(1.0, 10.0): (15.0, -0.1, 0.035, 1.63)},
    "wet_ground": {(1.0, 10.0): (30.0, -0.4, 0.15, 1.30)},
}
"""ITU-R P.2040-3 Table 3: ``{name: {(f_min [GHz], f_max [GHz]): (a, b, c, d)}}``."""

P2040_CONDUCTIVITY_FACTOR = 17.98
"""``1 / (2 pi eps0 1e9)`` rounded as ITU-R P.2040-3 eq. (9b) writes it: ``eps'' = 17.98 sigma / f``
(f in GHz). [Ohm m GHz]

The unrounded value, ``1 / (2 pi EPSILON_0_F_PER_M 1e9) = 17.9751``, differs by 2.7e-4 relative; the
rounded value is kept because the world model's published results were computed with it (the
ground ray would change in the last digits). :func:`_derived_conductivity_factor` gives the
unrounded one; a test checks that 17.98 is it to four significant digits."""


def _derived_conductivity_factor() -> float:
    """``1 / (2 pi eps0 1e9)``, the factor that turns ``sigma / f_GHz`` into ``eps''``. [Ohm m GHz]"""
    return 1.0 / (2.0 * math.pi * EPSILON_0_F_PER_M * 1e9)


def material_coefficients(name: str, frequency_hz: float) -> tuple[float, float, float, float]:
    """ITU-R P.2040 coefficients ``(a, b, c, d)`` of material ``name`` at ``frequency_hz``.

    Parameters
    ----------
    name : str
        A key of :data:`ITU_P2040`, e.g. ``"medium_dry_ground"``.
    frequency_hz : float
        Carrier frequency. [Hz]

    Returns
    -------
    tuple of 4 floats
        ``(a, b, c, d)`` of the first tabulated range that holds ``frequency_hz``.

    Raises
    ------
    ValueError
        For an unknown material or a frequency outside every tabulated range of it.
    """
    if name not in ITU_P2040:
        raise UserError(f"unknown ITU-R P.2040 material {name!r}; known: {sorted(ITU_P2040)}")
    f_ghz = frequency_hz / 1e9
    for (f_min, f_max), coefficients in ITU_P2040[name].items():
        if f_min <= f_ghz <= f_max:
            return coefficients
    ranges = ", ".join(f"{lo:g}-{hi:g} GHz" for lo, hi in ITU_P2040[name])
    raise UserError(f"ITU-R P.2040 material {name!r} is tabulated for {ranges} only, got {f_ghz:g} GHz")


def material_properties(name: str, frequency_hz: float) -> tuple[float, float]:
    """Relative permittivity and conductivity of an ITU-R P.2040 material.

    Parameters
    ----------
    name : str
        A key of :data:`ITU_P2040`.
    frequency_hz : float
        Carrier frequency. [Hz]

    Returns
    -------
    eps_r : float
        Real part of the relative permittivity. [-]
    sigma_s_per_m : float
        Conductivity. [S/m]

    Raises
    ------
    ValueError
        For an unknown material or a frequency outside its tabulated ranges.

    Notes
    -----
    .. math::

        \\varepsilon_r' = a f^b, \\qquad \\sigma = c f^d \\qquad (f \\text{ in GHz})

    References
    ----------
    .. [1] ITU-R P.2040-3 (2023), section 2.1.4 and Table 3.
    """
    a, b, c, d = material_coefficients(name, frequency_hz)
    f_ghz = frequency_hz / 1e9
    return a * f_ghz**b, c * f_ghz**d


def complex_permittivity(coefficients, frequency_hz: float) -> complex:
    """Complex relative permittivity ``eta`` of a P.2040 material given by its coefficients.

    Parameters
    ----------
    coefficients : tuple of 4 floats
        ITU-R P.2040 ``(a, b, c, d)``, e.g. ``ITU_P2040["medium_dry_ground"][(1.0, 10.0)]`` or
        :func:`material_coefficients` (which checks the frequency range; this function does not).
    frequency_hz : float
        Carrier frequency. [Hz]

    Returns
    -------
    complex
        ``eta = eps_r' - j eps_r''``. [-]

    Notes
    -----
    .. math::

        \\eta = a f^b - j\\,17.98\\,\\frac{c f^d}{f} \\qquad (f \\text{ in GHz})

    References
    ----------
    .. [1] ITU-R P.2040-3 (2023), section 2.1.4, eq. (9b) and Table 3.
    """
    a, b, c, d = coefficients
    f_ghz = frequency_hz / 1e9
    return a * f_ghz**b - 1j * P2040_CONDUCTIVITY_FACTOR * c * f_ghz**d / f_ghz
