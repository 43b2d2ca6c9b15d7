"""Frame-by-frame evidence for the stack detector's candidates.

A peak of the co-moving stack is a predicted track (:func:`predicted_tracks`). Its evidence
comes from the exactly (Eq. 4) denoised region of interest around it: per-frame fluxes with
the stack's own weights (optionally above a local background plane), the local pixel noise
(:func:`track_evidence`, for all candidates at once), and the velocity and straightness of its
per-frame centres of mass (:func:`check_motion`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from giirs.centroid import track_com
from giirs.detection.config import DetectionConfig
from giirs.detection.stack_image import BINOMIAL, CORE_HALF_PX, RING_HALF_PX, refine_peaks
from giirs.fit import LineFit, fit_track_lsf
from giirs.geometry import on_detector, pixel_index
from giirs.noise import exclusion_masks, remove_fixed_noise
from giirs.result import track_positions
from giirs.robust import row_mad_sigmas, row_medians
from giirs.tracks import RegionOfInterest, TrackCandidate, roi_for_tracks

__all__ = ["PredictedTrack", "predicted_tracks", "frame_fluxes", "track_evidence",
           "check_motion", "WEIGHTS", "RING", "RING_PIXELS"]

_BOX = 2 * RING_HALF_PX + 1
_RING = np.ones((_BOX, _BOX), bool)
_RING[RING_HALF_PX - CORE_HALF_PX : RING_HALF_PX + CORE_HALF_PX + 1,
      RING_HALF_PX - CORE_HALF_PX : RING_HALF_PX + CORE_HALF_PX + 1] = False
#: The ring of the 7 x 7 box (2 to 3 pixels out), boolean.
RING = _RING
#: Pixels of the ring from 2 to 3 pixels out (40).
RING_PIXELS = int(_RING.sum())
_RING_XY = np.stack([np.ones(RING_PIXELS),
                     *(np.indices((_BOX, _BOX)).reshape(2, -1)[:, _RING.ravel()] - RING_HALF_PX)],
                    axis=1)  # design (1, dx, dy) of a plane over the ring pixels
_RING_XX = np.einsum("pi,pj->pij", _RING_XY, _RING_XY).reshape(RING_PIXELS, 9)  # X^T X terms
_RING_NORMAL_INV = np.linalg.inv(_RING_XY.T @ _RING_XY)  # symmetric: rhs @ it solves
#: The stack's 3 x 3 smoothing kernel: the per-frame fluxes are weighted like the stack.
WEIGHTS = np.outer(BINOMIAL, BINOMIAL).astype(float)
_CORE_DX, _CORE_DY = np.indices((2 * CORE_HALF_PX + 1,) * 2) - CORE_HALF_PX  # core offsets
#: A background plane (three unknowns) is fitted only to a ring with at least this many pixels
#: on the detector.
MIN_RING_PIXELS = 6
#: The motion check uses the frames where the star shows clearly: flux above this many sigma.
MOTION_MIN_SNR = 3.0
#: ... and needs at least this many such frames,
MOTION_MIN_FRAMES = 6
#: ... spanning at least this fraction of the sequence; else the stack test stands alone.
MOTION_MIN_SPAN = 0.5


@dataclasses.dataclass(frozen=True, eq=False)
class PredictedTrack:
    """A stack peak as a track: reference position and the position in every frame."""

    x_ref: float
    y_ref: float
    x_pred: np.ndarray
    y_pred: np.ndarray
    vis: np.ndarray


def predicted_tracks(stack: np.ndarray, peaks: list[tuple[int, int]], pad: int,
                     velocity: float, times: np.ndarray, t_ref: float, shape: tuple[int, int]
                     ) -> list[PredictedTrack]:
    """The tracks of the stack peaks (i, j): sub-pixel reference position, drift over the
    frames; all peaks at once.

    ``pad`` is the stack's extra rows before the detector's first; ``vis`` marks the frames
    in which the predicted position lies on a detector of ``shape`` pixels.
    """
    if not peaks:
        return []
    i, j = np.array(peaks, int).T
    x_ref, y_ref = refine_peaks(stack, i, j)
    x_ref -= pad  # stack row -> detector x
    x_pred, y_pred = track_positions(x_ref[:, None], velocity, y_ref[:, None], 0.0, t_ref,
                                     times)  # (K, C)
    vis = on_detector(x_pred, y_pred, shape)
    return [PredictedTrack(float(a), float(b), xp, yp, v) for a, b, xp, yp, v
            in zip(x_ref, y_ref, x_pred, y_pred, vis, strict=True)]


def frame_fluxes(
    cubes: np.ndarray, origins: np.ndarray, sizes: np.ndarray, x: np.ndarray, y: np.ndarray,
    local_background: bool,
) -> np.ndarray:
    """Per-frame fluxes of K tracks with the stack's 3 x 3 binomial weights at the pixel of (x, y).

    Weighted like the co-moving stack, the per-frame fluxes add up to (almost) the stack's
    own statistic, so leaving out the brightest frames tests whether the stack peak is spread
    over the frames. With ``local_background`` a plane fitted to the ring from 2 to 3 pixels
    out is taken off each frame first: the Eq. 4 mask cannot remove a background that changes
    during the sequence, and near the shaded corners that background is steep. NaN where the
    position is outside the region; windows cut by the detector edge are summed as far as
    they go. All tracks and frames are done together: under stray light the stack holds tens
    of candidates, and their Python overhead one at a time would be most of the detector's.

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
    i = pixel_index(np.where(known, x, 0.0)) - origins[:, :1]
    j = pixel_index(np.where(known, y, 0.0)) - origins[:, 1:]
    ok = known & (i >= 0) & (i < h) & (j >= 0) & (j < w)
    pad = RING_HALF_PX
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
        # least-squares solution, as lstsq would give); too few pixels: no plane.
        rhs = np.where(good, ring, 0.0) @ _RING_XY
        coef = rhs @ _RING_NORMAL_INV
        cut = ~good.all(axis=1)
        if cut.any():
            # (frames with no position in the region have a cut ring too, but no flux)
            part = cut & (good.sum(axis=1) >= MIN_RING_PIXELS) & ok.ravel()
            normal = (good[part].astype(float) @ _RING_XX).reshape(-1, 3, 3)
            coef[cut] = 0.0
            try:
                coef[part] = np.linalg.solve(normal, rhs[part][..., None])[..., 0]
            except np.linalg.LinAlgError:
                coef[part] = np.einsum("kij,kj->ki", np.linalg.pinv(normal), rhs[part])
    core = box[:, pad - CORE_HALF_PX : pad + CORE_HALF_PX + 1,
               pad - CORE_HALF_PX : pad + CORE_HALF_PX + 1]
    if local_background:  # the plane at the core's pixels (only they are summed)
        core = core - (coef[:, 0, None, None] + coef[:, 1, None, None] * _CORE_DX
                       + coef[:, 2, None, None] * _CORE_DY)
    flux = np.einsum("kij,ij->k", np.where(np.isnan(core), 0.0, core), WEIGHTS)  # nansum
    return np.where(ok, flux.reshape(k, n), np.nan)


