"""The stack detector (ours, the default): a co-moving matched filter with frame-by-frame checks.

The frames, freed of the Eq. 1 fixed noise, are summed along the expected drift (Eq. 2,
:mod:`giirs.detection.stack_image`), so the whole track of a star adds up on one spot with
sqrt(C) times the signal-to-noise ratio of a frame, and no per-frame threshold throws faint
signal away. Each peak is then checked frame by frame on the exactly (Eq. 4) denoised region
of interest (:mod:`giirs.detection.frame_checks`): robust signal-to-noise with the two
brightest frames left out (a cosmic ray lives in one frame), per-frame support, point-like
shape, velocity agreement and straightness of the per-frame centres.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from giirs import instrument
from giirs.detection.config import DetectionConfig
from giirs.detection.frame_checks import (
    RING,
    RING_PIXELS,
    WEIGHTS,
    check_motion,
    predicted_tracks,
    track_evidence,
)
from giirs.detection.point_source import check_point_source
from giirs.detection.sky_map import noise_ratio_at, saturation_guard
from giirs.detection.stack_image import (
    concentration,
    local_maxima,
    normalised_stack,
    strongest_peaks,
)
from giirs.geometry import pixel_index
from giirs.noise import exclusion_counts
from giirs.noise_stats import estimate_pixel_noise, sky_level_varies
from giirs.tracks import TrackCandidate, TrackEvidence

__all__ = ["detect_stack"]

#: A weaker peak closer than this along x (and than ``min_separation_px`` along y) to an
#: accepted track is that track again: one star's stack peak spreads ~2 px along x (smear,
#: rounded shifts) but not along y, where a second star 2.5 px away must stay a star.
DUPLICATE_X_PX = 2.5
#: How far (x, y) the ripples of a very bright track reach in the stack, pixels
#: (``DetectionConfig.sidelobe_ratio``).
SIDELOBE_REACH_PX = (15.0, 8.0)
#: A frame shows the star when its flux exceeds this many sigma (the candidate's support).
SUPPORT_SNR = 2.0
#: Frames an impulse hit can account for: the robust SNR leaves out this many brightest
#: frames, and a candidate with signal in no more frames is called a single-frame impulse.
IMPULSE_FRAMES = 2
#: Columns on either side of the track searched for saturated pixels.
SATURATION_HALF_WIDTH_PX = 2


def detect_stack(
    frames: np.ndarray,
    times: np.ndarray,
    *,
    velocity: float,
    n_s: int,
    noise_sigma: float | None = None,
    saturation: float | None = None,
    local_background: bool | None = None,
    peak: float | None = None,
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
        :func:`giirs.noise_stats.sky_level_varies`.
    peak : float, optional
        ``frames.max()`` of unsigned frames, when the caller has it (one pass over the cube
        saved).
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
        local_background = sky_level_varies(frames, sigma_pix)
    # Pad the stack by half a track: stars entering or leaving the frame have their t_ref
    # position outside the detector.
    pad = int(np.ceil(0.5 * abs(velocity) * float(np.ptp(times)))) + 1
    # Under a changing sky a row summed over part of the frames (a track entering or leaving)
    # holds the sky's trend, not zero: there only whole tracks are searched.
    coverage = frames.shape[0] if local_background else config.min_visible_frames
    # One pass for the frames' maximum, shared by the stack's exact sums of unsigned counts and
    # the saturation guard.
    if peak is None and frames.dtype.kind == "u":
        peak = float(frames.max())
    elif frames.dtype.kind != "u":
        peak = None
    stack, norm, along_x = normalised_stack(frames, times, velocity, t_ref,
                                            config.highpass_px if local_background else None,
                                            pad=pad, min_coverage=coverage,
                                            pixel_sigma=max(sigma_pix, instrument.ROUNDING_SIGMA),
                                            peak=peak)
    xs, ys = local_maxima(norm, along_x, config.candidate_sigma)
    values = norm[xs, ys]
    if local_background and config.sky_maps:
        # Under a changing sky: the SNR against the local noise, none next to saturated
        # structures (giirs.detection.sky_map), so that the candidates go to the dark sky. The
        # noise map (>= 1) only lowers the SNR: it is needed at these pixels only.
        values /= noise_ratio_at(frames, max(sigma_pix, instrument.ROUNDING_SIGMA), xs, ys, pad)
        guard = None if saturation is None else saturation_guard(frames, saturation, peak)
        if guard is not None:
            values[guard[np.clip(xs - pad, 0, shape[0] - 1), ys]] = 0.0
    flat = xs * norm.shape[1] + ys  # (ascending: local_maxima's row-major order)
    peaks = strongest_peaks(xs, ys, values, config.candidate_sigma, config.max_candidates,
                            config.min_separation_px)
    counts = exclusion_counts(frames.shape[0], n_s)
    # binomial-weighted 3 x 3 flux (sum w^2 = 0.1406) of pixels with the Eq. 4 mask noise; a
    # background plane fitted to the 40 ring pixels adds about its value at the centre (1/40).
    weight2 = float((WEIGHTS**2).sum())
    var = weight2 * (1.0 + 1.0 / counts) + (1.0 / RING_PIXELS if local_background else 0.0)
    sigma_f_unit = np.sqrt(var)  # times the pixel noise at the track
    tracks = predicted_tracks(stack, peaks, pad, velocity, times, t_ref, shape)
    # The per-frame evidence of every track that stays long enough on the detector, computed
    # for all of them at once (also for those the loop below will find to be duplicates or
    # sidelobes: checking them together costs less than checking them one by one).
    evidence = track_evidence(frames, [t for t in tracks
                                       if t.vis.sum() >= config.min_visible_frames],
                              n_s, counts, local_background)
    reach_x, reach_y = SIDELOBE_REACH_PX
    candidates: list[TrackCandidate] = []
    accepted_xy: list[tuple[float, float]] = []
    accepted_peak: list[float] = []
    for (i, j), track in zip(peaks, tracks, strict=True):
        x_ref, y_ref, x_pred, vis = track.x_ref, track.y_ref, track.x_pred, track.vis
        score = float(values[np.searchsorted(flat, i * norm.shape[1] + j)])
        base = dict(x0=float(x_pred[0]), y0=y_ref, x1=float(x_pred[-1]), y1=y_ref,
                    x_ref=x_ref, y_ref=y_ref, t_ref=t_ref, velocity=velocity,
                    n_visible=int(vis.sum()), detector="stack", score=score)
        dup = next((k for k, (a, b) in enumerate(accepted_xy)
                    if abs(a - x_ref) < DUPLICATE_X_PX
                    and abs(b - y_ref) < config.min_separation_px), None)
        if dup is not None:
            candidates.append(TrackCandidate(**base, support=0, check="duplicate",
                                             reason=f"duplicate of track {dup}"))
            continue
        # The tiny ripples around a very bright track are not worth a look.
        bright = next((k for k, (a, b) in enumerate(accepted_xy)
                       if abs(a - x_ref) <= reach_x and abs(b - y_ref) <= reach_y
                       and accepted_peak[k] > config.sidelobe_ratio * score), None)
        if bright is not None:
            candidates.append(TrackCandidate(
                **base, support=0, check="sidelobe",
                reason=f"sidelobe of track {bright} ({accepted_peak[bright] / score:.0f}x "
                       "brighter)"))
            continue
        if vis.sum() < config.min_visible_frames:
            candidates.append(TrackCandidate(
                **base, support=0, check="off_detector",
                reason=f"inside the detector in only {int(vis.sum())} frames"))
            continue
        roi, raw, denoised, flux, sigma_local = evidence[track]
        good = np.isfinite(flux)
        # The noise where the track is: stray light makes it larger than the frame's typical
        # noise (shot noise grows with the sky), the lens-hood shade smaller.
        sigma_f = sigma_f_unit * max(sigma_local, instrument.ROUNDING_SIGMA)
        f = np.sort((flux / sigma_f)[good])
        kept = f[: max(f.size - IMPULSE_FRAMES, 1)]  # an impulse hit lives in one frame
        robust = float(kept.sum() / np.sqrt(kept.size)) if kept.size else 0.0
        support = int(np.sum(flux[good] > SUPPORT_SNR * sigma_f[good]))
        saturated = False
        if saturation is not None:
            # A star bright enough to saturate is still a star: the fits leave those pixels
            # out. Saturated stray-light blobs fail the point-like test below.
            jc = pixel_index(y_ref) - roi.c0
            half = SATURATION_HALF_WIDTH_PX
            saturated = bool((raw[:, :, max(jc - half, 0) : jc + half + 1] >= saturation).any())
        reason = check = ""
        needed = config.robust_fraction * config.accept_sigma
        if score < config.accept_sigma:
            reason, check = f"stack SNR {score:.1f} < {config.accept_sigma:g}", "stack_snr"
        elif robust < needed:
            check = "not_spread"
            reason = (f"signal not spread over the frames: robust SNR {robust:.1f} < "
                      f"{needed:.1f} (stack {score:.1f} sigma, {support}/{int(good.sum())} "
                      "frames with signal)")
            if support <= IMPULSE_FRAMES:
                reason += ": single-frame impulse (cosmic ray?)"
        if not reason and saturated and robust < config.saturated_min_snr:
            check = "saturated_faint"
            # Only a bright star saturates by itself; near a faint track, clipped pixels are a
            # hot pixel or sky under stray light reaching full scale, changing in time.
            reason = (f"saturated pixels on a faint track (robust SNR {robust:.1f} < "
                      f"{config.saturated_min_snr:g}): clipped sky or hot pixel")
        if not reason:
            conc = concentration(stack, i, j)
            if conc < config.min_concentration:
                reason = f"extended, not point-like (concentration {conc:.2f})"
                check = "extended"
        if not reason:
            check, reason = check_point_source(
                config.point_checks, frames=frames, x=np.where(vis, x_pred, np.nan),
                y=track.y_pred, saturation=saturation, stack=stack, peak=(i, j), flux=flux,
                sigma_f=sigma_f, denoised=denoised, origin=roi.origin, weights=WEIGHTS,
                ring=RING)
        cand = TrackCandidate(**base, robust_snr=robust, support=support, saturated=saturated,
                              reason=reason, check=check)
        if reason:
            candidates.append(cand)
            continue
        cand, reason, com, line = check_motion(cand, denoised, roi, times, track, flux,
                                               sigma_f, config)
        candidates.append(dataclasses.replace(
            cand, accepted=not reason, reason=reason, check="motion" if reason else "",
            evidence=None if reason else TrackEvidence(roi, denoised, com, line)))
        if not reason:
            accepted_xy.append((x_ref, y_ref))
            accepted_peak.append(score)
    return candidates, stack[pad : pad + shape[0]]
