"""Preprocessing of a star image (chapter Section 2.4.1): low-pass templates, a global threshold
from multi-window background sampling, and connected-component star spots.

The chapter's one-pass labeller (copy the marker from above or left, merge equivalent markers)
is 4-connected component labelling; ``scipy.ndimage.label`` does it. Spots with fewer pixels
than a minimum are dropped as noise (spot 4 of Fig. 2.12).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import ndimage

__all__ = [
    "GAUSS_TEMPLATE_3X3",
    "BackgroundEstimate",
    "Spots",
    "mean_filter",
    "gaussian_filter",
    "estimate_background",
    "segment_spots",
    "cut_windows",
]

#: The 3 x 3 Gaussian (binomial) low-pass template, normalised to 1.
GAUSS_TEMPLATE_3X3: np.ndarray = np.outer([1.0, 2.0, 1.0], [1.0, 2.0, 1.0]) / 16.0
#: Multiples of the noise's standard deviation above the background mean for the global
#: threshold ("the background mean plus five times the standard deviation of noise").
THRESHOLD_SIGMAS: float = 5.0
#: 4-connectivity, the chapter's labeller (neighbours above and to the left).
FOUR_CONNECTED: np.ndarray = ndimage.generate_binary_structure(2, 1)


def mean_filter(image: np.ndarray, size: int = 3) -> np.ndarray:
    """Neighbourhood average over a ``size`` x ``size`` template (edges reflected)."""
    return ndimage.uniform_filter(np.asarray(image, dtype=float), size=size, mode="reflect")


def gaussian_filter(image: np.ndarray) -> np.ndarray:
    """The 3 x 3 Gaussian template :data:`GAUSS_TEMPLATE_3X3` (edges reflected)."""
    return ndimage.correlate(np.asarray(image, dtype=float), GAUSS_TEMPLATE_3X3, mode="reflect")


@dataclasses.dataclass(frozen=True)
class BackgroundEstimate:
    """Background of an image from multi-window sampling.

    Attributes
    ----------
    mean : float
        Background level, counts (median of the windows' means).
    sigma : float
        Noise standard deviation, counts (median of the windows' standard deviations).
    threshold : float
        Global threshold T = mean + k sigma, counts.
    """

    mean: float
    sigma: float
    threshold: float


def estimate_background(
    image: np.ndarray,
    *,
    windows: int = 16,
    size: int = 16,
    k: float = THRESHOLD_SIGMAS,
    rng: np.random.Generator | int | None = 0,
) -> BackgroundEstimate:
    """Global threshold by multi-window sampling (Section 2.4.1).

    ``windows`` windows of ``size`` x ``size`` pixels are placed at random; each gives a mean
    and a standard deviation. The chapter takes the mean of the windows' grey levels; the median
    over the windows is used here so that a window that falls on a star does not raise the
    background (with no star in any window both agree).

    Parameters
    ----------
    image : ndarray, shape (N_x, N_y)
    windows, size : int
        Number and side of the windows (``size`` is clipped to the image).
    k : float
        T = mean + k sigma (5 in the chapter).
    rng : Generator or int or None
        Window placement.

    Returns
    -------
    BackgroundEstimate
    """
    image = np.asarray(image, dtype=float)
    rng = np.random.default_rng(rng)
    sx, sy = min(size, image.shape[0]), min(size, image.shape[1])
    i = rng.integers(0, image.shape[0] - sx + 1, size=windows)
    j = rng.integers(0, image.shape[1] - sy + 1, size=windows)
    patches = np.stack([image[a:a + sx, b:b + sy] for a, b in zip(i, j, strict=True)])
    means = patches.mean(axis=(1, 2))
    sigmas = patches.std(axis=(1, 2), ddof=1) if sx * sy > 1 else np.zeros(windows)
    mean, sigma = float(np.median(means)), float(np.median(sigmas))
    return BackgroundEstimate(mean, sigma, mean + k * sigma)


@dataclasses.dataclass(frozen=True)
class Spots:
    """Star spots found by :func:`segment_spots` (one entry per kept spot).

    Attributes
    ----------
    labels : ndarray of int, shape (N_x, N_y)
        0 for background, 1..n for the kept spots (renumbered in scan order).
    n_pixels : ndarray of int, shape (n,)
    peak : ndarray of int, shape (n, 2)
        (i, j) of each spot's brightest pixel.
    flux : ndarray, shape (n,)
        Sum over the spot's pixels of the grey level minus the background, counts.
    """

    labels: np.ndarray
    n_pixels: np.ndarray
    peak: np.ndarray
    flux: np.ndarray

    def __len__(self) -> int:
        return int(self.n_pixels.size)


def segment_spots(
    image: np.ndarray,
    threshold: float,
    *,
    background: float = 0.0,
    min_pixels: int = 2,
    connectivity: np.ndarray = FOUR_CONNECTED,
) -> Spots:
    """Threshold and connected-component segmentation of star spots (Section 2.4.1).

    Pixels brighter than ``threshold`` are labelled into connected components; components of
    fewer than ``min_pixels`` pixels are dropped as noise.

    Parameters
    ----------
    image : ndarray, shape (N_x, N_y)
    threshold : float
        Global threshold T, counts (:func:`estimate_background`).
    background : float
        Subtracted for the spots' fluxes.
    min_pixels : int
        Smallest spot kept.
    connectivity : ndarray
        Structuring element of ``scipy.ndimage.label`` (default 4-connected, as the chapter).

    Returns
    -------
    Spots
    """
    image = np.asarray(image, dtype=float)
    labels, n = ndimage.label(image > threshold, structure=connectivity)
    if n == 0:
        return Spots(labels, np.zeros(0, int), np.zeros((0, 2), int), np.zeros(0))
    index = np.arange(1, n + 1)
    sizes = ndimage.sum_labels(np.ones_like(image), labels, index).astype(int)
    keep = index[sizes >= min_pixels]
    relabel = np.zeros(n + 1, dtype=labels.dtype)
    relabel[keep] = np.arange(1, keep.size + 1)
    labels = relabel[labels]
    index = np.arange(1, keep.size + 1)
    if keep.size == 0:
        return Spots(labels, np.zeros(0, int), np.zeros((0, 2), int), np.zeros(0))
    peak = np.array(ndimage.maximum_position(image, labels, index), dtype=int).reshape(-1, 2)
    flux = ndimage.sum_labels(image - background, labels, index)
    return Spots(labels, sizes[keep - 1], peak, np.asarray(flux, dtype=float))


def cut_windows(image: np.ndarray, centers: np.ndarray, half: int) -> np.ndarray:
    """Square windows of side 2 half + 1 centred on pixels, NaN where they leave the image.

    Parameters
    ----------
    image : ndarray, shape (N_x, N_y)
    centers : ndarray of int, shape (n, 2)
        Centre pixels (i, j), e.g. :attr:`Spots.peak`.
    half : int

    Returns
    -------
    ndarray, shape (n, 2 half + 1, 2 half + 1)
        Window k covers pixels ``centers[k] - half .. centers[k] + half``; position (a, b) in
        it is pixel ``centers[k] + (a - half, b - half)``.
    """
    padded = np.pad(np.asarray(image, dtype=float), half, constant_values=np.nan)
    c = np.asarray(centers, dtype=int).reshape(-1, 2)
    offs = np.arange(2 * half + 1)
    rows = c[:, 0, None, None] + offs[None, :, None]
    cols = c[:, 1, None, None] + offs[None, None, :]
    return padded[rows, cols]
