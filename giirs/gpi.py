"""Gray projection integral (GPI) star detection: the paper's baseline (refs. [14], [15]).

GPI finds point targets in one frame from its two 1-D projections: the row sums (the profile
along x) and the column sums (along y). A star raises the sums of the rows and the columns it
covers, so peaks of the two profiles locate it. As in the paper (Section IV-C) it is applied
per frame after fixed-noise removal (Eq. 4 masks, Eq. 5 clipping) and uses no motion
information.

Our implementation (the references give the principle, not the thresholds):

1. D_i = Eq. 5 of frame i with the Eq. 4 mask of its N^s neighbourhood.
2. p_x(r) = sum_c D_i(r, c) (256 values) and p_y(c) = sum_r D_i(r, c) (330 values).
3. A projection's candidate positions are the maxima of its runs of consecutive values above
   mean(p) + k std(p) (k = 3 by default, like the paper's alpha of Eq. 7).
4. Every (row peak, column peak) pair is a detection; its position is the Eq. 12 centre of
   mass of D_i in the 3 x 3 region at the brightest pixel near the pair
   (:func:`giirs.centroid.center_of_mass`). Pairs whose region holds no energy are dropped.

``GpiConfig(segment_alpha=3)`` projects the Eq. 6-7 segmented frames instead of the Eq. 5 ones
(a variant closer to the paper's reported GPI numbers; see ``giirs.reproduce.table3``).

With n_r row peaks and n_c column peaks a frame gives n_r n_c detections: a single star gives
one, two stars in different rows and columns give four (two of them ghosts), which is the
method's known weakness in crowded or noisy frames.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import ndimage

from giirs.centroid import center_of_mass
from giirs.noise import exclusion_masks, remove_fixed_noise
from giirs.segment import segment, segmentation_thresholds

__all__ = ["GpiConfig", "projection_peaks", "gpi_frame", "detect_gpi"]


@dataclasses.dataclass(frozen=True)
class GpiConfig:
    """Parameters of :func:`detect_gpi`.

    Attributes
    ----------
    k : float
        A projection value is a candidate when it exceeds mean + k * std of its projection.
    half : int
        Half-size of the centre-of-mass region (1: the paper's 3 x 3 Phi_i).
    max_peaks : int
        At most this many (strongest) peaks per projection, so that a pathological frame cannot
        produce thousands of pairs.
    segment_alpha : float or None
        None (default): project the Eq. 5 frames, as the paper says. A number: project the
        Eq. 6-7 segmented frames with this alpha instead (a variant; the white noise of the
        330 or 256 summed pixels otherwise buries a faint star's row and column).
    """

    k: float = 3.0
    half: int = 1
    max_peaks: int = 20
    segment_alpha: float | None = None


def projection_peaks(profile: np.ndarray, k: float = GpiConfig.k,
                     max_peaks: int = GpiConfig.max_peaks) -> np.ndarray:
    """Indices of the maxima of the runs of ``profile`` above mean + k std.

    Parameters
    ----------
    profile : ndarray, shape (n,)
        A gray projection (row or column sums), counts.
    k : float
        Threshold in standard deviations of the profile.
    max_peaks : int
        Keep the ``max_peaks`` highest maxima.

    Returns
    -------
    ndarray of int
        Sorted peak indices (empty when the profile is flat).
    """
    profile = np.asarray(profile, dtype=np.float64)
    std = float(profile.std())
    if std <= 0:  # a flat profile (an empty frame) has no peak
        return np.zeros(0, dtype=int)
    above = profile > profile.mean() + k * std
    labels, n = ndimage.label(above)
    if n == 0:
        return np.zeros(0, dtype=int)
    peaks = np.asarray(ndimage.maximum_position(profile, labels, np.arange(1, n + 1)),
                       dtype=int).reshape(-1)
    if peaks.size > max_peaks:
        peaks = peaks[np.argsort(profile[peaks])[::-1][:max_peaks]]
    return np.sort(peaks)


def gpi_frame(denoised: np.ndarray, config: GpiConfig = GpiConfig()) -> np.ndarray:
    """GPI detections in one fixed-noise-removed frame.

    Parameters
    ----------
    denoised : ndarray, shape (N_x, N_y)
        Eq. 5 frame, counts.
    config : GpiConfig

    Returns
    -------
    ndarray, shape (n, 2)
        (x, y) centres of mass of the detections, pixels.
    """
    rows = projection_peaks(denoised.sum(axis=1), config.k, config.max_peaks)
    cols = projection_peaks(denoised.sum(axis=0), config.k, config.max_peaks)
    out = []
    for r in rows:
        for c in cols:
            x, y, _ = center_of_mass(denoised, float(r), float(c), half=config.half)
            if np.isfinite(x) and np.isfinite(y):
                out.append((x, y))
    return np.asarray(out, dtype=float).reshape(-1, 2)


def detect_gpi(
    frames: np.ndarray,
    times: np.ndarray,
    n_s: int,
    config: GpiConfig = GpiConfig(),
) -> list[np.ndarray]:
    """GPI detection in every frame of a sequence after Eq. 4/5 fixed-noise removal.

    Parameters
    ----------
    frames : ndarray, shape (C, N_x, N_y)
        Raw frames, counts.
    times : ndarray, shape (C,)
        Frame times, seconds (GPI uses no motion; checked against the frame count only).
    n_s : int
        Frame threshold N^s of the Eq. 4 masks.
    config : GpiConfig

    Returns
    -------
    list of ndarray
        Per frame, the (n, 2) array of detected (x, y) positions, pixels.
    """
    if len(times) != frames.shape[0]:
        raise ValueError(f"{len(times)} times for {frames.shape[0]} frames")
    denoised = remove_fixed_noise(frames, exclusion_masks(frames, n_s), clip=True)
    if config.segment_alpha is not None:
        denoised = segment(denoised, segmentation_thresholds(denoised, config.segment_alpha))
    return [gpi_frame(d, config) for d in denoised]