def track_evidence(
    frames: np.ndarray, tracks: list[PredictedTrack], n_s: int, counts: np.ndarray,
    local_background: bool,
) -> dict[PredictedTrack, tuple[RegionOfInterest, np.ndarray, np.ndarray, np.ndarray, float]]:
    """Region, raw and Eq. 4 denoised cut, per-frame flux and local noise of each track.

    All tracks are done together, with the same numbers as one track at a time: their
    regions are stacked side by side (zero-padded to the largest), so Eq. 4
    (:func:`giirs.noise.exclusion_masks`, a per-pixel operation) and the fluxes
    (:func:`frame_fluxes`, which is told each region's size) are one call each; the noise
    (:func:`giirs.robust.row_mad_sigmas`) takes the regions of one shape together.

    Parameters
    ----------
    frames : ndarray, shape (C, N_x, N_y)
        Raw frames, counts.
    tracks : list of PredictedTrack
    n_s : int
        Frame threshold N^s of Eq. 4.
    counts : ndarray of int, shape (C,)
        C_i of Eq. 4 (:func:`giirs.noise.exclusion_counts`).
    local_background : bool
        Take a local background plane off the fluxes (:func:`frame_fluxes`).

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
    rois = roi_for_tracks(x, y, frames.shape[1:])
    origins = np.array([roi.origin for roi in rois])
    sizes = np.array([roi.size for roi in rois])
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
    flux = frame_fluxes(denoised, origins, sizes, np.where(visible, x, np.nan), y,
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


def check_motion(
    cand: TrackCandidate,
    denoised: np.ndarray,
    roi: RegionOfInterest,
    times: np.ndarray,
    track: PredictedTrack,
    flux: np.ndarray,
    sigma_f: np.ndarray,
    config: DetectionConfig,
) -> tuple[TrackCandidate, str, tuple[np.ndarray, np.ndarray, np.ndarray], LineFit | None]:
    """Velocity and straightness of the per-frame centres where the star clearly shows.

    Parameters
    ----------
    cand : TrackCandidate
        The candidate so far.
    denoised : ndarray, shape (C, h, w)
        Its region of the Eq. 4 denoised frames, not clipped.
    roi : RegionOfInterest
    times : ndarray, shape (C,)
    track : PredictedTrack
    flux, sigma_f : ndarray, shape (C,)
        Per-frame fluxes and their noise, counts.
    config : DetectionConfig

    Returns
    -------
    candidate : TrackCandidate
        With its measured motion.
    reason : str
        Why it is rejected ("" when it passes).
    com : (x, y, flux) of ndarrays, shape (C,)
        The centres of mass it measured (region coordinates) and their energies.
    line : LineFit or None
        Its line fit when every frame took part in it.
    """
    clipped = np.maximum(denoised, 0.0)
    com = track_com(clipped, track.x_pred - roi.r0, track.y_pred - roi.c0)
    xc, yc, _ = com
    strong = (track.vis & np.isfinite(flux) & (flux > MOTION_MIN_SNR * sigma_f)
              & np.isfinite(xc) & np.isfinite(yc))
    if strong.sum() < MOTION_MIN_FRAMES or np.ptp(times[strong]) < MOTION_MIN_SPAN * np.ptp(
            times):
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
