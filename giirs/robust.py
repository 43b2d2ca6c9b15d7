"""Robust statistics of the detector and the fits: medians and the MAD standard deviation.

They run a few dozen times per sequence on arrays of 20 to 10 000 values, where ``np.median``
is slow twice over: its checks weigh on small arrays, and for an even count it partitions at
two ranks, which is slow on data with many ties (integer counts and their Eq. 4 means). Here
one ``np.partition`` at the middle rank does it, the lower middle value of an even count being
the largest of the first half. Inputs are finite. (Figures: docs/performance.md.)
"""

from __future__ import annotations

import numpy as np

__all__ = ["median", "row_medians", "mad_sigma", "row_mad_sigmas"]

#: Ratio of the standard deviation to the median absolute deviation of a normal distribution.
MAD_TO_SIGMA = 1.4826


def median(values: np.ndarray) -> float:
    """Median of all values (the same number as ``np.median`` for finite data).

    Parameters
    ----------
    values : ndarray
        Any shape, finite, at least one value.

    Returns
    -------
    float
    """
    v = np.ravel(values)
    k = v.size // 2
    part = np.partition(v, k)
    if v.size % 2:
        return float(part[k])
    return 0.5 * (float(part[:k].max()) + float(part[k]))


def row_medians(values: np.ndarray, overwrite: bool = False) -> np.ndarray:
    """Median of each row of a 2-D array (``np.median(values, axis=1)`` for finite data).

    Parameters
    ----------
    values : ndarray, shape (n, m), m >= 1
    overwrite : bool
        Partition ``values`` in place (C-contiguous only), as ``np.median``'s
        ``overwrite_input``: no copy.

    Returns
    -------
    ndarray, shape (n,)
    """
    k = values.shape[1] // 2
    if overwrite:
        values.partition(k, axis=1)
        part = values
    else:
        part = np.partition(values, k, axis=1)
    if values.shape[1] % 2:
        return part[:, k]
    return 0.5 * (part[:, :k].max(axis=1) + part[:, k])


def mad_sigma(values: np.ndarray) -> float:
    """Robust standard deviation 1.4826 * median(|v - median(v)|) of all values.

    Parameters
    ----------
    values : ndarray
        Any shape, finite.

    Returns
    -------
    float
        Equal to the standard deviation for normal data; blind to a few outliers (stars,
        impulse hits) among many values.
    """
    v = np.ravel(values)
    return MAD_TO_SIGMA * median(np.abs(v - median(v)))


def _row_medians_float64(values: np.ndarray) -> np.ndarray:
    """Row medians formed as :func:`median` forms them (the middle pair averaged in float64)."""
    k = values.shape[1] // 2
    part = np.partition(values, k, axis=1)
    upper = part[:, k].astype(np.float64)
    if values.shape[1] % 2:
        return upper
    return 0.5 * (part[:, :k].max(axis=1).astype(np.float64) + upper)


def row_mad_sigmas(values: np.ndarray) -> np.ndarray:
    """:func:`mad_sigma` of each row of a 2-D array, in one pass over all rows.

    Bit for bit ``[mad_sigma(row) for row in values]``: the rows' medians are rounded to the
    data's dtype before the deviations are taken, as the scalar median is when it meets a
    float32 array.

    Parameters
    ----------
    values : ndarray, shape (n, m), m >= 1
        Finite.

    Returns
    -------
    ndarray of float64, shape (n,)
    """
    if values.dtype.kind != "f":
        values = values.astype(np.float64)
    centre = _row_medians_float64(values).astype(values.dtype)
    return MAD_TO_SIGMA * _row_medians_float64(np.abs(values - centre[:, None]))
