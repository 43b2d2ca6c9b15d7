"""Threshold segmentation of the denoised frames (Section III-B, Eq. 6 and 7)."""

from __future__ import annotations

import numpy as np

__all__ = ["PAPER_ALPHA", "segmentation_thresholds", "segment"]

#: The adjustment parameter alpha of Eq. 7 as the paper sets it.
PAPER_ALPHA = 3.0


def segmentation_thresholds(
    denoised: np.ndarray, alpha: float = PAPER_ALPHA, min_nonzero_fraction: float = 0.1
) -> np.ndarray:
    """Per-frame thresholds T_i = mean(s_i) + alpha * std(s_i) (Eq. 7).

    s_i are the non-zero pixels of the i-th denoised frame (after the clipping of Eq. 5 about
    half the pixels are zero). Where fewer than ``min_nonzero_fraction`` of the pixels are
    non-zero, the noise is (nearly) absent and the few non-zero pixels are the star itself, whose
    own statistics would put T_i above its peak; s_i is then the whole frame, as the paper's
    detection of every star at sigma_n = 0 (Table 3) implies.

    Parameters
    ----------
    denoised : ndarray, shape (C, ...)
        Fixed-noise removed frames (Eq. 5), counts.
    alpha : float
        Adjustment parameter; the paper sets 3.
    min_nonzero_fraction : float
        See above.

    Returns
    -------
    ndarray, shape (C,)
        Thresholds, counts.
    """
    flat = denoised.reshape(denoised.shape[0], -1)
    n = np.count_nonzero(flat, axis=1)
    n = np.where(n >= min_nonzero_fraction * flat.shape[1], n, flat.shape[1])
    s1 = flat.sum(axis=1, dtype=np.float64)  # zeros add nothing to the sums
    s2 = np.einsum("ij,ij->i", flat, flat, dtype=np.float64)
    mean = s1 / n
    var = np.maximum(s2 / n - mean**2, 0.0)
    return mean + alpha * np.sqrt(var)


def segment(denoised: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """Segmented frames I_i^seg (Eq. 6): keep I_i^d where it reaches T_i, zero elsewhere.

    Returns
    -------
    ndarray, float32, same shape as ``denoised``
    """
    t = np.asarray(thresholds, dtype=np.float32).reshape((-1,) + (1,) * (denoised.ndim - 1))
    return np.where(denoised >= t, denoised, np.float32(0)).astype(np.float32, copy=False)
