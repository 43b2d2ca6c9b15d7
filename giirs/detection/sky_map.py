"""Where the sky is bright and changing: the stack detector's maps under stray light.

Under stray light the noise is not one number: shot noise grows with the glow (a pixel under
1000 counts of glow has ~32 counts of noise, one in the dark sky 4), and saturated
structures (the glow near the Sun-facing edge, ghosts) change from frame to frame at their
edges. A detection image normalised by one frame-wide noise figure then puts its strongest
peaks in the glow, where the candidates' limited places are spent on light that is no star,
and a faint star in the dark part of the frame is never examined. Two maps, made only when
the sky changes during the sequence (``sky_level_varies``), fix that:

:func:`noise_ratio_map`
    The local temporal noise over the frame's typical noise, per pixel (blocks of
    :data:`NOISE_BLOCK_PX`, never below 1): the stack's SNR is divided by it.

Both are kept for the last cube they were made for (the detector and the target check of
one sequence share them).
:func:`saturation_guard`
    The pixels within :data:`GUARD_PX` of an extended saturated structure (a connected
    saturated area wider across the drift than a star's, :data:`STAR_SATURATED_WIDTH_PX`):
    no candidate is taken there (a saturating star's own pixels stay in).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from giirs.geometry import pixel_index
from giirs.robust import row_medians

__all__ = ["NOISE_BLOCK_PX", "GUARD_PX", "STAR_SATURATED_WIDTH_PX", "OBSCURED_NOISE_RATIO",
           "DARK_PERCENTILE", "noise_ratio_map", "dark_sky_sigma", "saturation_guard",
           "target_obscured"]

#: Side of the blocks of the noise map, pixels: the glow changes over tens of pixels.
NOISE_BLOCK_PX = 16
#: Sampling steps of the noise map's frames and pixels: every other frame, every 4th pixel
#: along x and y (a 16 x 16 block keeps 16 pixels x 11 differences; cost ~1/30 of the cube).
_FRAME_STEP, _SAMPLE = 2, 4
#: Distance from an extended saturated structure within which no candidate is taken, pixels:
#: its changing edge leaves signal there; as ``point_source.SATURATED_RING_PX`` (outer).
GUARD_PX = 8
#: A saturating star's clipped pixels lie within this many columns across the drift (a 0.3 px
#: PSF); a saturated area wider than this is extended light.
STAR_SATURATED_WIDTH_PX = 3


_LAST: dict[str, tuple] = {}


def _remembered(name: str, frames: np.ndarray, arg: float, make):
    """``make()``, or its value for the same cube object and argument as the last call."""
    last = _LAST.get(name)
    if last is not None and last[0] is frames and last[1] == arg:
        return last[2]
    value = make()
    _LAST[name] = (frames, arg, value)
    return value


def noise_ratio_map(frames: np.ndarray, pixel_sigma: float) -> np.ndarray:
    """Local temporal noise over ``pixel_sigma``, per pixel, at least 1.

    Parameters
    ----------
    frames : ndarray, shape (C, N_x, N_y)
        Raw frames, counts.
    pixel_sigma : float
        The frame's typical pixel noise (``estimate_pixel_noise``), counts.

    Returns
    -------
    ndarray, shape (N_x, N_y), float32 (do not modify: it is kept for the next call)
    """
    return _remembered("noise", frames, pixel_sigma,
                       lambda: _noise_ratio_map(frames, pixel_sigma))[0]


def dark_sky_sigma(frames: np.ndarray, pixel_sigma: float) -> float:
    """The noise of the darkest sky of the frame, counts: the :data:`DARK_PERCENTILE` of the
    noise map's blocks (what a star away from the stray light sees)."""
    return _remembered("noise", frames, pixel_sigma,
                       lambda: _noise_ratio_map(frames, pixel_sigma))[1]


