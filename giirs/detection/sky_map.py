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
one sequence share them). The detector needs the noise map only where its candidates are
(:func:`noise_ratio_at`): dividing by a ratio of at least 1 only lowers the SNR, so the pixels
above the threshold after the division are among those above it before, and only their
blocks are measured (the whole map when many are asked for).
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
           "DARK_PERCENTILE", "LAZY_BLOCK_SHARE", "noise_ratio_map", "noise_ratio_blocks",
           "noise_ratio_at", "forget_maps", "dark_sky_sigma", "saturated_per_frame",
           "saturation_guard", "target_obscured"]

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


#: :func:`noise_ratio_at` measures the blocks it needs alone up to this share of the map's
#: blocks, beyond it the whole map (a third of the time per block, and the missing-target
#: check of a night under glare, with its many candidates, wants the whole map anyway).
LAZY_BLOCK_SHARE = 0.125

_LAST: dict[str, tuple] = {}


def forget_maps() -> None:
    """Drop the maps kept for the last cube (a benchmark that times one cube over and over
    meets it as a batch does, once)."""
    _LAST.clear()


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
    ndarray, shape (N_x, N_y), float32
        Constant over blocks of :data:`NOISE_BLOCK_PX`; the rows and columns past the last
        whole block take the edge block's value.
    """
    ratio = noise_ratio_blocks(frames, pixel_sigma)
    n_x, n_y = frames.shape[1:]
    return ratio[_block_of(np.arange(n_x), ratio.shape[0])][:, _block_of(np.arange(n_y),
                                                                         ratio.shape[1])]


def noise_ratio_blocks(frames: np.ndarray, pixel_sigma: float) -> np.ndarray:
    """:func:`noise_ratio_map` per block: shape (N_x // 16, N_y // 16) (at least 1 x 1),
    float32 (do not modify: it is kept for the next call)."""
    return _remembered("noise", frames, pixel_sigma,
                       lambda: _noise_ratio_map(frames, pixel_sigma))[0]


def noise_ratio_at(frames: np.ndarray, pixel_sigma: float, rows: np.ndarray, cols: np.ndarray,
                   row_offset: int = 0) -> np.ndarray:
    """:func:`noise_ratio_map` at the pixels (``rows`` - ``row_offset``, ``cols``), rows clipped
    to the detector: a padded stack's extra rows (``row_offset`` of them before the detector's)
    take the edge's.

    Only the blocks of those pixels are measured, unless the whole map is kept already or more
    than :data:`LAZY_BLOCK_SHARE` of its blocks are asked for; either way the numbers are the
    map's.

    Returns
    -------
    ndarray of float32, shape of ``rows``
    """
    nbx, nby = _block_counts(frames)
    # (np.minimum/np.maximum: np.clip's wrapper costs more on the few pixels of a day)
    bi = np.minimum(np.maximum((np.asarray(rows) - row_offset) // NOISE_BLOCK_PX, 0), nbx - 1)
    bj = _block_of(np.asarray(cols), nby)
    last = _LAST.get("noise")
    if last is not None and last[0] is frames and last[1] == pixel_sigma:
        return last[2][0][bi, bj]
    keys = bi * nby + bj
    wanted = np.unique(keys)
    if wanted.size > LAZY_BLOCK_SHARE * nbx * nby:
        return noise_ratio_blocks(frames, pixel_sigma)[bi, bj]
    sigma = _block_sigmas(_sample_blocks(frames)[wanted // nby, wanted % nby])
    return _ratio(sigma, pixel_sigma)[np.searchsorted(wanted, keys)]


def dark_sky_sigma(frames: np.ndarray, pixel_sigma: float) -> float:
    """The noise of the darkest sky of the frame, counts: the :data:`DARK_PERCENTILE` of the
    noise map's blocks (what a star away from the stray light sees)."""
    sigma = _remembered("noise", frames, pixel_sigma,
                        lambda: _noise_ratio_map(frames, pixel_sigma))[1]
    lit = sigma[sigma > 0]  # a saturated block does not change at all
    # (only here, not with the map: the pipeline asks for it when a target is missing)
    dark = float(np.percentile(lit, DARK_PERCENTILE)) if lit.size else 0.0
    return max(dark, 1e-6)


