"""Noise statistics of a sequence: the per-pixel random noise and tests of a changing sky.

Beside the fixed-noise removal of :mod:`giirs.noise` (Eq. 1, 4, 5), which takes off what does
not change over the sequence, the pipeline needs to know how large the random part is
(:func:`estimate_pixel_noise`) and whether the background changes during the sequence, which
the Eq. 1/4 masks cannot remove (stray light near local midnight brightens the sky within the
8 s of a sequence).

That last question is asked at two scales, for two decisions, so it has two tests:

:func:`sky_level_varies`
    The whole detector, once per sequence: the stack detector then high-passes its co-moving
    stack and takes a local background plane off each candidate's per-frame fluxes. Its sample
    is large (every 8th row and column, ~1,300 pixels a frame), so the frame levels are means
    of values clipped about the sky level, which resolve changes well below one count (a
    median of integer counts moves in steps of half a count), and the test is their range.
:func:`region_level_varies`
    The few dozen pixels of one track's PSF fit, per track: the fit then gives every frame a
    background offset of its own. Stray light is a glow from one edge of the frame and the
    lens hood shades the corners, so the change at a track need not be the frame's. Its
    sample is small (some 80 pixels a frame, the spot's few among them), so the frame levels
    are medians and their spread a MAD, which a frame or two with an impulse hit cannot drive.

On the six sample sequences and a simulated day (``giirs simulate --day``, seed 0: 54 accepted
tracks) the two answers agree for 53 tracks (8 where both see a change, all under midnight
stray light); for the corner sample's track, in the shaded corner, the region test asks for
offsets while the whole detector's level does not change.
"""

from __future__ import annotations

import numpy as np

from giirs import instrument
from giirs.robust import mad_sigma, median, row_medians

__all__ = ["estimate_pixel_noise", "temporal_noise_sigma", "difference_noise", "sky_level_varies",
           "region_level_varies"]

#: Sky-level test: values beyond this many noise sigmas from the sky level (stars, impulse
#: hits) are clipped before the frame means are taken.
SKY_CLIP_SIGMA = 6.0
#: Sky-level test: the frame means must spread (max - min) over this many standard errors of
#: one mean; the range of 24 means of pure noise is about 4 of them.
SKY_CHANGE_STANDARD_ERRORS = 8.0
#: Region test: the frame medians must spread (1.4826 MAD) over this many standard errors of
#: one median.
REGION_CHANGE_STANDARD_ERRORS = 4.0
#: Precise noise: frame differences beyond this many robust sigmas (stars, impulse hits) are
#: left out of the variance; a normal sample loses 6e-7 of its values and 1e-5 of its variance.
NOISE_CLIP_SIGMA = 5.0
#: Standard error of the median of K normal values, in sigma / sqrt(K) (sqrt(pi / 2)).
MEDIAN_STANDARD_ERROR = 1.25


def estimate_pixel_noise(frames: np.ndarray, step: int = 3) -> float:
    """Per-pixel temporal noise sigma from two middle frames: 1.4826 MAD(I_a - I_b) / sqrt 2.

    The difference removes the fixed noise; the median ignores the few star pixels. Every
    ``step``-th row and column (about 9,000 pixels) pins sigma to about 1 % for float frames.
    For integer frames the differences are integers, so the MAD is a whole or half count and
    the estimate moves in steps of 1.4826 / sqrt(2) = 1.05 counts: within one step of the
    truth, but e.g. 31 % low at sigma_n = 1.5 and 17 % low at 2.5 (tests/test_noise_stats.py).

    Parameters
    ----------
    frames : ndarray, shape (C, N_x, N_y)
        Raw frames, counts; C >= 2.
    step : int
        Sampling step along both axes.

    Returns
    -------
    float
        Noise standard deviation, counts.
    """
    a = frames.shape[0] // 2
    diff = np.subtract(frames[a, ::step, ::step], frames[a - 1, ::step, ::step],
                       dtype=np.float32)
    return mad_sigma(diff) / float(np.sqrt(2.0))


