"""Units and physical constants.

Linear SI inside computations; logarithmic quantities carry a ``_db`` / ``_dbm`` suffix and appear
only at interfaces. A channel *gain* is a negative dB number (gain = -path loss).
"""

from __future__ import annotations

import numpy as np

from ckmtool.errors import UserError

SPEED_OF_LIGHT_MPS = 299_792_458.0
"""Speed of light in vacuum. [m/s]"""

EPSILON_0_F_PER_M = 8.8541878128e-12
"""Vacuum permittivity eps0 (CODATA 2018). [F/m]"""


def db_to_linear(value_db):
    """Power ratio from decibels: ``10 ** (x / 10)``."""
    return np.power(10.0, np.asarray(value_db, dtype=float) / 10.0)


def linear_to_db(value):
    """Decibels from a power ratio: ``10 log10(x)``."""
    return 10.0 * np.log10(np.asarray(value, dtype=float))


def dbm_to_watt(power_dbm):
    """Power in watts from dBm: ``10 ** ((P - 30) / 10)``. [W]"""
    return np.power(10.0, (np.asarray(power_dbm, dtype=float) - 30.0) / 10.0)


def watt_to_dbm(power_w):
    """Power in dBm from watts: ``10 log10(P) + 30``. [dBm]"""
    return 10.0 * np.log10(np.asarray(power_w, dtype=float)) + 30.0


def wavelength_m(frequency_hz: float) -> float:
    """Free-space wavelength ``c / f``. [m]"""
    if not frequency_hz > 0:
        raise UserError(f"frequency_hz must be > 0, got {frequency_hz}")
    return SPEED_OF_LIGHT_MPS / frequency_hz


def free_space_path_loss_db(distance_m, frequency_hz: float):
    """Free-space path loss (Friis). [dB]

    Also exported as ``ckmtool.channel.free_space_path_loss_db`` (the world model's first term).

    Parameters
    ----------
    distance_m : array_like
        Transmitter-receiver distance, > 0. [m]
    frequency_hz : float
        Carrier frequency. [Hz]

    Returns
    -------
    numpy.ndarray
        Path loss (positive), same shape as ``distance_m``. [dB]

    Notes
    -----
    .. math::

        L_\\mathrm{FS} = 20 \\log_{10} \\frac{4 \\pi d f}{c}

    Example: 100 m at 2 GHz gives 78.46 dB. The world model floors ``d`` at 1 m.

    References
    ----------
    .. [1] ITU-R P.525-4 (2019), *Calculation of free-space attenuation*, eq. (4).
    """
    d = np.asarray(distance_m, dtype=float)
    return 20.0 * np.log10(4.0 * np.pi * d * frequency_hz / SPEED_OF_LIGHT_MPS)