def _block_of(index: np.ndarray, n_blocks: int) -> np.ndarray:
    """The noise map's block of pixel ``index``, the pixels past the last block in it."""
    return np.minimum(index // NOISE_BLOCK_PX, n_blocks - 1)


def _block_counts(frames: np.ndarray) -> tuple[int, int]:
    """Number of whole blocks of the noise map along x and y (at least 1 each)."""
    b = NOISE_BLOCK_PX // _SAMPLE
    return (max(-(-frames.shape[1] // _SAMPLE) // b, 1),
            max(-(-frames.shape[2] // _SAMPLE) // b, 1))


def _sample_blocks(frames: np.ndarray) -> np.ndarray:
    """The sampled pixels of every block: a view (block row, block column, frame, row,
    column), each block's samples together (whole blocks only)."""
    b = NOISE_BLOCK_PX // _SAMPLE
    nbx, nby = _block_counts(frames)
    sub = frames[::_FRAME_STEP, : nbx * NOISE_BLOCK_PX : _SAMPLE,
                 : nby * NOISE_BLOCK_PX : _SAMPLE]
    return sub.reshape(sub.shape[0], nbx, b, nby, b).transpose(1, 3, 0, 2, 4)


def _block_sigmas(blocks: np.ndarray) -> np.ndarray:
    """The temporal noise of blocks of samples (..., frame, row, column), counts."""
    m = blocks.shape[-3] - 1
    exact = blocks.dtype.kind in "iu" and blocks.dtype.itemsize <= 2
    # frame differences: the fixed pattern cancels, and the sky's steady growth is their mean
    # per pixel; |difference of two frames| has median 0.6745 sqrt(2) sigma.
    if exact:
        # Integer counts: m times the deviation of each frame difference from its pixel's
        # mean, |m d - sum d| (the sum telescopes to last - first), is an exact integer, and
        # np.partition is quicker on int32 than on float32 (docs/performance.md). Written in block
        # order straight away: one array, no float32 copy of the samples.
        dev = np.subtract(blocks[..., 1:, :, :], blocks[..., :-1, :, :], dtype=np.int32)
        dev *= m
        dev -= np.subtract(blocks[..., -1, :, :], blocks[..., 0, :, :],
                           dtype=np.int32)[..., None, :, :]
    else:
        dev = np.diff(blocks.astype(np.float32), axis=-3)
        dev -= dev.mean(axis=-3, keepdims=True)
    np.abs(dev, out=dev)
    lead = dev.shape[:-3]
    median = row_medians(dev.reshape(int(np.prod(lead)), -1), overwrite=True).reshape(lead)
    return (median / m if exact else median) / (0.6745 * np.sqrt(2.0))


def _ratio(sigma: np.ndarray, pixel_sigma: float) -> np.ndarray:
    """The noise over the frame's typical noise, at least 1, float32."""
    return np.maximum(sigma / max(pixel_sigma, 1e-6), 1.0).astype(np.float32)


def _noise_ratio_map(frames: np.ndarray, pixel_sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """(ratio per block, float32; the noise per block, counts)."""
    sigma = _block_sigmas(_sample_blocks(frames))
    return _ratio(sigma, pixel_sigma), sigma


def saturated_per_frame(frames: np.ndarray, saturation: float,
                        peak: float | None = None) -> np.ndarray:
    """Number of pixel samples at or above ``saturation`` in each frame.

    Most cubes have none, which ``frames.max()`` (or the ``peak`` the caller has) tells.
    Otherwise each frame is counted on its own: ``np.count_nonzero`` of a frame's comparison
    is about three times quicker than the same count with ``axis=(1, 2)`` over the cube.

    Returns
    -------
    ndarray of int, shape (C,)
    """
    n = frames.shape[0]
    if not n or (frames.max() if peak is None else peak) < saturation:
        return np.zeros(n, dtype=np.int64)
    return np.array([np.count_nonzero(frame >= saturation) for frame in frames], np.int64)


def saturation_guard(frames: np.ndarray, saturation: float,
                     peak: float | None = None) -> np.ndarray | None:
    """Pixels near an extended saturated structure (module docstring), or None if none.

    ``peak`` is ``frames.max()`` when the caller has it (saves a pass over the cube).

    Returns
    -------
    ndarray of bool, shape (N_x, N_y), or None (do not modify: kept for the next call)
    """
    return _remembered("guard", frames, saturation,
                       lambda: _saturation_guard(frames, saturation, peak))


def _saturation_guard(frames: np.ndarray, saturation: float,
                      peak: float | None = None) -> np.ndarray | None:
    if (frames.max() if peak is None else peak) < saturation:  # the usual case
        return None
    # saturated in any frame (fmax passes NaN samples over), quicker than comparing them all
    sat = np.fmax.reduce(frames, axis=0) >= saturation
    if not sat.any():  # (a NaN maximum above)
        return None
    # The rest on the box of the saturated pixels grown by GUARD_PX: the structures and their
    # guard lie in it, and a maximum filter there gives the values it gives on the whole frame
    # (the box's reflected edges only repeat pixels of the window, as the frame's do).
    rows, cols = np.flatnonzero(sat.any(axis=1)), np.flatnonzero(sat.any(axis=0))
    box = (slice(max(rows[0] - GUARD_PX, 0), rows[-1] + GUARD_PX + 1),
           slice(max(cols[0] - GUARD_PX, 0), cols[-1] + GUARD_PX + 1))
    labels, n = ndimage.label(sat[box])
    extended = np.zeros(n + 1, bool)
    for k, sl in enumerate(ndimage.find_objects(labels), start=1):
        if sl is not None and sl[1].stop - sl[1].start > STAR_SATURATED_WIDTH_PX:
            extended[k] = True
    if not extended.any():
        return None
    # (all structures extended, the usual case: they are the saturated pixels themselves)
    structure = (sat[box].view(np.uint8) if extended[1:].all()
                 else extended[labels].astype(np.uint8))
    # a square of GUARD_PX around every pixel of the structures: two 1-D maximum filters
    size = 2 * GUARD_PX + 1
    near = np.zeros(sat.shape, bool)
    near[box] = ndimage.maximum_filter1d(ndimage.maximum_filter1d(structure, size, axis=0),
                                         size, axis=1)
    return near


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
    ratio = noise_ratio_blocks(frames, pixel_sigma)
    local = float(ratio[_block_of(i, ratio.shape[0]), _block_of(j, ratio.shape[1])].max()
                  ) * pixel_sigma
    ratio = local / dark_sky_sigma(frames, pixel_sigma)
    if ratio >= OBSCURED_NOISE_RATIO:
        return (f"stray light at the predicted track: local noise {local:.0f} counts, "
                f"{ratio:.1f} x the darkest sky's (limit {OBSCURED_NOISE_RATIO:g})")
    return ""
