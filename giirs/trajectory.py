"""Trajectory detection (Section III-B): find the l-pixel-long star tracks of a sequence.

Two interchangeable detectors return the same :class:`TrackCandidate` list (every candidate,
accepted or rejected with its reason):

``detect_lines`` (the paper's method)
    Searches the fused image of the segmented frames (Eq. 6-8) for l-pixel-long lines (Eq. 9)
    along the expected drift direction.
``detect_stack`` (ours, the default)
    A matched filter for a point drifting at the known velocity (Eq. 2): the frames, freed of
    the Eq. 1 fixed noise, are summed along the expected drift (``fusion.comoving_stack``), so
    the whole track of a star adds up on one spot with sqrt(C) times the signal-to-noise ratio
    of a frame, and no per-frame threshold throws faint signal away. Each peak is then checked
    frame by frame on the exactly (Eq. 4) denoised region of interest: robust signal-to-noise
    with the two brightest frames left out (a cosmic ray lives in one frame), per-frame
    support, point-like shape, velocity agreement and straightness of the per-frame centres.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import ndimage

from giirs.centroid import track_com
from giirs.fit import LineFit, fit_track_lsf
from giirs.fusion import comoving_stack
from giirs.noise import exclusion_counts, exclusion_masks, remove_fixed_noise
from giirs.robust import mad_sigma, median, row_mad_sigmas, row_medians

__all__ = [
    "background_varies",
    "DetectionConfig",
    "TrackCandidate",
    "RegionOfInterest",
    "TrackEvidence",
    "roi_for_track",
    "roi_for_tracks",
    "estimate_pixel_noise",
    "detect_stack",
    "detect_lines",
]


@dataclasses.dataclass(frozen=True)
class DetectionConfig:
    """Parameters of both detectors.

    Attributes
    ----------
    candidate_sigma : float
        Stack detector: peaks of the normalised co-moving stack above this become candidates
        (examined and logged; only those above ``accept_sigma`` can be accepted).
    accept_sigma : float
        Stack detector: a candidate must reach this signal-to-noise ratio in the co-moving
        stack (the matched filter). On 150 star-free sequences (sigma_n 0 to 30, stray light)
        the highest stack peak was 4.5.
    robust_fraction : float
        ... and its per-frame fluxes (the stack's weights, a local background plane off when
        the sky changes), with the two brightest frames left out, must still reach
        robust_fraction * accept_sigma. For stars the two statistics agree within about 10 %;
        a single-frame impulse hit (cosmic ray) makes a stack peak but no spread signal, and
        stray light that changes in time makes stack structure that a local plane explains.
    saturated_min_snr : float
        A track with saturated pixels is accepted only if its robust SNR reaches this: a star
        that saturates a 12-bit pixel is thousands of sigma strong.
    max_candidates : int
        At most this many candidates are examined (brightest first).
    min_visible_frames : int
        A track must lie inside the detector in at least this many frames.
    min_separation_px : float
        Candidates closer than this to a stronger one are duplicates.
    max_velocity_error : float
        Accepted tracks have |vx_fit / V_x - 1| below this (when enough frames measure it).
    max_vy_px_s : float
        Accepted tracks drift along y by less than this, pixels per second.
    max_straightness_px : float
        Accepted tracks have per-frame centres within this RMS of a straight line.
    min_concentration : float
        Point-like test: the fraction of the co-moving 3 x 3 peak energy that stands above the
        surrounding ring level.
    sidelobe_ratio : float
        A peak within 15 px (x) and 8 px (y) of an accepted track whose stack peak is this many
        times higher is taken as that track's ripple (6.7 magnitudes fainter) and not examined.
    highpass_px : int
        Size of the box removed from the stack as residual smooth background, when the
        background changes during the sequence (stray light).
    line_fraction : float
        Line detector: lines whose integral reaches this fraction of the strongest are kept.
    line_min_coverage : float
        Line detector: fraction of the line's l pixels that must be non-zero in the fused image.
    """

    candidate_sigma: float = 5.0
    accept_sigma: float = 6.5
    robust_fraction: float = 0.8
    saturated_min_snr: float = 100.0
    max_candidates: int = 40
    min_visible_frames: int = 6
    min_separation_px: float = 1.5
    max_velocity_error: float = 0.35
    max_vy_px_s: float = 0.35
    max_straightness_px: float = 1.0
    min_concentration: float = 0.5
    highpass_px: int = 15
    sidelobe_ratio: float = 500.0
    line_fraction: float = 0.5
    line_min_coverage: float = 0.5


@dataclasses.dataclass(frozen=True)
class TrackCandidate:
    """One candidate track, accepted or rejected.

    Attributes
    ----------
    x0, y0, x1, y1 : float
        Predicted star position at the first and the last frame, pixels.
    x_ref, y_ref, t_ref : float
        Position at the reference time ``t_ref`` (seconds).
    velocity : float
        Drift velocity used for the track, pixels per second along +x.
    score : float
        Detection score: stack detector, the signal-to-noise ratio in the co-moving stack; line
        detector, the line integral over the strongest line's.
    robust_snr : float
        Stack detector: the SNR of the per-frame fluxes with the two brightest frames left out.
    support : int
        Frames in which the star shows (flux above 2 sigma, or a segmented pixel for the line
        detector).
    n_visible : int
        Frames in which the predicted position lies inside the detector.
    vx_fit, vy_fit : float
        Velocity of a line fitted to the per-frame centres, pixels per second (NaN if unmeasured).
    straightness : float
        RMS of the per-frame centres about that line, pixels (NaN if unmeasured).
    accepted : bool
    reason : str
        Why it was rejected (empty when accepted).
    detector : str
        ``"stack"`` or ``"line"``.
    saturated : bool
        Saturated pixels lie on the track.
    evidence : TrackEvidence or None
        What the stack detector's checks computed for an accepted track, so that the
        measurement does not compute it again (not part of comparisons or the repr).
    """

    x0: float
    y0: float
    x1: float
    y1: float
    x_ref: float
    y_ref: float
    t_ref: float
    velocity: float
    score: float
    support: int
    n_visible: int
    robust_snr: float = float("nan")
    vx_fit: float = float("nan")
    vy_fit: float = float("nan")
    straightness: float = float("nan")
    accepted: bool = False
    reason: str = ""
    detector: str = "stack"
    saturated: bool = False
    evidence: TrackEvidence | None = dataclasses.field(default=None, repr=False, compare=False)

    def positions(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predicted (x, y) at the given times, seconds."""
        t = np.asarray(times, dtype=float)
        return self.x_ref + self.velocity * (t - self.t_ref), np.full(t.shape, self.y_ref)


