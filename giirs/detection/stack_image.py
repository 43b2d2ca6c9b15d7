"""The co-moving stack as a detection image: the matched filter of the stack detector.

The frames summed along the expected drift (:func:`giirs.fusion.comoving_stack`, Eq. 2) are
smoothed with the binomial kernel that approximates the spot, normalised to a signal-to-noise
ratio per pixel, and searched for peaks; a peak's sub-pixel position and its concentration
(point-like or extended) come from the stack too.
"""

from __future__ import annotations

import numpy as np

from giirs.fusion import comoving_stack
from giirs.robust import mad_sigma

__all__ = ["BINOMIAL", "CORE_HALF_PX", "RING_HALF_PX", "box_mean", "normalised_stack",
           "stack_peaks", "local_maxima", "strongest_peaks", "refine_peaks", "concentration"]

#: The stack's smoothing kernel along each axis: (1/4, 1/2, 1/4) matches the spot of a 0.3 px
#: PSF smeared by the drift and spread by the stack's rounded shifts.
BINOMIAL = np.array([0.25, 0.5, 0.25], dtype=np.float32)
#: Half-size of the 3 x 3 core that holds a point source in the stack, pixels.
CORE_HALF_PX = 1
#: Half-size of the 7 x 7 box whose ring (2 to 3 pixels out) gives the local background level.
RING_HALF_PX = 3
#: The noise of the stack is a MAD of every this-many-th row and column: the smoothing
#: correlates neighbours anyway, and a ninth of the pixels pins it well.
MAD_SAMPLE_STEP = 3
#: Without noise the MAD vanishes: the smoothed stack of C frames of pixel noise s has a
#: standard deviation of about 0.85 * 0.375 * sqrt(C) * s (binomial weights, Eq. 1 removal),
#: and the normalisation never takes less than 0.8 of it.
NOISELESS_STACK_SIGMA = 0.8 * 0.85 * 0.375
#: Smallest stack noise used in the normalisation, counts: a stack of zeros stays zeros.
MIN_STACK_SIGMA = 1e-6
_DI, _DJ = (np.indices((3, 3)) - 1).reshape(2, -1)  # offsets of a pixel's 3 x 3 neighbours


def binomial_smooth(image: np.ndarray, axis: int) -> np.ndarray:
    """``image`` correlated with :data:`BINOMIAL` along ``axis``, edges reflected.

    The same as ``ndimage.correlate1d(image, BINOMIAL, axis)`` (mode "reflect") to float32
    rounding, in three array operations instead of a generic kernel loop (the detector's hot
    path).
    """
    result = np.empty_like(image, order="C")  # C order whatever the axis, like the input
    if axis % image.ndim == image.ndim - 1 and image.flags.c_contiguous:
        # Along rows: on the flattened image, one long loop instead of one per row (about 3 x
        # quicker); the values that wrap across a row's end are its edges, set below.
        a, out = image.reshape(-1), result.reshape(-1)
        a0, a1, b0, b1 = image[..., 0], image[..., 1], image[..., -1], image[..., -2]
        r0, r1 = result[..., 0], result[..., -1]
    else:
        a, out = np.moveaxis(image, axis, 0), np.moveaxis(result, axis, 0)
        a0, a1, b0, b1, r0, r1 = a[0], a[1], a[-1], a[-2], out[0], out[-1]
    np.add(a[:-2], a[2:], out=out[1:-1])
    out[1:-1] *= 0.25
    out[1:-1] += 0.5 * a[1:-1]
    r0[...] = 0.75 * a0 + 0.25 * a1
    r1[...] = 0.75 * b0 + 0.25 * b1
    return result


def box_mean(image: np.ndarray, size: int) -> np.ndarray:
    """The mean of every ``size`` x ``size`` box of ``image`` (``size`` odd), edges replicated.

    The same as ``ndimage.uniform_filter(image, size, mode="nearest")`` to float32 rounding,
    in two thirds of its time: each axis's running sum is built from sums over 1, 2, 4, 8 ...
    neighbours (a handful of whole-array additions) instead of scipy's loop line by line in
    float64 (the detector's high-pass under stray light).
    """
    if size % 2 != 1:
        raise ValueError(f"box size must be odd, got {size}")
    out = _box_sum(_box_sum(image, size, 0), size, 1)
    out *= np.float32(1.0 / size**2)
    return out


