"""Pixel geometry of DESIGN.md section 1: which pixel holds a position, and whether a position
is on the detector.

Pixel (i, j) has its centre at (x = i, y = j) and covers [i - 0.5, i + 0.5) x [j - 0.5, j + 0.5).
So a position x lies in pixel floor(x + 0.5) (a position on a pixel edge belongs to the pixel
above it: halves round up, not to even), and it is on a detector of N pixels along that axis
iff -0.5 <= x < N - 0.5. Every rounding of a position to its pixel and every on-the-detector
test in giirs goes through :func:`pixel_index` and :func:`on_axis` / :func:`on_detector`, and
every pixel-integrated model takes its pixel boundaries from :func:`pixel_edges`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from giirs import instrument

__all__ = ["pixel_index", "pixel_edges", "on_axis", "on_detector"]


def pixel_index(x: Any) -> Any:
    """Index of the pixel that holds position ``x``: floor(x + 0.5).

    Parameters
    ----------
    x : float or ndarray
        Positions along one axis, pixels; finite.

    Returns
    -------
    int or ndarray of int
        A Python int for a Python or float64 scalar, integers of the shape of ``x`` else.
    """
    if isinstance(x, (float, int)):  # Python and numpy float64 scalars (np.ndim costs more)
        return math.floor(x + 0.5)
    return np.floor(x + 0.5).astype(int)


def pixel_edges(first: Any, count: int) -> np.ndarray:
    """The count + 1 boundaries of ``count`` contiguous pixels from pixel ``first`` on.

    Parameters
    ----------
    first : int or ndarray of int
        Index of the first pixel (an array gives one row of boundaries per entry).
    count : int
        Number of pixels.

    Returns
    -------
    ndarray, shape (..., count + 1)
        first - 0.5, first + 0.5, ..., first + count - 0.5, pixels.
    """
    if isinstance(first, int):  # one row: no broadcasting needed
        return np.arange(first, first + count + 1) - 0.5
    return np.asarray(first)[..., None] + np.arange(count + 1) - 0.5


def on_axis(x: Any, n: int, margin: float = 0.0) -> Any:
    """True where ``x`` lies on an axis of ``n`` pixels, at least ``margin`` pixels inside.

    The axis covers [-0.5, n - 0.5); a negative ``margin`` widens it. NaN is never on it.

    Parameters
    ----------
    x : float or ndarray
        Positions, pixels.
    n : int
        Pixels along the axis.
    margin : float
        Distance to keep from both ends, pixels.

    Returns
    -------
    bool or ndarray of bool
    """
    return (x >= margin - 0.5) & (x < n - 0.5 - margin)


def on_detector(
    x: Any, y: Any, shape: tuple[int, int] = instrument.FRAME_SHAPE, margin: float = 0.0
) -> Any:
    """True where (x, y) lies on a detector of ``shape`` pixels (:func:`on_axis` on both axes).

    Parameters
    ----------
    x, y : float or ndarray
        Positions, pixels (broadcast together).
    shape : (int, int)
        Pixels along x and y; default the GIIRS frame, 256 x 330.
    margin : float
        Distance to keep from every edge, pixels (negative: a border around the detector).

    Returns
    -------
    bool or ndarray of bool
    """
    return on_axis(x, shape[0], margin) & on_axis(y, shape[1], margin)
