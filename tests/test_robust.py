"""Robust statistics (giirs.robust) against numpy's own median on tie-heavy data."""

import numpy as np
import pytest

from giirs.robust import mad_sigma, median, row_mad_sigmas, row_medians


def test_partition_medians_equal_numpy_median():
    rng = np.random.default_rng(7)
    for n in (1, 2, 3, 10, 11, 264):
        values = rng.integers(0, 6, size=(5, n)).astype(np.float32)  # many ties
        np.testing.assert_array_equal(row_medians(values), np.median(values, axis=1))
        assert median(values[0]) == np.median(values[0])
        assert mad_sigma(values) == pytest.approx(
            1.4826 * np.median(np.abs(values - np.median(values))), rel=1e-6)


def test_row_mad_sigmas_are_mad_sigma_of_each_row_to_the_bit():
    rng = np.random.default_rng(3)
    for n in (1, 2, 11, 264, 5544):
        # Eq. 4 means of integer frames: float32 values on a 1/19 grid, many ties, and even
        # counts whose middle pair averages to a value float32 cannot hold
        values = (rng.integers(0, 400, size=(6, n)) / 19.0).astype(np.float32)
        expected = np.array([mad_sigma(row) for row in values])
        np.testing.assert_array_equal(row_mad_sigmas(values), expected)
    ints = rng.integers(0, 9, size=(4, 10))
    np.testing.assert_array_equal(row_mad_sigmas(ints), [mad_sigma(r) for r in ints])
