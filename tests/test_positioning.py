"""CEP error models against their defining statistics (n = 200 000 draws; tolerances ~4 standard errors)."""

import numpy as np
import pytest

from ckmtool.positioning import error_sigma_m, report_positions, sample_position_error
from ckmtool.scene import DEFAULT_SIZE_M

N = 200_000


def test_circular_convention_half_within_cep(rng):
    e = sample_position_error(5.0, N, "circular", rng)
    assert np.all(e[:, 2] == 0)
    r = np.hypot(e[:, 0], e[:, 1])
    assert np.mean(r <= 5.0) == pytest.approx(0.5, abs=0.005)


def test_spherical_convention_half_within_cep(rng):
    e = sample_position_error(5.0, N, "spherical", rng)
    assert np.mean(np.linalg.norm(e, axis=1) <= 5.0) == pytest.approx(0.5, abs=0.005)


def test_paper_convention_is_per_axis_and_wider(rng):
    e = sample_position_error(5.0, N, "paper", rng)
    assert error_sigma_m(5.0, "paper") == pytest.approx(5.0 / 0.6745)
    # CEP is the median of |error| on each axis ...
    for k in range(3):
        assert np.median(np.abs(e[:, k])) == pytest.approx(5.0, rel=0.01)
    # ... so the 3-D error radius has median 1.5382 / 0.6745 = 2.28 CEP
    assert np.median(np.linalg.norm(e, axis=1)) == pytest.approx(5.0 * 1.5382 / 0.6745, rel=0.01)
    np.testing.assert_allclose(e.mean(axis=0), 0.0, atol=4 * 7.41 / np.sqrt(N))


def test_zero_cep_gives_zeros_and_needs_no_rng():
    np.testing.assert_array_equal(sample_position_error(0.0, 7, "paper", None), np.zeros((7, 3)))


@pytest.mark.parametrize("cep", [-1.0, np.nan, np.inf])
def test_bad_cep_raises(cep, rng):
    with pytest.raises(ValueError, match="CEP must be"):
        sample_position_error(cep, 3, "paper", rng)


def test_unknown_convention(rng):
    with pytest.raises(ValueError, match="unknown CEP convention"):
        sample_position_error(1.0, 3, "manhattan", rng)


def test_reported_positions_are_clipped(rng):
    true = np.array([[0.0, 0.0, 0.0], [1000.0, 1000.0, 750.0]])
    rep = report_positions(true, 50.0, "paper", rng)
    assert (rep >= 0).all() and (rep <= [1000, 1000, 750]).all()


def test_default_clip_box_is_the_default_scene(rng):
    far = np.array([[-100.0, -100.0, -100.0], [5000.0, 5000.0, 5000.0]])
    np.testing.assert_array_equal(report_positions(far, 0.0, "paper", rng), [[0, 0, 0], DEFAULT_SIZE_M])


def test_seeded():
    a = sample_position_error(3.0, 10, "paper", np.random.default_rng(1))
    b = sample_position_error(3.0, 10, "paper", np.random.default_rng(1))
    np.testing.assert_array_equal(a, b)