def temporal_noise_sigma(frames: np.ndarray, pairs: int = 1) -> float:
    """Per-pixel temporal noise sigma from the clipped variance of frame differences.

    Unlike :func:`estimate_pixel_noise`, whose median of integer differences moves in steps
    of a count, the variance of the differences of ``pairs`` pairs of middle frames over every
    pixel (84 000 values a pair) is continuous and pins sigma to 1 / sqrt(2 N), 0.25 % for one
    pair, rounding included: the scale of the PSF fit's residuals, its width test and, where
    a track's surroundings are too small for their own noise (``giirs.misfit``), of its
    chi-square test, where a 3 % error in sigma would move a chi-square of 2000 degrees of
    freedom by 3 of its standard deviations. Each difference's median is removed first (a sky
    level that changes between frames), and differences beyond ``NOISE_CLIP_SIGMA`` robust
    sigmas (stars, impulse hits) left out.

    Parameters
    ----------
    frames : ndarray, shape (C, N_x, N_y)
        Raw frames, counts; C >= 2.
    pairs : int
        Number of consecutive frame pairs about the middle of the sequence.

    Returns
    -------
    float
        Noise standard deviation, counts (0 for frames without temporal noise).
    """
    n = frames.shape[0]
    lo = max(n // 2 - pairs, 0)
    hi = min(lo + pairs + 1, n)
    diff = np.subtract(frames[lo + 1 : hi], frames[lo : hi - 1], dtype=np.float32)
    return difference_noise(diff.reshape(diff.shape[0], -1), overwrite=True)[0]


def difference_noise(diff: np.ndarray, sample_step: int = 7, overwrite: bool = False
                     ) -> tuple[float, int]:
    """Noise sigma from differences of frame pairs, and how many values it rests on.

    Parameters
    ----------
    diff : ndarray, shape (pairs, K)
        Differences I_a - I_b of the same K pixels in each pair of frames.
    sample_step : int
        The level and robust scale of each difference are taken from every ``sample_step``-th
        value.
    overwrite : bool
        ``diff`` (float32) may be used as the work array (the caller's own temporary: no copy).

    Returns
    -------
    sigma : float
        sqrt(clipped mean square / 2), counts (0 without values).
    n : int
        The differences kept.
    """
    diff = (np.asarray(diff, dtype=np.float32) if overwrite
            else np.array(diff, dtype=np.float32))
    # the level of each difference from a sample (a changing sky), then the robust scale
    diff -= row_medians(diff[:, ::sample_step])[:, None]
    scale = max(mad_sigma(diff[:, ::sample_step]), 0.5)  # integer differences: MAD may be 0
    # The values beyond the clip zeroed in place, not gathered (a boolean gather of 0.2 million
    # values costs more than the rest of this function), and the rest squared in units of the
    # scale, so that float32 squares of counts near the float32 limit cannot overflow.
    kept = np.abs(diff) <= np.float32(NOISE_CLIP_SIGMA * scale)
    n_kept = int(np.count_nonzero(kept))
    if not n_kept:
        return 0.0, 0
    diff *= kept
    diff *= np.float32(1.0 / scale)
    # float32 pairwise summation: a relative error of ~1e-6, far below the 0.2 % asked for
    mean_square = float(np.square(diff, out=diff).sum()) / n_kept * scale**2
    return float(np.sqrt(mean_square / 2.0)), n_kept


def sky_level_varies(frames: np.ndarray, noise_sigma: float, step: int = 8) -> bool:
    """True when the sky level of the whole detector changes during the sequence beyond its
    noise (see the module docstring).

    Parameters
    ----------
    frames : ndarray, shape (C, N_x, N_y)
        Raw frames, counts.
    noise_sigma : float
        Per-pixel noise, counts (the rounding to whole counts is added to it).
    step : int
        Sampling step along both axes.

    Returns
    -------
    bool
    """
    sample = frames[:, ::step, ::step].reshape(frames.shape[0], -1).astype(np.float32)
    # Frame means of values clipped about the sequence's sky level ignore stars and impulse
    # hits but, unlike the median of integer counts, do not jump by half a count; a sky that
    # brightens by more than the clip still moves them by the clip width.
    sigma = float(np.sqrt(noise_sigma**2 + instrument.ROUNDING_VARIANCE))
    centre = median(sample[sample.shape[0] // 2])
    clip = SKY_CLIP_SIGMA * sigma
    levels = np.clip(sample, centre - clip, centre + clip).mean(axis=1)
    spread = float(np.max(levels) - np.min(levels))
    return spread > SKY_CHANGE_STANDARD_ERRORS * sigma / np.sqrt(sample.shape[1])


def region_level_varies(region: np.ndarray, pixels: np.ndarray, frames: np.ndarray,
                        noise_sigma: float) -> bool:
    """True when the per-frame median level of a track's region changes beyond its noise
    (see the module docstring).

    Parameters
    ----------
    region : ndarray, shape (C, h, w)
        Raw frames of the region, counts.
    pixels : ndarray of bool, shape (h, w)
        Pixels to use (the others, e.g. saturated ones, are left out).
    frames : ndarray of bool, shape (C,)
        Frames to use.
    noise_sigma : float
        Per-pixel noise, counts.

    Returns
    -------
    bool
    """
    values = region.reshape(region.shape[0], -1)[frames]
    levels = row_medians(values if pixels.all() else values[:, pixels.ravel()])
    spread = mad_sigma(levels)
    return bool(spread > REGION_CHANGE_STANDARD_ERRORS * MEDIAN_STANDARD_ERROR * noise_sigma
                / np.sqrt(max(int(pixels.sum()), 1)))
