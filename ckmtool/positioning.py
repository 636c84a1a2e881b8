"""Positioning (GPS) error models, parameterised by the circular error probable (CEP).

CEP is the radius within which half of the position fixes fall. Three conventions are offered:

``paper``
    Each of x, y, z gets independent N(0, sigma^2) with sigma = CEP / 0.6745, as the paper states
    ("sigma = CEP / 0.6745"). 0.6745 is the median of |N(0, 1)|, so this sigma makes CEP the median
    error *of one axis*; the 3-D error radius then has median 1.5382 sigma = 2.28 CEP, i.e. the
    reported positions are much further off than "CEP" suggests. Default, to reproduce the paper.
``circular``
    Horizontal 2-D error, sigma = CEP / 1.1774 per axis (1.1774 = sqrt(2 ln 2), the median of a
    Rayleigh(1) variable): exactly half of the fixes fall within CEP (the textbook GPS definition).
``spherical``
    3-D error, sigma = CEP / 1.5382 per axis (1.5382 = median of a chi(3) variable): half of the
    fixes fall within a sphere of radius CEP ("SEP").

References: van Diggelen, "GNSS Accuracy: Lies, Damn Lies, and Statistics", GPS World (2007);
the paper, Sec. III-A.
"""

from __future__ import annotations

import numpy as np

from ckmtool.errors import UserError
from ckmtool.scene import DEFAULT_SIZE_M

CONVENTIONS = ("paper", "circular", "spherical")

# sigma = CEP / divisor; the third column says which axes are perturbed.
_DIVISOR = {"paper": 0.6745, "circular": 1.1774, "spherical": 1.5382}
_AXES = {"paper": 3, "circular": 2, "spherical": 3}


def error_sigma_m(cep_m: float, convention: str = "paper") -> float:
    """Per-axis standard deviation of the error for a CEP under a convention. [m]"""
    _check(cep_m, convention)
    return float(cep_m) / _DIVISOR[convention]


def sample_position_error(
    cep_m: float, n: int, convention: str = "paper", rng: np.random.Generator | None = None
) -> np.ndarray:
    """Draw ``n`` position errors ``[n, 3]`` (x, y, z) in metres for a given CEP.

    ``cep_m = 0`` gives zeros; a negative or non-finite CEP raises ``ValueError``. With the
    ``circular`` convention the z error is 0.
    """
    _check(cep_m, convention)
    if n < 0:
        raise UserError(f"n must be >= 0, got {n}")
    out = np.zeros((n, 3))
    if cep_m == 0 or n == 0:
        return out
    if rng is None:
        raise UserError("rng is required when cep_m > 0 (randomness is always passed in)")
    k = _AXES[convention]
    out[:, :k] = rng.normal(0.0, error_sigma_m(cep_m, convention), size=(n, k))
    return out


def report_positions(
    true_m: np.ndarray,
    cep_m: float,
    convention: str,
    rng: np.random.Generator | None,
    size_m=DEFAULT_SIZE_M,
) -> np.ndarray:
    """Reported (erroneous) positions: true positions plus CEP error, clipped to the scene box."""
    true_m = np.asarray(true_m, dtype=float).reshape(-1, 3)
    noisy = true_m + sample_position_error(cep_m, len(true_m), convention, rng)
    return np.clip(noisy, 0.0, np.asarray(size_m, dtype=float))


def _check(cep_m: float, convention: str) -> None:
    if convention not in _DIVISOR:
        raise UserError(f"unknown CEP convention {convention!r}; choose one of {', '.join(CONVENTIONS)}")
    if not np.isfinite(cep_m) or cep_m < 0:
        raise UserError(f"CEP must be a finite number >= 0 m, got {cep_m}")