def _box_sum(image: np.ndarray, size: int, axis: int) -> np.ndarray:
    """Sum of ``size`` neighbours along ``axis`` (centred, edges replicated), a new array."""
    half = size // 2
    a = np.moveaxis(image, axis, 0)
    n = a.shape[0]
    padded = np.concatenate([np.repeat(a[:1], half, 0), a, np.repeat(a[-1:], half, 0)])
    # ``run`` holds the sums of ``width`` neighbours (width 1, 2, 4 ...); the binary digits of
    # ``size`` pick which of them make up the box, side by side from ``start``
    run, width, start, total, left = padded, 1, 0, None, size
    while left:
        if left & 1:
            part = run[start : start + n]
            total = part.copy() if total is None else np.add(total, part, out=total)
            start += width
        left >>= 1
        if left:
            run = run[:-width] + run[width:]
            width *= 2
    return np.moveaxis(total, 0, axis)


def normalised_stack(
    frames: np.ndarray, times: np.ndarray, velocity: float, t_ref: float, highpass: int | None,
    pad: int = 0, min_coverage: int = 1, pixel_sigma: float = 0.0, peak: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The co-moving stack, its matched-filter SNR image and its smoothing along x alone.

    Parameters
    ----------
    frames, times, velocity, t_ref, pad
        Raw frames (counts) and the drift, as for :func:`giirs.fusion.comoving_stack`.
    highpass : int or None
        Size of the box filter taken off the stack (a background that changes in time), or
        None.
    min_coverage : int
        Rows to which fewer frames contribute are set to 0 in the SNR image.
    pixel_sigma : float
        Per-pixel noise, counts: the floor of the stack noise (:data:`NOISELESS_STACK_SIGMA`).
    peak : float, optional
        ``frames.max()``, if known (:func:`giirs.fusion.comoving_stack`).

    Returns
    -------
    stack : ndarray, shape (N_x + 2 pad, N_y), float32
        The co-moving stack (high-passed when asked), counts.
    norm : ndarray, same shape
        The binomially smoothed stack over its noise: SNR per pixel.
    along_x : ndarray, same shape
        The stack smoothed along x only, counts.
    """
    stack, coverage = comoving_stack(frames, times, velocity, t_ref, subtract_mean=True,
                                     pad=pad, peak=peak)
    if highpass:
        # Only a background that changes in time survives the Eq. 1 subtraction, and smoothly.
        stack -= box_mean(stack, highpass)
    along_x = binomial_smooth(stack, 0)
    smooth = binomial_smooth(along_x, 1)
    full = np.nonzero(coverage == frames.shape[0])[0]
    step = MAD_SAMPLE_STEP
    rows = slice(full[0], full[-1] + 1, step) if full.size else slice(None, None, step)
    sigma = mad_sigma(smooth[rows, ::step])
    sigma = max(sigma, NOISELESS_STACK_SIGMA * np.sqrt(frames.shape[0]) * pixel_sigma)
    scale = np.sqrt(np.maximum(coverage, 1) / frames.shape[0]).astype(np.float32)
    norm = smooth / (np.float32(max(sigma, MIN_STACK_SIGMA)) * scale[:, None])
    norm[coverage < min_coverage] = 0.0
    return stack, norm, along_x


def stack_peaks(norm: np.ndarray, along_x: np.ndarray, threshold: float, limit: int,
                min_sep: float) -> list[tuple[int, int]]:
    """Pixels above ``threshold`` in ``norm`` that are local maxima of ``along_x``.

    The threshold uses the fully smoothed, normalised stack (the matched filter); the local
    maxima are taken before the smoothing along y, which would merge a star 2.5 px from a
    brighter one into its shoulder (a 0.3 px PSF has no width in y to smooth over).
    :func:`local_maxima` then :func:`strongest_peaks` (the detector divides the values by the
    noise map in between).

    Returns
    -------
    list of (int, int)
        At most ``limit`` peaks, strongest first, none closer than ``min_sep`` pixels to a
        stronger one.
    """
    xs, ys = local_maxima(norm, along_x, threshold)
    return strongest_peaks(xs, ys, norm[xs, ys], threshold, limit, min_sep)


def local_maxima(norm: np.ndarray, along_x: np.ndarray, threshold: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns (row-major order) of the pixels at or above ``threshold`` in ``norm``
    that are maxima of ``along_x`` over their 3 x 3 neighbourhood (edges replicated)."""
    # flatnonzero + divmod: far cheaper than a 2-D np.nonzero on a mostly empty image
    xs, ys = np.divmod(np.flatnonzero(norm >= threshold), norm.shape[1])
    if xs.size == 0:
        return xs, ys
    # tested on the pixels above the threshold only
    n_x, n_y = along_x.shape
    neighbours = along_x[np.minimum(np.maximum(xs[:, None] + _DI, 0), n_x - 1),
                         np.minimum(np.maximum(ys[:, None] + _DJ, 0), n_y - 1)]
    local_max = along_x[xs, ys] >= neighbours.max(axis=1)
    return xs[local_max], ys[local_max]


def strongest_peaks(xs: np.ndarray, ys: np.ndarray, values: np.ndarray, threshold: float,
                    limit: int, min_sep: float) -> list[tuple[int, int]]:
    """The pixels (xs, ys) whose ``values`` reach ``threshold``, strongest first, each at
    least ``min_sep`` pixels from every stronger one taken, at most ``limit`` of them."""
    keep = values >= threshold
    xs, ys, values = xs[keep], ys[keep], values[keep]
    order = np.argsort(values)[::-1]
    peaks: list[tuple[int, int]] = []
    for k in order:
        i, j = int(xs[k]), int(ys[k])
        if any((i - a) ** 2 + (j - b) ** 2 < min_sep**2 for a, b in peaks):
            continue
        peaks.append((i, j))
        if len(peaks) >= limit:
            break
    return peaks


def _box(stack: np.ndarray, i: int, j: int, half: int) -> np.ndarray:
    """The (2 half + 1)^2 box of ``stack`` centred on (i, j), cut by the edges, float64."""
    return stack[max(i - half, 0) : i + half + 1, max(j - half, 0) : j + half + 1].astype(
        np.float64)


def refine_peaks(stack: np.ndarray, rows: np.ndarray, cols: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel peaks of the co-moving stack: centre of mass of the positive values of the
    3 x 3 box about each pixel (rows[k], cols[k]), cut by the edges; the pixel itself where
    the box holds nothing positive. All peaks at once (under stray light there are dozens)."""
    n_rows, n_cols = stack.shape
    rows, cols = np.asarray(rows, np.int64), np.asarray(cols, np.int64)
    ii, jj = rows[:, None] + _DI, cols[:, None] + _DJ  # (K, 9): the boxes' rows and columns
    # (as unsigned, a row or column before the first is beyond the last)
    inside = (ii.view(np.uint64) < n_rows) & (jj.view(np.uint64) < n_cols)
    w = stack.ravel().take(np.where(inside, ii * n_cols + jj, 0)).astype(np.float64)
    w = np.where(inside & (w > 0), w, 0.0)
    total = w.sum(axis=1)
    some = total > 0
    safe = np.where(some, total, 1.0)
    x = np.where(some, (w * ii).sum(axis=1) / safe, rows)
    y = np.where(some, (w * jj).sum(axis=1) / safe, cols)
    return x, y


def concentration(stack: np.ndarray, i: int, j: int) -> float:
    """Share of the 3 x 3 peak energy above the level of the ring from 2 to 3 pixels out."""
    big = _box(stack, i, j, RING_HALF_PX)
    core = _box(stack, i, j, CORE_HALF_PX)
    ring_n = big.size - core.size
    if ring_n <= 0 or core.sum() <= 0:
        return 0.0
    ring_level = (big.sum() - core.sum()) / ring_n
    return float((core.sum() - ring_level * core.size) / core.sum())
