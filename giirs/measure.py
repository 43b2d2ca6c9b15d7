"""Measuring one accepted track: centres of mass, line fit and trajectory PSF fit.

:func:`measure_track` turns a detector's track into a :class:`StarMeasurement` (Eq. 12 centres
of mass, the Eq. 13-14 line fit and, when configured, the trajectory-constrained PSF fit with
its fallbacks), :func:`drift_rejection` is the last point-source check on the measured
trajectory, and :func:`star_result` makes the record of a measurement (DESIGN.md section 3).
The pipeline (``giirs.pipeline``) composes these for every accepted track.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from giirs.centroid import PHI_HALF_PX, correct_com_phase, track_com
from giirs.detection.point_source import drift_consistency
from giirs.fit import LineFit, PsfFitConfig, PsfTrackFit, fit_track_lsf, fit_track_psf
from giirs.geometry import on_detector, pixel_index
from giirs.noise import exclusion_masks, global_mask, remove_fixed_noise
from giirs.result import FramePosition, StarResult
from giirs.starsensor.centroiding import track_centroids
from giirs.tracks import TrackCandidate, roi_for_track

if TYPE_CHECKING:
    from giirs.pipeline import PipelineConfig

__all__ = ["PSF_MAX_SHIFT_PX", "StarMeasurement", "drift_rejection", "measure_track",
           "psf_seed", "star_result"]

#: The PSF fit stands only if it lands closer than this to its seed along x and y, pixels: the
#: seed is within a fraction of a pixel, so a larger move is a fit gone to another spot.
PSF_MAX_SHIFT_PX = 3.0

@dataclasses.dataclass(frozen=True)
class StarMeasurement:
    """Per-frame and fitted measurements of one accepted track.

    ``method`` is the fit whose positions ``x, y`` are reported (``"psf"`` or ``"lsf"``);
    ``fallback`` says why the configured PSF fit does not stand, when it does not ("" else).
    """

    candidate: TrackCandidate
    x_com: np.ndarray
    y_com: np.ndarray
    com_flux: np.ndarray
    lsf: LineFit | None
    psf: Any  # PsfTrackFit | None
    x: np.ndarray
    y: np.ndarray
    method: str
    visible: np.ndarray
    detected: np.ndarray
    fallback: str = ""


def measure_track(
    frames: np.ndarray,
    times: np.ndarray,
    candidate: TrackCandidate,
    *,
    n_s: int,
    noise_sigma: float,
    config: PipelineConfig,
    denoised: np.ndarray | None = None,
    unclipped: np.ndarray | None = None,
    segmented: np.ndarray | None = None,
    neighbours_y: tuple[float, ...] = (),
    fit_noise_sigma: float | None = None,
) -> StarMeasurement:
    """Centres of mass (Eq. 12), line fit (Eq. 13-14) and, if configured, the PSF fit of a track.

    When the full denoised cubes are not given, the Eq. 4 denoising is done on the track's
    region of interest only (the same per-pixel arithmetic, on fewer pixels), or taken with
    the centres of mass from the stack detector's checks (``candidate.evidence``).
    ``neighbours_y`` are the y of other tracks close by: the PSF fit keeps to the columns
    before the midpoint towards each. ``fit_noise_sigma`` is the noise the PSF fit's
    chi-square test and covariance take (default ``noise_sigma``; the pipeline passes the
    precise :func:`giirs.noise_stats.temporal_noise_sigma`).
    """
    shape = frames.shape[1:]
    x_pred, y_pred = candidate.positions(times)
    roi = roi_for_track(x_pred, y_pred, shape)
    # The detector's own region, centres and line fit stand in only where the measurement
    # would compute exactly those: no full-frame cubes given, the same Eq. 4 region.
    evidence = candidate.evidence
    if evidence is not None and (unclipped is not None or denoised is not None
                                 or segmented is not None or config.noise_mask != "eq4"
                                 or evidence.roi != roi or config.centroid != "com"):
        evidence = None
    visible = on_detector(x_pred, y_pred, shape)
    if evidence is not None:
        xc, yc, flux = evidence.com
    else:
        if unclipped is not None:
            diff = roi.cut(unclipped)
        else:
            raw = roi.cut(frames)
            masks = exclusion_masks(raw, n_s) if config.noise_mask == "eq4" else global_mask(raw)
            diff = remove_fixed_noise(raw, masks, clip=False)
        clipped = np.maximum(diff, 0.0) if denoised is None else roi.cut(denoised)
        if config.centroid == "com":
            xc, yc, flux = track_com(clipped, x_pred - roi.r0, y_pred - roi.c0)
        else:
            xc, yc, flux = track_centroids(clipped, x_pred - roi.r0, y_pred - roi.c0,
                                           method=config.centroid, noise_sigma=noise_sigma,
                                           pipeline=config, velocity=candidate.velocity)
    xc, yc = xc + roi.r0, yc + roi.c0  # new arrays: the evidence stays untouched
    xc[~visible] = np.nan
    yc[~visible] = np.nan
    if segmented is not None:
        # Paper: a frame detects the star where its segmented image has signal in Phi_i.
        seg = roi.cut(segmented)
        detected = np.zeros(len(times), bool)
        h = PHI_HALF_PX
        for k in np.flatnonzero(visible & np.isfinite(xc) & np.isfinite(yc)).tolist():
            a, b = pixel_index(float(xc[k])) - roi.r0, pixel_index(float(yc[k])) - roi.c0
            if 0 <= a < seg.shape[1] and 0 <= b < seg.shape[2]:
                detected[k] = bool(seg[k, max(a - h, 0) : a + h + 1, max(b - h, 0) : b + h + 1]
                                   .any())
        xc[~detected] = np.nan
        yc[~detected] = np.nan
    else:
        detected = visible.copy()
    lsf: LineFit | None
    if evidence is not None and evidence.line is not None and visible.all():
        lsf = evidence.line  # the detector fitted these very centres already
    else:
        try:
            lsf = fit_track_lsf(times, xc, yc)
        except ValueError:
            lsf = None
    psf = None
    method = "lsf"
    fallback = ""
    if lsf is None:
        seed = LineFit.unmeasured(candidate.trajectory(), len(times))
    else:
        seed = psf_seed(lsf, config.psf)
    if config.refine == "psf":
        y_c = candidate.y_ref
        below = [0.5 * (y_c + y) for y in neighbours_y if y < y_c]
        above = [0.5 * (y_c + y) for y in neighbours_y if y > y_c]
        limits = (max(below, default=-np.inf), min(above, default=np.inf))
        # A free width can run off on an extended structure (stray light): the width held at
        # the configured value is then the model to try before giving up on the PSF fit.
        attempts = [config.psf]
        if config.psf.psf_mode != "fixed":
            attempts.append(dataclasses.replace(config.psf, psf_mode="fixed"))
        reasons = []
        for attempt in attempts:
            try:
                psf = fit_track_psf(roi.cut(frames), times, seed, origin=roi.origin,
                                    noise_sigma=noise_sigma if fit_noise_sigma is None
                                    else fit_noise_sigma, config=attempt, frames_mask=visible,
                                    saturation=config.saturation,
                                    y_limits=None if limits == (-np.inf, np.inf) else limits)
                why = _psf_rejection(psf, seed)
            except np.linalg.LinAlgError as exc:
                why = f"PSF fit failed in its linear algebra ({exc})"
            except ValueError as exc:
                why = f"PSF fit impossible: {exc}"
            if not why:
                break
            reasons.append(why if attempt is config.psf
                           else f"with the width held at {attempt.sigma_psf:g} px: {why}")
        fallback = "; ".join(reasons)
        if why:
            psf = None
            fallback += ("; the line fit (Eq. 13-14) stands" if lsf is not None
                         else "; the detector's track stands")
        elif reasons:
            fallback += f"; the fit with the width held at {config.psf.sigma_psf:g} px stands"
            method = "psf"
        else:
            method = "psf"
    x, y = (psf if method == "psf" else lsf if lsf is not None else seed).at(times)
    return StarMeasurement(candidate, xc, yc, flux, lsf, psf, x, y, method, visible, detected,
                           fallback)


def drift_rejection(m: StarMeasurement, config: PipelineConfig, velocity: float) -> str:
    """The ``drift_consistency`` check on a measured track of the stack detector ("" when it
    passes, is disabled, or the track is the paper's line detector's)."""
    if m.candidate.detector != "stack" or "drift_consistency" not in config.detection.point_checks:
        return ""
    if m.psf is not None:
        vx = float(m.psf.vx)
        sigma = float(np.sqrt(max(float(m.psf.covariance[1, 1]), 0.0)))
    elif m.lsf is not None:
        vx, sigma = float(m.lsf.vx), float("nan")
    else:
        return ""
    return drift_consistency(vx, sigma, velocity, config.detection.max_velocity_error)


def _psf_rejection(psf: PsfTrackFit, seed: LineFit) -> str:
    """Why the PSF fit cannot stand ("" when it can): not converged, not finite, or moved
    ``PSF_MAX_SHIFT_PX`` or more from its seed."""
    if not psf.success:
        return f"PSF fit did not converge ({psf.message or 'no reason given'})"
    if not np.all(np.isfinite([psf.x0, psf.vx, psf.y0, psf.vy])):
        return "PSF fit gave non-finite parameters"
    dx, dy = psf.x0 - seed.x0, psf.y0 - seed.y0
    if abs(dx) >= PSF_MAX_SHIFT_PX or abs(dy) >= PSF_MAX_SHIFT_PX:
        return (f"PSF fit moved ({dx:+.2f}, {dy:+.2f}) px from its seed (limit "
                f"{PSF_MAX_SHIFT_PX:g} px)")
    return ""


def psf_seed(line: LineFit, config: PsfFitConfig) -> LineFit:
    """The starting trajectory of the PSF fit: the Eq. 13-14 line of the centres of mass with
    their pixel-phase error along y removed (:func:`giirs.centroid.correct_com_phase`).

    Along y the track keeps one sub-pixel phase, so the line carries the centre of mass's
    phase error (up to ~0.1 px); without it the fit needs about one Gauss-Newton step less.
    """
    sigma_y = config.sigma_psf if config.sigma_y_psf is None else config.sigma_y_psf
    return dataclasses.replace(line, y0=float(correct_com_phase(line.y0, sigma_y)))


def star_result(m: StarMeasurement, times: np.ndarray) -> StarResult:
    if m.method == "psf":
        fit, flux = m.psf.trajectory(), m.psf.flux
    else:
        fit = (m.lsf if m.lsf is not None else m.candidate).trajectory()
        flux = float(np.nanmedian(m.com_flux))
    rx, ry = m.x_com - m.x, m.y_com - m.y
    ok = np.isfinite(rx) & np.isfinite(ry)
    rms = float(np.sqrt(np.mean(rx[ok] ** 2 + ry[ok] ** 2))) if ok.any() else float("nan")
    # Python floats first: per-element numpy scalar conversions cost more than the record.
    t_l, x_l, y_l = np.asarray(times, float).tolist(), m.x.tolist(), m.y.tolist()
    xc_l, yc_l = m.x_com.tolist(), m.y_com.tolist()
    frames = tuple(
        FramePosition(i=k, t=t_l[k], x=x_l[k], y=y_l[k],
                      x_com=xc_l[k] if math.isfinite(xc_l[k]) else None,
                      y_com=yc_l[k] if math.isfinite(yc_l[k]) else None)
        for k in np.flatnonzero(m.visible & m.detected).tolist()
    )
    extra: dict[str, Any] = {
        "method": m.method,
        "detection_score": m.candidate.score,
        "robust_snr": m.candidate.robust_snr,
        "support": m.candidate.support,
        "saturated": m.candidate.saturated,
    }
    if m.fallback:
        extra["fit_fallback"] = m.fallback
    if m.lsf is not None:
        extra["fit_lsf"] = {"x0": m.lsf.x0, "vx": m.lsf.vx, "y0": m.lsf.y0, "vy": m.lsf.vy,
                            "t_ref": m.lsf.t_ref, "rms": m.lsf.rms}
    if m.psf is not None:
        extra.update(m.psf.trust_record())  # psf, position_sigma, misfit
        extra["frames_used"] = int(m.psf.frames_used.sum())
    return StarResult(fit=fit, frames=frames, residual_rms=rms, flux=flux, extra=extra)
