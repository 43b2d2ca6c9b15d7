"""Robust statistics (giirs.robust) against numpy's own median on tie-heavy data."""

import numpy as np
import pytest

from giirs.robust import mad_sigma, median, row_medians


def test_partition_medians_equal_numpy_median():
    rng = np.random.default_rng(7)
    for n in (1, 2, 3, 10, 11, 264):
        values = rng.integers(0, 6, size=(5, n)).astype(np.float32)  # many ties
        np.testing.assert_array_equal(row_medians(values), np.median(values, axis=1))
        assert median(values[0]) == np.median(values[0])
        assert mad_sigma(values) == pytest.approx(
            1.4826 * np.median(np.abs(values - np.median(values))), rel=1e-6)