@dataclasses.dataclass(frozen=True)
class RegionOfInterest:
    """A box of the detector around a track: rows [r0, r1) (x), columns [c0, c1) (y)."""

    r0: int
    r1: int
    c0: int
    c1: int

    @property
    def origin(self) -> tuple[int, int]:
        return self.r0, self.c0

    def cut(self, cube: np.ndarray) -> np.ndarray:
        return cube[..., self.r0 : self.r1, self.c0 : self.c1]


@dataclasses.dataclass(frozen=True)
class TrackEvidence:
    """The stack detector's per-track work, handed on to ``giirs.pipeline.measure_track``.

    Attributes
    ----------
    roi : RegionOfInterest
        Region of the track (``roi_for_track`` with ``TRACK_MARGIN_PX``).
    unclipped : ndarray, shape (C, h, w), float32
        Eq. 4 fixed noise removed from the raw region, not clipped (Eq. 5 without the clip).
    com : (x, y, flux) of ndarrays, shape (C,)
        Centres of mass (Eq. 12) in region coordinates and their energies, from
        :func:`giirs.centroid.track_com` on the clipped region at the predicted positions.
    line : LineFit or None
        The motion check's Eq. 13-14 fit (detector coordinates) when it used every frame,
        and so is the fit the measurement would make.
    """

    roi: RegionOfInterest
    unclipped: np.ndarray
    com: tuple[np.ndarray, np.ndarray, np.ndarray]
    line: LineFit | None = None


#: Margin of the region of interest around a predicted track, pixels: room for the 7 x 7 boxes
#: of the checks and the PSF fit's rows and columns (2 + 1 px) plus a seed error.
TRACK_MARGIN_PX = 5


def roi_for_track(
    x: np.ndarray, y: np.ndarray, shape: tuple[int, int], margin: int = 5
) -> RegionOfInterest:
    """Smallest box holding the positions ``x, y`` plus ``margin`` pixels, clipped to ``shape``."""
    return roi_for_tracks(np.asarray(x, float)[None], np.asarray(y, float)[None], shape,
                          margin)[0]


def roi_for_tracks(
    x: np.ndarray, y: np.ndarray, shape: tuple[int, int], margin: int = 5
) -> list[RegionOfInterest]:
    """:func:`roi_for_track` of every row of ``x, y`` (shape (K, C); NaN positions ignored)."""
    with np.errstate(invalid="ignore"):
        x_lo, x_hi = np.nanmin(x, axis=1), np.nanmax(x, axis=1)
        y_lo, y_hi = np.nanmin(y, axis=1), np.nanmax(y, axis=1)
    r0 = np.maximum(np.floor(x_lo).astype(int) - margin, 0)
    r1 = np.maximum(np.minimum(np.ceil(x_hi).astype(int) + margin + 1, shape[0]), r0 + 1)
    c0 = np.maximum(np.floor(y_lo).astype(int) - margin, 0)
    c1 = np.maximum(np.minimum(np.ceil(y_hi).astype(int) + margin + 1, shape[1]), c0 + 1)
    return [RegionOfInterest(*box)
            for box in zip(r0.tolist(), r1.tolist(), c0.tolist(), c1.tolist(), strict=True)]


def estimate_pixel_noise(frames: np.ndarray, step: int = 3) -> float:
    """Per-pixel temporal noise sigma from two middle frames: 1.4826 MAD(I_a - I_b) / sqrt 2.

    The difference removes the fixed noise; the median ignores the few star pixels. Every
    ``step``-th row and column (about 9,000 pixels) pins sigma to about 1 %.
    """
    a = frames.shape[0] // 2
    diff = np.subtract(frames[a, ::step, ::step], frames[a - 1, ::step, ::step],
                       dtype=np.float32)
    return mad_sigma(diff) / float(np.sqrt(2.0))


