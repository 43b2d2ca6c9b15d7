"""Fixed-noise removal (Section III-A, Eq. 1, 4 and 5).

The fixed noise (atmospheric reflection, detector pattern) is the part of each frame that does
not change over the sequence. Eq. 1 estimates it by the mean of all frames; because the star
drifts, that mean also holds 1/C of the star's energy along the track. Eq. 4 leaves out the
frames within N^s of frame i, where the spot could overlap its position in frame i.

All functions work on any ``(C, ...)`` cube, so they apply equally to the full frames and to a
small region of interest around a track (the pipeline does the latter when it is not recording).
"""

from __future__ import annotations

import numpy as np

__all__ = ["global_mask", "exclusion_counts", "exclusion_masks", "remove_fixed_noise"]


def global_mask(frames: np.ndarray) -> np.ndarray:
    """Single fixed-noise mask I^noise = (1/C) sum_k I_k (Eq. 1).

    Parameters
    ----------
    frames : ndarray, shape (C, ...)
        Frame cube, counts.

    Returns
    -------
    ndarray, shape (...), float32
        Mean frame, counts.
    """
    return (frames.sum(axis=0, dtype=np.float64) / frames.shape[0]).astype(np.float32)


def exclusion_counts(n_frames: int, n_s: int) -> np.ndarray:
    """C_i of Eq. 4: how many frames k satisfy |k - i| > N^s, for each frame i.

    Raises
    ------
    ValueError
        If some frame would have no frame left for its mask (C < 2 N^s + 2).
    """
    idx = np.arange(n_frames)
    lo = np.maximum(idx - n_s, 0)
    hi = np.minimum(idx + n_s, n_frames - 1)
    counts = n_frames - (hi - lo + 1)
    if (counts < 1).any():
        raise ValueError(
            f"{n_frames} frames are too few for the N^s = {n_s} exclusion of Eq. 4: frame "
            f"{int(np.argmin(counts))} has no frame further than N^s away"
        )
    return counts


def exclusion_masks(frames: np.ndarray, n_s: int) -> np.ndarray:
    """Per-frame fixed-noise masks I_i^n of Eq. 4.

    I_i^n = (1 / C_i) * sum_{|k - i| > N^s} I_k, computed as (total sum - window sum) / C_i
    with a running window sum, so the cost is O(C x pixels) whatever N^s.

    Parameters
    ----------
    frames : ndarray, shape (C, ...)
        Frame cube, counts.
    n_s : int
        Frame threshold N^s (Eq. 3; 5 for GIIRS at the equator).

    Returns
    -------
    ndarray, shape (C, ...), float32
        The mask of each frame, counts.
    """
    n = frames.shape[0]
    counts = exclusion_counts(n, n_s)
    if frames[0].size <= _SMALL_FRAME_PIXELS:
        return _exclusion_masks_small(frames.astype(np.float32, copy=False), n_s, counts)
    # Counts of up to 16 bits are added into the float32 sums as they are (exactly, below
    # 2**24): a float32 copy of the whole cube would cost as much as the sums themselves.
    small_ints = frames.dtype.kind in "iu" and frames.dtype.itemsize <= 2
    data = frames if small_ints else frames.astype(np.float32, copy=False)
    total = data.sum(axis=0, dtype=np.float32)
    masks = np.empty(data.shape, dtype=np.float32)
    window = data[: min(n_s, n - 1) + 1].sum(axis=0, dtype=np.float32)  # frames 0..N^s
    for i in range(n):
        np.subtract(total, window, out=masks[i])
        # A float32 divisor keeps the loop in float32; the quotient is the same as in float64
        # rounded to float32 (53 >= 2 x 24 + 2 bits: the double rounding is innocuous).
        masks[i] /= np.float32(counts[i])
        # Slide the window [i - N^s, i + N^s] to frame i + 1.
        if i + n_s + 1 < n:
            np.add(window, data[i + n_s + 1], out=window)
        if i - n_s >= 0:
            np.subtract(window, data[i - n_s], out=window)
    return masks


#: Frames up to this many pixels (a track's region of interest) take the cumulative-sum path,
#: which is the faster of the two below the measured crossover (docs/performance.md).
_SMALL_FRAME_PIXELS = 768


def _exclusion_masks_small(data: np.ndarray, n_s: int, counts: np.ndarray) -> np.ndarray:
    """Eq. 4 for small frames: window sums from one cumulative sum over the frames.

    The same O(C x pixels) arithmetic as the running window of :func:`exclusion_masks` in a
    handful of array operations instead of four per frame, which is what a track's region of
    interest costs (the Python loop, not the pixels). Integer counts are summed exactly in
    float32 either way (below 2**24), so both paths give the same masks for integer frames.
    """
    n = data.shape[0]
    flat = data.reshape(n, -1)
    cumulative = np.zeros((n + 1, flat.shape[1]), dtype=np.float32)
    np.cumsum(flat, axis=0, out=cumulative[1:])
    idx = np.arange(n)
    lo = np.maximum(idx - n_s, 0)
    hi = np.minimum(idx + n_s, n - 1) + 1
    masks = cumulative[n] - (cumulative[hi] - cumulative[lo])
    masks /= counts[:, None].astype(np.float32)
    return masks.reshape(data.shape)


def remove_fixed_noise(
    frames: np.ndarray, masks: np.ndarray, *, clip: bool = True
) -> np.ndarray:
    """Fixed-noise removed frames I_i^d of Eq. 5.

    Parameters
    ----------
    frames : ndarray, shape (C, ...)
        Frame cube, counts.
    masks : ndarray, shape (C, ...) or (...)
        Per-frame masks (Eq. 4) or one mask for all frames (Eq. 1).
    clip : bool
        Set negative values to zero as Eq. 5 does. The trajectory PSF fit uses the unclipped
        difference, whose noise stays zero-mean.

    Returns
    -------
    ndarray, float32
        Denoised frames, counts.
    """
    out = np.subtract(frames, masks, dtype=np.float32)
    if clip:
        np.maximum(out, 0.0, out=out)
    return out
