"""ITU-R P.2040 material table: values, frequency ranges, the 17.98 factor, Fresnel reflection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ckmtool.channel import (
    ITU_P2040,
    ChannelParams,
    complex_permittivity,
    ground_reflection_coefficient,
    material_coefficients,
    material_properties,
)
from ckmtool.materials import P2040_CONDUCTIVITY_FACTOR, _derived_conductivity_factor


def test_medium_dry_ground_is_the_default_ground():
    assert ITU_P2040["medium_dry_ground"] == {(1.0, 10.0): (15.0, -0.1, 0.035, 1.63)}
    assert ChannelParams().ground_material == (15.0, -0.1, 0.035, 1.63)
    assert material_coefficients("medium_dry_ground", 2e9) == ChannelParams().ground_material
    psi = np.linspace(0.0, 1.5, 7)
    assert np.array_equal(
        ground_reflection_coefficient(psi, 2e9),
        ground_reflection_coefficient(psi, 2e9, (15.0, -0.1, 0.035, 1.63)),
    )


def test_material_properties_hand_values():
    eps_r, sigma = material_properties("medium_dry_ground", 2e9)
    assert eps_r == pytest.approx(15.0 * 2.0**-0.1)  # 13.996
    assert sigma == pytest.approx(0.035 * 2.0**1.63)  # 0.1084 S/m
    assert material_properties("concrete", 30e9) == pytest.approx((5.24, 0.0462 * 30.0**0.7822))
    assert material_properties("concrete", 200e9) == pytest.approx((5.17, 0.0145 * 200.0**1.09))


@pytest.mark.parametrize("name, f_hz", [("medium_dry_ground", 0.5e9), ("wet_ground", 28e9), ("brick", 60e9)])
def test_out_of_range_frequencies_are_refused(name, f_hz):
    with pytest.raises(ValueError, match="tabulated for"):
        material_coefficients(name, f_hz)
    with pytest.raises(ValueError, match="tabulated for"):
        material_properties(name, f_hz)


def test_unknown_material_is_refused():
    with pytest.raises(ValueError, match="unknown ITU-R P.2040 material"):
        material_coefficients("dry_sand", 2e9)


def test_table_is_well_formed():
    for name, ranges in ITU_P2040.items():
        for (f_min, f_max), coefficients in ranges.items():
            assert 0 < f_min < f_max, name
            assert len(coefficients) == 4 and coefficients[0] > 0 and coefficients[2] >= 0, name


def test_17_98_is_one_over_two_pi_eps0_in_ghz():
    # ITU-R P.2040 writes eps'' = 17.98 sigma / f_GHz; 1 / (2 pi eps0 1e9) = 17.9751 (four digits: 17.98)
    assert _derived_conductivity_factor() == pytest.approx(17.9751, abs=1e-4)
    assert P2040_CONDUCTIVITY_FACTOR == round(_derived_conductivity_factor(), 2)
    assert P2040_CONDUCTIVITY_FACTOR == pytest.approx(_derived_conductivity_factor(), rel=3e-4)


def test_complex_permittivity_matches_its_parts():
    eps_r, sigma = material_properties("wet_ground", 3e9)
    eta = complex_permittivity(ITU_P2040["wet_ground"][(1.0, 10.0)], 3e9)
    assert eta.real == pytest.approx(eps_r)
    assert eta.imag == pytest.approx(-P2040_CONDUCTIVITY_FACTOR * sigma / 3.0)


def test_fresnel_limits():
    wet = ITU_P2040["wet_ground"][(1.0, 10.0)]
    # grazing incidence reflects everything; normal incidence gives |(1 - sqrt(eta)) / (1 + sqrt(eta))|^2
    assert ground_reflection_coefficient(0.0, 3e9, wet) == pytest.approx(1.0)
    root = np.sqrt(complex_permittivity(wet, 3e9))
    normal = abs((1 - root) / (1 + root)) ** 2
    assert ground_reflection_coefficient(math.pi / 2, 3e9, wet) == pytest.approx(normal)
    assert 0.0 < normal < 1.0


@pytest.mark.parametrize(
    "name, eps, sigma",
    [
        # by hand at 2.4 GHz: sigma = c f^d; 2.4^1.3394 = 3.2305, 2.4^0.9262 = 2.2498, 2.4^1.0718 = 2.5557
        ("glass", 6.31, 0.0036 * 3.2305),
        ("marble", 7.074, 0.0055 * 2.2498),
        ("wood", 1.99, 0.0047 * 2.5557),
        ("plywood", 2.71, 0.33),
    ],
)
def test_facade_materials_of_the_city_scenes(name, eps, sigma):
    """The materials Sionna RT's city scenes give their walls (P.2040-3 Table 3, first range)."""
    got_eps, got_sigma = material_properties(name, 2.4e9)
    assert got_eps == pytest.approx(eps, rel=1e-12) and got_sigma == pytest.approx(sigma, rel=2e-4)