_BINOMIAL = np.array([0.25, 0.5, 0.25], dtype=np.float32)


def _binomial_smooth(image: np.ndarray, axis: int) -> np.ndarray:
    """``image`` correlated with (1/4, 1/2, 1/4) along ``axis``, edges reflected.

    The same as ``ndimage.correlate1d(image, _BINOMIAL, axis)`` (mode "reflect") to float32
    rounding, in three array operations instead of a generic kernel loop (3x faster here).
    """
    result = np.empty_like(image, order="C")  # C order whatever the axis, like the input
    a, out = np.moveaxis(image, axis, 0), np.moveaxis(result, axis, 0)
    np.add(a[:-2], a[2:], out=out[1:-1])
    out[1:-1] *= 0.25
    out[1:-1] += 0.5 * a[1:-1]
    out[0] = 0.75 * a[0] + 0.25 * a[1]
    out[-1] = 0.75 * a[-1] + 0.25 * a[-2]
    return result


def _normalised_stack(
    frames: np.ndarray, times: np.ndarray, velocity: float, t_ref: float, highpass: int | None,
    pad: int = 0, min_coverage: int = 1, pixel_sigma: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    stack, coverage = comoving_stack(frames, times, velocity, t_ref, subtract_mean=True,
                                     pad=pad)
    if highpass:
        # Only a background that changes in time survives the Eq. 1 subtraction, and smoothly.
        stack -= ndimage.uniform_filter(stack, highpass, mode="nearest")
    along_x = _binomial_smooth(stack, 0)
    smooth = _binomial_smooth(along_x, 1)
    full = np.nonzero(coverage == frames.shape[0])[0]
    rows = slice(full[0], full[-1] + 1, 3) if full.size else slice(None, None, 3)
    sigma = mad_sigma(smooth[rows, ::3])
    # Without noise the MAD vanishes; the smoothed stack of C frames of pixel noise s has a
    # standard deviation of about 0.85 * 0.375 * sqrt(C) * s (binomial weights, Eq. 1 removal).
    sigma = max(sigma, 0.8 * 0.85 * 0.375 * np.sqrt(frames.shape[0]) * pixel_sigma)
    scale = np.sqrt(np.maximum(coverage, 1) / frames.shape[0]).astype(np.float32)
    norm = smooth / (np.float32(max(sigma, 1e-6)) * scale[:, None])
    norm[coverage < min_coverage] = 0.0
    return stack, norm, along_x


def _peaks(norm: np.ndarray, along_x: np.ndarray, threshold: float, limit: int, min_sep: float
           ) -> list[tuple[int, int]]:
    """Pixels above ``threshold`` in ``norm`` that are local maxima of ``along_x``.

    The threshold uses the fully smoothed, normalised stack (the matched filter); the local
    maxima are taken before the smoothing along y, which would merge a star 2.5 px from a
    brighter one into its shoulder (a 0.3 px PSF has no width in y to smooth over).
    """
    # flatnonzero + divmod: 2-D np.nonzero costs 20x more here
    xs, ys = np.divmod(np.flatnonzero(norm >= threshold), norm.shape[1])
    if xs.size == 0:
        return []
    # Local maxima of along_x over the 3 x 3 neighbourhood (edges replicated), tested on the
    # pixels above the threshold only.
    n_x, n_y = along_x.shape
    di, dj = np.meshgrid(np.arange(-1, 2), np.arange(-1, 2), indexing="ij")
    neighbours = along_x[np.clip(xs[:, None] + di.ravel(), 0, n_x - 1),
                         np.clip(ys[:, None] + dj.ravel(), 0, n_y - 1)]
    local_max = along_x[xs, ys] >= neighbours.max(axis=1)
    xs, ys = xs[local_max], ys[local_max]
    order = np.argsort(norm[xs, ys])[::-1]
    peaks: list[tuple[int, int]] = []
    for k in order:
        i, j = int(xs[k]), int(ys[k])
        if any((i - a) ** 2 + (j - b) ** 2 < min_sep**2 for a, b in peaks):
            continue
        peaks.append((i, j))
        if len(peaks) >= limit:
            break
    return peaks


def _refine_peak(stack: np.ndarray, i: int, j: int) -> tuple[float, float]:
    """Sub-pixel peak of the co-moving stack: centre of mass of the positive 3 x 3 values."""
    r0, c0 = max(i - 1, 0), max(j - 1, 0)
    w = np.clip(stack[r0 : i + 2, c0 : j + 2].astype(np.float64), 0, None)
    if w.sum() <= 0:
        return float(i), float(j)
    xs = np.arange(r0, r0 + w.shape[0])
    ys = np.arange(c0, c0 + w.shape[1])
    return float(w.sum(1) @ xs / w.sum()), float(w.sum(0) @ ys / w.sum())


def _concentration(stack: np.ndarray, i: int, j: int) -> float:
    """Share of the 3 x 3 peak energy above the level of the ring from 2 to 3 pixels out."""
    n_x, n_y = stack.shape
    big = stack[max(i - 3, 0) : i + 4, max(j - 3, 0) : j + 4].astype(np.float64)
    core = stack[max(i - 1, 0) : i + 2, max(j - 1, 0) : j + 2].astype(np.float64)
    ring_n = big.size - core.size
    if ring_n <= 0 or core.sum() <= 0:
        return 0.0
    ring_level = (big.sum() - core.sum()) / ring_n
    return float((core.sum() - ring_level * core.size) / core.sum())


_RING = np.ones((7, 7), bool)
_RING[2:5, 2:5] = False
_RING_XY = np.stack([np.ones(40), *(np.indices((7, 7)).reshape(2, -1)[:, _RING.ravel()] - 3)],
                    axis=1)  # design (1, dx, dy) of a plane over the ring pixels
_RING_XX = np.einsum("pi,pj->pij", _RING_XY, _RING_XY).reshape(40, 9)  # per-pixel X^T X terms
_RING_NORMAL_INV = np.linalg.inv(_RING_XY.T @ _RING_XY)  # symmetric: rhs @ it solves
_WEIGHTS = np.outer(_BINOMIAL, _BINOMIAL).astype(float)  # the stack's smoothing kernel
_CORE_DX, _CORE_DY = np.indices((3, 3)) - 1  # offsets of the 3 x 3 core from its centre


def _frame_fluxes(
    cubes: np.ndarray, origins: np.ndarray, sizes: np.ndarray, x: np.ndarray, y: np.ndarray,
    local_background: bool,
) -> np.ndarray:
    """Per-frame fluxes of K tracks with the stack's 3 x 3 binomial weights at round(x, y).

    Weighted like the co-moving stack, the per-frame fluxes add up to (almost) the stack's
    own statistic, so leaving out the brightest frames tests whether the stack peak is spread
    over the frames. With ``local_background`` a plane fitted to the ring from 2 to 3 pixels
    out is taken off each frame first: the Eq. 4 mask cannot remove a background that changes
    during the sequence, and near the shaded corners that background is steep. NaN where the
    position is outside the region; windows cut by the detector edge are summed as far as
    they go. All tracks and frames are done together: under stray light the stack holds tens
    of candidates, and one at a time their Python overhead was most of the detector's time.

    Parameters
    ----------
    cubes : ndarray, shape (K, C, h, w)
        Each track's region of the Eq. 4 denoised frames, in the first ``sizes[k]`` rows and
        columns (the rest is ignored).
    origins : ndarray of int, shape (K, 2)
        Detector (row, column) of each region's first pixel.
    sizes : ndarray of int, shape (K, 2)
        Rows and columns of each region.
    x, y : ndarray, shape (K, C)
        Predicted positions, detector pixels (NaN: no position in that frame).
    local_background : bool

    Returns
    -------
    ndarray, shape (K, C)
        Fluxes, counts.
    """
    k, n, h_max, w_max = cubes.shape
    h, w = sizes[:, :1], sizes[:, 1:]
    known = np.isfinite(x) & np.isfinite(y)
    i = np.floor(np.where(known, x, 0.0) + 0.5).astype(int) - origins[:, :1]
    j = np.floor(np.where(known, y, 0.0) + 0.5).astype(int) - origins[:, 1:]
    ok = known & (i >= 0) & (i < h) & (j >= 0) & (j < w)
    pad = 3
    off = np.arange(-pad, pad + 1)
    # The 7 x 7 box of every track and frame, NaN outside the track's region.
    ii = np.minimum(np.maximum(i, 0), h - 1)[..., None, None] + off[:, None]  # (K, C, 7, 1)
    jj = np.minimum(np.maximum(j, 0), w - 1)[..., None, None] + off  # (K, C, 1, 7)
    inside = ((ii >= 0) & (ii < h[..., None, None])) & ((jj >= 0) & (jj < w[..., None, None]))
    box = cubes[np.arange(k)[:, None, None, None], np.arange(n)[:, None, None],
                np.clip(ii, 0, h_max - 1), np.clip(jj, 0, w_max - 1)]
    box = np.where(inside, box, np.float32(np.nan))
    box = box.reshape(k * n, 2 * pad + 1, 2 * pad + 1).astype(float)  # (K C, 7, 7)
    if local_background:
        ring = box.reshape(k * n, -1)[:, _RING.ravel()]
        good = np.isfinite(ring)
        # A plane per frame over the ring pixels inside the detector, all frames at once: the
        # normal equations X^T W_k X c_k = X^T W_k r_k with W_k the frame's 0/1 pixel weights.
        # A whole ring shares one matrix; rings cut by the detector edge are solved together
        # (by pseudo-inverse if the pixels left make the system degenerate: the minimum-norm
        # least-squares solution, as lstsq would give); fewer than 6 pixels: no plane.
        rhs = np.where(good, ring, 0.0) @ _RING_XY
        coef = rhs @ _RING_NORMAL_INV
        cut = ~good.all(axis=1)
        if cut.any():
            # (frames with no position in the region have a cut ring too, but no flux)
            part = cut & (good.sum(axis=1) >= 6) & ok.ravel()
            normal = (good[part].astype(float) @ _RING_XX).reshape(-1, 3, 3)
            coef[cut] = 0.0
            try:
                coef[part] = np.linalg.solve(normal, rhs[part][..., None])[..., 0]
            except np.linalg.LinAlgError:
                coef[part] = np.einsum("kij,kj->ki", np.linalg.pinv(normal), rhs[part])
    core = box[:, pad - 1 : pad + 2, pad - 1 : pad + 2]
    if local_background:  # the plane at the core's pixels (only they are summed)
        core = core - (coef[:, 0, None, None] + coef[:, 1, None, None] * _CORE_DX
                       + coef[:, 2, None, None] * _CORE_DY)
    flux = np.einsum("kij,ij->k", np.where(np.isnan(core), 0.0, core), _WEIGHTS)  # nansum
    return np.where(ok, flux.reshape(k, n), np.nan)


def _visible(x: np.ndarray, y: np.ndarray, shape: tuple[int, int], margin: float = 0.0
             ) -> np.ndarray:
    """Frames whose predicted position lies on the detector (pixel i covers [i - .5, i + .5)),
    at least ``margin`` pixels inside."""
    lo = -0.5 + margin
    return ((x >= lo) & (x < shape[0] - 0.5 - margin) & (y >= lo)
            & (y < shape[1] - 0.5 - margin))


def background_varies(frames: np.ndarray, noise_sigma: float, step: int = 8) -> bool:
    """True when the frame-median level changes during the sequence beyond its noise.

    Stray light near local midnight brightens the sky within the 8 s of a sequence; the fixed
    noise masks (Eq. 1, 4) then leave a residual that the checks must take off locally.
    """
    sample = frames[:, ::step, ::step].reshape(frames.shape[0], -1).astype(np.float32)
    # Frame means of values clipped to 6 sigma about the sequence median ignore stars and impulse
    # hits but, unlike the median of integer counts, do not jump by half a count; a sky that
    # brightens by more than the clip still moves them by the clip width.
    sigma = float(np.sqrt(noise_sigma**2 + 1.0 / 12.0))
    centre = median(sample[sample.shape[0] // 2])
    levels = np.clip(sample, centre - 6 * sigma, centre + 6 * sigma).mean(axis=1)
    spread = float(np.max(levels) - np.min(levels))
    return spread > 8.0 * sigma / np.sqrt(sample.shape[1])


@dataclasses.dataclass(frozen=True, eq=False)
class _PredictedTrack:
    """A stack peak as a track: reference position and the position in every frame."""

    x_ref: float
    y_ref: float
    x_pred: np.ndarray
    y_pred: np.ndarray
    vis: np.ndarray


def _predicted_track(stack: np.ndarray, i: int, j: int, pad: int, velocity: float,
                     times: np.ndarray, t_ref: float, shape: tuple[int, int]
                     ) -> _PredictedTrack:
    """The track of stack peak (i, j): sub-pixel reference position, drift over the frames."""
    x_ref, y_ref = _refine_peak(stack, i, j)
    x_ref -= pad  # stack row -> detector x
    x_pred = x_ref + velocity * (times - t_ref)
    y_pred = np.full_like(times, y_ref)
    return _PredictedTrack(x_ref, y_ref, x_pred, y_pred, _visible(x_pred, y_pred, shape))


def _track_evidence(
    frames: np.ndarray, tracks: list[_PredictedTrack], n_s: int, counts: np.ndarray,
    local_background: bool,
) -> dict[_PredictedTrack, tuple[RegionOfInterest, np.ndarray, np.ndarray, np.ndarray, float]]:
    """Region, raw and Eq. 4 denoised cut, per-frame flux and local noise of each track.

    All tracks are done together, with the same numbers as one track at a time: their
    regions are stacked side by side (zero-padded to the largest), so Eq. 4
    (:func:`giirs.noise.exclusion_masks`, a per-pixel operation) and the fluxes
    (:func:`_frame_fluxes`, which is told each region's size) are one call each; the noise
    (:func:`giirs.robust.row_mad_sigmas`) takes the regions of one shape together.

    Returns
    -------
    dict
        track (hashed by identity) -> (roi, raw cut (C, h, w), denoised cut (C, h, w) float32,
        flux (C,), local pixel noise sigma).
    """
    if not tracks:
        return {}
    n = frames.shape[0]
    x = np.stack([t.x_pred for t in tracks])
    y = np.stack([t.y_pred for t in tracks])
    rois = roi_for_tracks(x, y, frames.shape[1:], margin=TRACK_MARGIN_PX)
    origins = np.array([roi.origin for roi in rois])
    sizes = np.array([(roi.r1 - roi.r0, roi.c1 - roi.c0) for roi in rois])
    h_max, w_max = sizes.max(axis=0)
    raw = np.zeros((len(tracks), n, h_max, w_max), frames.dtype)
    for k, roi in enumerate(rois):
        raw[k, :, : sizes[k, 0], : sizes[k, 1]] = roi.cut(frames)
    # Eq. 4 on all regions at once: frames along the first axis, every region's pixels side
    # by side (the masks are per pixel, so each region gets its own Eq. 4).
    pixels = raw.transpose(1, 0, 2, 3).reshape(n, -1)
    denoised = remove_fixed_noise(pixels, exclusion_masks(pixels, n_s), clip=False)
    denoised = np.ascontiguousarray(
        denoised.reshape(n, len(tracks), h_max, w_max).transpose(1, 0, 2, 3))
    visible = np.stack([t.vis for t in tracks])
    flux = _frame_fluxes(denoised, origins, sizes, np.where(visible, x, np.nan), y,
                         local_background)
    cuts = [(raw[k, :, :h, :w], denoised[k, :, :h, :w]) for k, (h, w) in enumerate(sizes)]
    sigma = np.empty(len(tracks))
    mask_noise = np.sqrt(1.0 + 1.0 / counts.mean())  # the Eq. 4 mask's share of the noise
    for h, w in {tuple(size) for size in sizes.tolist()}:
        same = np.flatnonzero((sizes[:, 0] == h) & (sizes[:, 1] == w))
        flat = np.stack([cuts[k][1] for k in same]).reshape(same.size * n, h * w)
        local = (flat - row_medians(flat)[:, None]).reshape(same.size, n * h * w)
        sigma[same] = row_mad_sigmas(local) / mask_noise
    return {t: (roi, *cut, flux[k], float(sigma[k]))
            for k, (t, roi, cut) in enumerate(zip(tracks, rois, cuts, strict=True))}


def detect_stack(
    frames: np.ndarray,
    times: np.ndarray,
    *,
    velocity: float,
    n_s: int,
    noise_sigma: float | None = None,
    saturation: float | None = None,
    local_background: bool | None = None,
    config: DetectionConfig = DetectionConfig(),
) -> tuple[list[TrackCandidate], np.ndarray]:
    """Detect star tracks with the co-moving matched filter and check each one (our detector).

    Parameters
    ----------
    frames : ndarray, shape (C, N_x, N_y)
        Raw frames, counts.
    times : ndarray, shape (C,)
        Frame times, seconds.
    velocity : float
        Expected drift V_x, pixels per second (Eq. 2).
    n_s : int
        Frame threshold N^s of the Eq. 4 masks used in the checks (Eq. 3).
    noise_sigma : float, optional
        Per-pixel noise, counts; estimated from the frames when not given.
    saturation : float, optional
        Counts at which the detector saturates; tracks through saturated pixels are rejected.
    local_background : bool, optional
        Take a local background off the per-frame checks; default: when
        :func:`background_varies`.
    config : DetectionConfig

    Returns
    -------
    candidates : list of TrackCandidate
        All examined candidates, brightest first; accepted ones have ``accepted=True``.
    stack : ndarray, shape (N_x, N_y)
        The co-moving stack (high-passed), counts, for display.
    """
    times = np.asarray(times, dtype=float)
    t_ref = float(np.mean(times))
    shape = frames.shape[1:]
    sigma_pix = estimate_pixel_noise(frames) if noise_sigma is None else float(noise_sigma)
    if local_background is None:
        local_background = background_varies(frames, sigma_pix)
    # Pad the stack by half a track: stars entering or leaving the frame have their t_ref
    # position outside the detector.
    pad = int(np.ceil(0.5 * abs(velocity) * float(np.ptp(times)))) + 1
    stack, norm, along_x = _normalised_stack(frames, times, velocity, t_ref,
                                    config.highpass_px if local_background else None,
                                    pad=pad, min_coverage=config.min_visible_frames,
                                    pixel_sigma=max(sigma_pix, 1.0 / np.sqrt(12.0)))
    peaks = _peaks(norm, along_x, config.candidate_sigma, config.max_candidates,
                   config.min_separation_px)
    counts = exclusion_counts(frames.shape[0], n_s)
    # binomial-weighted 3 x 3 flux (sum w^2 = 0.1406) of pixels with the Eq. 4 mask noise; a
    # background plane fitted to 40 ring pixels adds about its value at the centre (1/40).
    weight2 = float((_WEIGHTS**2).sum())
    var = weight2 * (1.0 + 1.0 / counts) + (1.0 / 40.0 if local_background else 0.0)
    sigma_f_unit = np.sqrt(var)  # times the pixel noise at the track
    tracks = [_predicted_track(stack, i, j, pad, velocity, times, t_ref, shape)
              for i, j in peaks]
    # The per-frame evidence of every track that stays long enough on the detector, computed
    # for all of them at once (also for those the loop below will find to be duplicates or
    # sidelobes: checking them together costs less than checking them one by one).
    evidence = _track_evidence(frames, [t for t in tracks
                                        if t.vis.sum() >= config.min_visible_frames],
                               n_s, counts, local_background)
    candidates: list[TrackCandidate] = []
    accepted_xy: list[tuple[float, float]] = []
    accepted_peak: list[float] = []
    for (i, j), track in zip(peaks, tracks, strict=True):
        x_ref, y_ref, x_pred, y_pred, vis = (track.x_ref, track.y_ref, track.x_pred,
                                             track.y_pred, track.vis)
        score = float(norm[i, j])
        base = dict(x0=float(x_pred[0]), y0=y_ref, x1=float(x_pred[-1]), y1=y_ref,
                    x_ref=x_ref, y_ref=y_ref, t_ref=t_ref, velocity=velocity,
                    n_visible=int(vis.sum()), detector="stack", score=score)
        # One star's stack peak spreads ~2 px along x (smear, rounded shifts) but not along y,
        # where a second star 2.5 px away must stay a star of its own.
        dup = next((k for k, (a, b) in enumerate(accepted_xy)
                    if abs(a - x_ref) < 2.5 and abs(b - y_ref) < config.min_separation_px),
                   None)
        if dup is not None:
            candidates.append(TrackCandidate(**base, support=0,
                                             reason=f"duplicate of track {dup}"))
            continue
        # The tiny ripples around a very bright track are not worth a look.
        bright = next((k for k, (a, b) in enumerate(accepted_xy)
                       if abs(a - x_ref) <= 15 and abs(b - y_ref) <= 8
                       and accepted_peak[k] > config.sidelobe_ratio * score), None)
        if bright is not None:
            candidates.append(TrackCandidate(
                **base, support=0,
                reason=f"sidelobe of track {bright} ({accepted_peak[bright] / score:.0f}x "
                       "brighter)"))
            continue
        if vis.sum() < config.min_visible_frames:
            candidates.append(TrackCandidate(
                **base, support=0,
                reason=f"inside the detector in only {int(vis.sum())} frames"))
            continue
        roi, raw, denoised, flux, sigma_local = evidence[track]
        good = np.isfinite(flux)
        # The noise where the track is: stray light makes it larger than the frame's typical
        # noise (shot noise grows with the sky), the lens-hood shade smaller.
        sigma_f = sigma_f_unit * max(sigma_local, 1.0 / np.sqrt(12.0))
        f = np.sort((flux / sigma_f)[good])
        kept = f[: max(f.size - 2, 1)]  # an impulse hit lives in one frame: leave two out
        robust = float(kept.sum() / np.sqrt(kept.size)) if kept.size else 0.0
        support = int(np.sum(flux[good] > 2.0 * sigma_f[good]))
        saturated = False
        if saturation is not None:
            # A star bright enough to saturate is still a star: the fits leave those pixels
            # out. Saturated stray-light blobs fail the point-like test below.
            jc = int(round(y_ref)) - roi.c0
            saturated = bool((raw[:, :, max(jc - 2, 0) : jc + 3] >= saturation).any())
        reason = ""
        needed = config.robust_fraction * config.accept_sigma
        if score < config.accept_sigma:
            reason = f"stack SNR {score:.1f} < {config.accept_sigma:g}"
        elif robust < needed:
            reason = (f"signal not spread over the frames: robust SNR {robust:.1f} < "
                      f"{needed:.1f} (stack {score:.1f} sigma, {support}/{int(good.sum())} "
                      "frames with signal)")
            if support <= 2:
                reason += ": single-frame impulse (cosmic ray?)"
        if not reason and saturated and robust < config.saturated_min_snr:
            # Only a bright star saturates by itself; near a faint track, clipped pixels are a
            # hot pixel or sky under stray light reaching full scale, changing in time.
            reason = (f"saturated pixels on a faint track (robust SNR {robust:.1f} < "
                      f"{config.saturated_min_snr:g}): clipped sky or hot pixel")
        if not reason:
            conc = _concentration(stack, i, j)
            if conc < config.min_concentration:
                reason = f"extended, not point-like (concentration {conc:.2f})"
        cand = TrackCandidate(**base, robust_snr=robust, support=support, saturated=saturated,
                              reason=reason)
        if reason:
            candidates.append(cand)
            continue
        cand, reason, com, line = _check_motion(cand, denoised, roi, times, x_pred, y_pred,
                                                vis, flux, sigma_f, config)
        candidates.append(dataclasses.replace(
            cand, accepted=not reason, reason=reason,
            evidence=None if reason else TrackEvidence(roi, denoised, com, line)))
        if not reason:
            accepted_xy.append((x_ref, y_ref))
            accepted_peak.append(score)
    return candidates, stack[pad : pad + shape[0]]


def _check_motion(
    cand: TrackCandidate,
    denoised: np.ndarray,
    roi: RegionOfInterest,
    times: np.ndarray,
    x_pred: np.ndarray,
    y_pred: np.ndarray,
    vis: np.ndarray,
    flux: np.ndarray,
    sigma_f: np.ndarray,
    config: DetectionConfig,
) -> tuple[TrackCandidate, str, tuple[np.ndarray, np.ndarray, np.ndarray], LineFit | None]:
    """Velocity and straightness of the per-frame centres where the star clearly shows.

    Returns the candidate with its measured motion, the reason for a rejection ("" when it
    passes), the centres of mass it measured (region coordinates, with their energies) and
    its line fit when every frame took part in it (None otherwise).
    """
    clipped = np.maximum(denoised, 0.0)
    com = track_com(clipped, x_pred - roi.r0, y_pred - roi.c0)
    xc, yc, _ = com
    strong = vis & np.isfinite(flux) & (flux > 3.0 * sigma_f) & np.isfinite(xc) & np.isfinite(yc)
    if strong.sum() < 6 or np.ptp(times[strong]) < 0.5 * np.ptp(times):
        return cand, "", com, None  # too faint to measure the motion: the stack test stands
    # With every frame strong this is the very fit the measurement makes (same data, t_ref).
    fit = fit_track_lsf(times[strong], xc[strong] + roi.r0, yc[strong] + roi.c0)
    cand = dataclasses.replace(cand, vx_fit=fit.vx, vy_fit=fit.vy, straightness=fit.rms)
    v = cand.velocity
    if abs(fit.vx / v - 1.0) > config.max_velocity_error:
        return (cand, f"velocity {fit.vx:.2f} px/s disagrees with the expected {v:.2f} px/s",
                com, None)
    if abs(fit.vy) > config.max_vy_px_s:
        return cand, f"drifts along y at {fit.vy:.2f} px/s", com, None
    if fit.rms > config.max_straightness_px:
        return cand, f"not a straight track (RMS {fit.rms:.2f} px)", com, None
    return cand, "", com, fit if strong.all() else None


def line_integrals(fused: np.ndarray, length: int) -> np.ndarray:
    """Sum of ``fused`` over every l x 2 band starting at (x, y): rows x .. x+l-1, columns y, y+1.

    Returns
    -------
    ndarray, shape (N_x - l + 1, N_y - 1)
    """
    cs = np.concatenate([np.zeros((1, fused.shape[1]), np.float64),
                         np.cumsum(fused, axis=0, dtype=np.float64)])
    along = cs[length:] - cs[:-length]
    return along[:, :-1] + along[:, 1:]


def detect_lines(
    fused: np.ndarray,
    segmented: np.ndarray,
    times: np.ndarray,
    *,
    velocity: float,
    length: float,
    config: DetectionConfig = DetectionConfig(),
) -> list[TrackCandidate]:
    """Search the fused image (Eq. 8) for l-pixel-long lines along x (Eq. 9): the paper's detector.

    Every 2-pixel-wide band of l pixels along x is integrated; local maxima are candidates.
    A line is accepted when its integral reaches ``line_fraction`` of the strongest line's and
    at least ``line_min_coverage`` of its l pixels are non-zero. Each accepted line's track is
    centred on the line, moving at ``velocity``.

    Parameters
    ----------
    fused : ndarray, shape (N_x, N_y)
        Trajectory image (Eq. 8).
    segmented : ndarray, shape (C, N_x, N_y)
        Segmented frames (Eq. 6): the support of a line is the number of frames with a
        segmented pixel near its predicted position.
    times : ndarray, shape (C,)
    velocity : float
        Pixels per second (Eq. 2).
    length : float
        Track length l, pixels (Eq. 9).

    Returns
    -------
    list of TrackCandidate
    """
    times = np.asarray(times, dtype=float)
    t_ref = float(np.mean(times))
    n = max(int(round(length)), 2)
    integ = line_integrals(fused, n)
    cover = line_integrals((fused > 0).astype(np.float32), n)
    flat = np.argsort(integ, axis=None)[::-1]
    best = float(integ.flat[flat[0]]) if flat.size else 0.0
    candidates: list[TrackCandidate] = []
    taken: list[tuple[int, int]] = []
    for idx in flat[: 50 * config.max_candidates]:
        value = float(integ.flat[idx])
        if value <= 0 or len(candidates) >= config.max_candidates:
            break
        i, j = np.unravel_index(int(idx), integ.shape)
        if any(abs(i - a) < n and abs(j - b) < 3 for a, b in taken):  # overlaps a stronger line
            continue
        taken.append((int(i), int(j)))
        x_mid = i + (n - 1) / 2.0
        y_mid = j + 0.5
        x_pred = x_mid + velocity * (times - t_ref)
        support = 0
        for k, xk in enumerate(x_pred):
            a = int(np.floor(xk + 0.5))
            if 0 <= a < segmented.shape[1]:
                support += bool(segmented[k, max(a - 1, 0) : a + 2, j : j + 2].any())
        nonzero = float(cover[i, j])  # non-zero pixels in the 2-pixel-wide band
        reason = ""
        if value < config.line_fraction * best:
            reason = f"line integral {value:.0f} < {config.line_fraction:g} x strongest {best:.0f}"
        elif nonzero < config.line_min_coverage * n:
            reason = f"only {nonzero:.0f} non-zero pixels along the {n}-pixel line"
        candidates.append(TrackCandidate(
            x0=float(x_pred[0]), y0=y_mid, x1=float(x_pred[-1]), y1=y_mid, x_ref=x_mid,
            y_ref=y_mid, t_ref=t_ref, velocity=velocity, score=value / best if best else 0.0,
            support=support, n_visible=int(np.sum((x_pred >= 0) & (x_pred < fused.shape[0]))),
            accepted=not reason, reason=reason, detector="line"))
    return candidates