def _noise_ratio_map(frames: np.ndarray, pixel_sigma: float) -> tuple[np.ndarray, float]:
    n_x, n_y = frames.shape[1:]
    sub = frames[::_FRAME_STEP, ::_SAMPLE, ::_SAMPLE].astype(np.float32)
    diff = np.diff(sub, axis=0)  # frame differences: the fixed pattern cancels
    # ... and the sky's steady growth is their mean per pixel: it is no noise
    diff -= diff.mean(axis=0)
    np.abs(diff, out=diff)
    b = NOISE_BLOCK_PX // _SAMPLE
    nbx, nby = max(diff.shape[1] // b, 1), max(diff.shape[2] // b, 1)
    cut = diff[:, : nbx * b, : nby * b]  # whole blocks; the last rows repeat the edge block
    blocks = cut.reshape(cut.shape[0], nbx, b, nby, b).transpose(1, 3, 0, 2, 4)
    # |difference of two frames| has median 0.6745 sqrt(2) sigma.
    sigma = row_medians(blocks.reshape(nbx * nby, -1)).reshape(nbx, nby) / (
        0.6745 * np.sqrt(2.0))
    ratio = np.maximum(sigma / max(pixel_sigma, 1e-6), 1.0)
    full = np.repeat(np.repeat(ratio, NOISE_BLOCK_PX, axis=0), NOISE_BLOCK_PX, axis=1)
    full = np.pad(full, ((0, max(n_x - full.shape[0], 0)), (0, max(n_y - full.shape[1], 0))),
                  mode="edge")
    lit = sigma[sigma > 0]  # a saturated block does not change at all
    dark = float(np.percentile(lit, DARK_PERCENTILE)) if lit.size else 0.0
    return full[:n_x, :n_y].astype(np.float32), max(dark, 1e-6)


def saturation_guard(frames: np.ndarray, saturation: float) -> np.ndarray | None:
    """Pixels near an extended saturated structure (module docstring), or None if none.

    Returns
    -------
    ndarray of bool, shape (N_x, N_y), or None (do not modify: kept for the next call)
    """
    return _remembered("guard", frames, saturation,
                       lambda: _saturation_guard(frames, saturation))


def _saturation_guard(frames: np.ndarray, saturation: float) -> np.ndarray | None:
    if frames.max() < saturation:  # the usual case, a quicker pass than the comparison
        return None
    sat = (frames >= saturation).any(axis=0)
    labels, n = ndimage.label(sat)
    extended = np.zeros(n + 1, bool)
    for k, sl in enumerate(ndimage.find_objects(labels), start=1):
        if sl is not None and sl[1].stop - sl[1].start > STAR_SATURATED_WIDTH_PX:
            extended[k] = True
    if not extended.any():
        return None
    structure = extended[labels].astype(np.uint8)
    # a square of GUARD_PX around every pixel of the structures: two 1-D maximum filters
    size = 2 * GUARD_PX + 1
    near = ndimage.maximum_filter1d(ndimage.maximum_filter1d(structure, size, axis=0), size,
                                    axis=1)
    return near.astype(bool)



#: The target counts as under stray light where the local noise is at least this many times
#: the darkest sky's (a star of V 6.5 detected at 10 sigma in the dark sky is at ~3 sigma,
#: below the detection limit, under 3 times the noise).
OBSCURED_NOISE_RATIO = 3.0
#: Percentile of the noise map's blocks taken as the darkest sky's noise (lens-hood corners,
#: where the glow is shaded too, lie below it).
DARK_PERCENTILE = 10.0


def target_obscured(frames: np.ndarray, x: np.ndarray, y: np.ndarray, pixel_sigma: float,
                    saturation: float | None) -> str:
    """Why the predicted target's track cannot be measured for stray light ("" if it can).

    Parameters
    ----------
    frames : ndarray, shape (C, N_x, N_y)
    x, y : ndarray
        The predicted track, detector pixels (any number of points).
    pixel_sigma : float
        The frame's typical pixel noise, counts.
    saturation : float or None

    Returns
    -------
    str
        A reason naming the saturated structure within :data:`GUARD_PX` or the local noise
        (:data:`OBSCURED_NOISE_RATIO`), or "".
    """
    n_x, n_y = frames.shape[1:]
    i = np.clip(pixel_index(np.asarray(x, float)), 0, n_x - 1)
    j = np.clip(pixel_index(np.asarray(y, float)), 0, n_y - 1)
    if saturation is not None:
        guard = saturation_guard(frames, saturation)
        if guard is not None and guard[i, j].any():
            return (f"the predicted track passes within {GUARD_PX} px of a saturated "
                    "stray-light structure")
    local = float(noise_ratio_map(frames, pixel_sigma)[i, j].max()) * pixel_sigma
    ratio = local / dark_sky_sigma(frames, pixel_sigma)
    if ratio >= OBSCURED_NOISE_RATIO:
        return (f"stray light at the predicted track: local noise {local:.0f} counts, "
                f"{ratio:.1f} x the darkest sky's (limit {OBSCURED_NOISE_RATIO:g})")
    return ""
