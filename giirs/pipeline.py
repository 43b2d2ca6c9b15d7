"""The star-sensing pipeline: raw sequence in, result record out (DESIGN.md sections 3 and 5).

read -> fixed-noise removal (Eq. 1/4, 5) -> segmentation (Eq. 6-7) -> fusion (Eq. 8) ->
trajectory detection (Eq. 9) -> per-frame centres of mass (Eq. 12) -> trajectory fit
(Eq. 13-14, or the trajectory-constrained PSF fit) -> target selection / recognition -> result.

Two ready configurations:

``PipelineConfig()`` (default, ours)
    Co-moving matched-filter detection, exact Eq. 4 denoising inside each track's region,
    Eq. 12 centres of mass and the Eq. 13-14 line fit as the seed of a trajectory-constrained
    PSF fit, whose positions are reported.
``PipelineConfig.paper()``
    The paper's method as written: Eq. 4 masks of the whole frames, Eq. 6-7 segmentation,
    Eq. 8 fusion, line search, Eq. 12 and Eq. 13-14.

The full-frame intermediates (masks, denoised and segmented frames, fused image) are computed
only when the paper's detector needs them or when a recorder asks for them, so the default
pipeline without recording touches the cube about three times.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from giirs import instrument
from giirs.detection import DetectionConfig, detect_lines, detect_stack, rejection_counts
from giirs.detection.sky_map import saturated_per_frame, target_obscured
from giirs.fit import (
    FIT_ROW_MARGIN_PX,
    PsfFitConfig,
)
from giirs.fusion import fuse
from giirs.measure import StarMeasurement, drift_rejection, measure_track, psf_seed, star_result
from giirs.noise import exclusion_masks, global_mask, remove_fixed_noise
from giirs.noise_stats import estimate_pixel_noise, sky_level_varies, temporal_noise_sigma
from giirs.recorder import NullRecorder, Recorder
from giirs.result import SequenceResult, StarResult
from giirs.segment import PAPER_ALPHA, segment, segmentation_thresholds
from giirs.sequence import Sequence
from giirs.starsensor.centroiding import CENTROID_METHODS

__all__ = ["PipelineConfig", "process", "StarMeasurement", "measure_track", "psf_seed"]

DETECTORS = ("stack", "line")
REFINEMENTS = ("psf", "lsf")
NOISE_MASKS = ("eq4", "eq1")
#: At or above this fraction of saturated pixel samples a cube is rejected: the pixel noise
#: (a median of frame differences, estimate_pixel_noise) then sees only the clipped level, so
#: no detection threshold built on it means anything (midnight stray light saturates ~2 %).
SATURATED_SKY_FRACTION = 0.5


@dataclasses.dataclass(frozen=True)
class PipelineConfig:
    """Configuration of :func:`process` (frozen; ``to_dict`` gives its JSON form).

    Attributes
    ----------
    detector : {"stack", "line"}
        ``"stack"``: co-moving matched filter (ours); ``"line"``: the paper's line search in the
        fused image.
    refine : {"psf", "lsf"}
        Positions reported: the trajectory-constrained PSF fit (ours) or the paper's
        least-squares line fit of the centres of mass (Eq. 13-14).
    noise_mask : {"eq4", "eq1"}
        Per-frame masks excluding the N^s neighbours (Eq. 4) or the single mean frame (Eq. 1).
    alpha : float
        Segmentation parameter of Eq. 7.
    spot_size_px : float
        d of Eq. 3.
    saturation : float or None
        Detector saturation, counts (12-bit: 4095); None disables the check.
    max_target_distance_px : float
        Without TARGHIP, the detected star nearest TARG_X/TARG_Y is the target only if it lies
        within this distance of the prediction.
    centroid : str
        Per-frame centres fed to the line fit and reported as ``frames[*].x_com, y_com``:
        ``"com"`` is Eq. 12; the chapter's other methods (``giirs.starsensor.centroiding``)
        replace it.
    detection, psf : DetectionConfig, PsfFitConfig
    recognition : giirs.recognition.RecognitionConfig or None
        Star recognition for sequences with TARGHIP (None: its defaults; the paper's
        configuration uses its ``method="paper"``). Imported only when needed, since the
        catalogue brings astropy.
    """

    detector: str = "stack"
    refine: str = "psf"
    noise_mask: str = "eq4"
    alpha: float = PAPER_ALPHA
    spot_size_px: float = instrument.SPOT_SIZE_PX
    saturation: float | None = float(instrument.SATURATION_COUNTS)
    max_target_distance_px: float = 25.0
    centroid: str = "com"
    detection: DetectionConfig = DetectionConfig()
    psf: PsfFitConfig = PsfFitConfig()
    recognition: Any = None

    def __post_init__(self) -> None:
        for name, allowed in (("detector", DETECTORS), ("refine", REFINEMENTS),
                              ("noise_mask", NOISE_MASKS), ("centroid", CENTROID_METHODS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")

    @classmethod
    def paper(cls, **changes: Any) -> PipelineConfig:
        """The paper's method: line search on the fused image, COM and LSF positions, and the
        paper's triangle / distance star recognition."""
        from giirs.recognition import RecognitionConfig

        return cls(**{"detector": "line", "refine": "lsf",
                      "recognition": RecognitionConfig(method="paper"), **changes})

    def recognition_config(self) -> Any:
        """The recognition configuration in force (importing giirs.recognition)."""
        from giirs.recognition import RecognitionConfig

        return self.recognition if self.recognition is not None else RecognitionConfig()

    def to_dict(self) -> dict[str, Any]:
        """Plain values only (nested configurations as dicts), for JSON and other processes."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> PipelineConfig:
        """The configuration :meth:`to_dict` (or its JSON form) describes.

        Parameters
        ----------
        d : mapping
            Field -> value; ``detection``, ``psf`` and ``recognition`` are mappings of their
            own configurations' fields (``recognition`` may be None). Missing fields take
            their defaults.

        Raises
        ------
        ValueError
            For keys that are no field, naming them (and the nested configuration).
        """
        fields = _known_fields(cls, d, "PipelineConfig")
        nested: dict[str, type] = {"detection": DetectionConfig, "psf": PsfFitConfig}
        if fields.get("recognition") is not None:  # the catalogue is imported only then
            from giirs.recognition import RecognitionConfig

            nested["recognition"] = RecognitionConfig
        for name, klass in nested.items():
            if name in fields and not isinstance(fields[name], klass):
                fields[name] = klass(**_known_fields(klass, fields[name], name))
        return cls(**fields)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)


def _known_fields(klass: type, d: Mapping[str, Any], what: str) -> dict[str, Any]:
    names = {f.name for f in dataclasses.fields(klass)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"unknown {what} key(s): {', '.join(map(repr, unknown))}")
    return dict(d)


def _recognise(
    sequence: Sequence, stars: list[StarResult], config: PipelineConfig, recorder: Recorder,
    extra: dict[str, Any],
) -> tuple[str, str, int | None]:
    """Identify the stars against the catalogue (TARGHIP given); fills ids and the navigation
    offset in place."""
    from giirs.navigation import navigation_offset
    from giirs.recognition import recognise

    rconf = config.recognition_config()
    t_ref = stars[0].fit.t_ref
    x = np.array([s.fit.at(t_ref)[0] for s in stars])
    y = np.array([s.fit.at(t_ref)[1] for s in stars])
    flux = np.array([s.flux for s in stars])
    rec = recognise(x, y, flux, los_ra=sequence.los_ra, los_dec=sequence.los_dec,
                    date_obs=sequence.date_obs, t_ref=t_ref, target_hip=sequence.target_hip,
                    sat_lon=sequence.sat_lon if sequence.sat_lon is not None
                    else instrument.FY4A_LONGITUDE_DEG, config=rconf)
    for ident in rec.identifications:
        stars[ident.star] = dataclasses.replace(
            stars[ident.star], catalog_id=ident.catalog_id, magnitude=ident.magnitude,
            extra={**stars[ident.star].extra, "identification_confidence": ident.confidence})
    extra["recognition"] = {
        "method": rconf.method,
        "status": rec.status,
        "reason": rec.reason,
        "confidence": rec.confidence,
        # (the fields are scalars: no need for asdict's recursive copy)
        "identifications": [dict(vars(i)) for i in rec.identifications],
    }
    recorder.stage("recognise", identifications=extra["recognition"]["identifications"],
                   reason=rec.reason, confidence=rec.confidence, status=rec.status)
    recorder.log(f"recognition ({rconf.method}): {rec.status}, confidence {rec.confidence:.4f}"
                 + (f", {rec.reason}" if rec.reason else ""),
                 level="INFO" if rec.ok else "WARN")
    if not rec.ok:
        return "not_recognised", rec.reason or "stars not recognised", None
    if rec.target is None:
        return ("not_recognised",
                f"the predicted star HIP {sequence.target_hip} is not among the identified stars",
                None)
    ident = next(i for i in rec.identifications if i.star == rec.target)
    extra["navigation"] = navigation_offset(x[rec.target], y[rec.target], ident.predicted_x,
                                            ident.predicted_y)
    extra["navigation"]["t_ref"] = t_ref
    nav = extra["navigation"]
    recorder.log(f"target HIP {sequence.target_hip} is star {rec.target}: offset "
                 f"({nav['dx_px']:+.3f}, {nav['dy_px']:+.3f}) px = ({nav['dx_urad']:+.1f}, "
                 f"{nav['dy_urad']:+.1f}) microrad")
    return "ok", "", rec.target


def _select_target(
    sequence: Sequence, stars: list[StarResult], config: PipelineConfig, recorder: Recorder,
    extra: dict[str, Any],
) -> tuple[str, str, int | None]:
    if not stars:
        return "no_star", "no star track detected", None
    if sequence.target_hip is not None:
        return _recognise(sequence, stars, config, recorder, extra)
    if sequence.target_xy is None:
        if len(stars) == 1:
            return "ok", "", 0
        k = int(np.argmax([s.flux for s in stars]))
        recorder.log(f"no TARG_X/TARG_Y: taking the brightest of {len(stars)} stars (star {k})")
        return "ok", "", k
    tx, ty = sequence.target_xy
    d = [float(np.hypot(*(np.array(s.fit.at(0.0)) - (tx, ty)))) for s in stars]
    k = int(np.argmin(d))
    if d[k] > config.max_target_distance_px:
        return ("rejected",
                f"no detected star within {config.max_target_distance_px:g} px of the predicted "
                f"target ({tx:.1f}, {ty:.1f}); nearest is {d[k]:.1f} px away", None)
    recorder.log(f"target: star {k}, {d[k]:.2f} px from the predicted position at t = 0")
    return "ok", "", k


def process(
    sequence: Sequence,
    config: PipelineConfig | None = None,
    recorder: Recorder | None = None,
    *,
    psf_calibration: Any = None,
) -> SequenceResult:
    """Run the pipeline on one sequence.

    Parameters
    ----------
    sequence : Sequence
    config : PipelineConfig, optional
        Default: ``PipelineConfig()`` (ours).
    recorder : Recorder, optional
        Receives every intermediate (see ``giirs.recorder``); default records nothing.
    psf_calibration : giirs.psf_calibration.PsfCalibration, optional
        A PSF calibrated from many sequences: the trajectory fit holds its widths
        (``psf_calibration.apply(config)``).

    Returns
    -------
    SequenceResult
        Never raises for a bad sequence: errors become ``status="error"`` with the reason.
    """
    config = config or PipelineConfig()
    if psf_calibration is not None:
        config = psf_calibration.apply(config)
    recorder = recorder or NullRecorder()
    recorder.begin(sequence, config)
    started = time.perf_counter()
    try:
        result = _run(sequence, config, recorder)
    except Exception as exc:  # the record must say what went wrong, not vanish
        recorder.log(f"error: {type(exc).__name__}: {exc}", level="ERROR")
        result = SequenceResult(sequence.seq_id, "error", f"{type(exc).__name__}: {exc}")
    result.extra["elapsed_s"] = time.perf_counter() - started
    recorder.end(result)
    return result


def _run(sequence: Sequence, config: PipelineConfig, recorder: Recorder) -> SequenceResult:
    frames, times = sequence.frames, sequence.times
    rec = recorder.enabled
    velocity = float(instrument.drift_velocity(sequence.los_dec))
    n_s = instrument.frame_threshold(sequence.los_dec, config.spot_size_px, sequence.frame_rate)
    length = instrument.trajectory_length(sequence.los_dec, sequence.n_frames,
                                          sequence.frame_rate)
    # Rounding alone leaves 1/sqrt(12) count of noise: the floor keeps noiseless data usable.
    sigma = max(estimate_pixel_noise(frames), instrument.ROUNDING_SIGMA)
    if rec:
        recorder.stage("raw", frames=frames, times=times)
        recorder.log(f"V_x = {velocity:.4f} px/s (Eq. 2), N^s = {n_s} (Eq. 3), l = {length:.2f} px "
                     f"(Eq. 9), pixel noise {sigma:.2f} counts")
    saturated = 0.0
    # one pass for the cube's maximum, shared with the stack detector
    peak = float(frames.max()) if frames.dtype.kind in "iu" else None
    if config.saturation is not None and peak is not None and peak >= config.saturation:
        saturated = float(saturated_per_frame(frames, config.saturation, peak).sum()
                          / frames.size)
        recorder.log(f"{100 * saturated:.3f} % of pixel samples saturated", level="WARN")
        if saturated >= SATURATED_SKY_FRACTION:
            what = ("every pixel sample" if saturated == 1 else
                    f"{100 * saturated:.1f} % of the pixel samples")
            reason = (f"{what} saturated (>= {config.saturation:g} counts): too little sky to "
                      "measure the noise and find a star")
            recorder.log(f"status rejected: {reason}", level="WARN")
            return SequenceResult(sequence.seq_id, "rejected", reason, extra={
                "detector": config.detector, "n_candidates": 0, "noise_sigma": sigma,
                "saturated_fraction": saturated, "expected_velocity": velocity})

    denoised = unclipped = segmented = None
    changing_sky: bool | None = None  # sky_level_varies, once the stack detector has asked
    if rec or config.detector == "line":
        if config.noise_mask == "eq4":
            masks = exclusion_masks(frames, n_s)
        else:
            masks = np.broadcast_to(global_mask(frames), frames.shape)
        unclipped = remove_fixed_noise(frames, masks, clip=False)
        denoised = np.maximum(unclipped, 0.0)
        thresholds = segmentation_thresholds(denoised, config.alpha)
        segmented = segment(denoised, thresholds)
        fused = fuse(segmented)
        if rec:
            recorder.stage("noise", mask=np.asarray(masks, np.float32), denoised=denoised,
                           n_s=n_s, method=config.noise_mask)
            recorder.stage("segment", thresholds=thresholds, segmented=segmented)
            recorder.stage("fusion", fused=fused)
            recorder.log(f"segmentation thresholds (Eq. 7, alpha = {config.alpha:g}): "
                         f"{np.min(thresholds):.1f} .. {np.max(thresholds):.1f} counts")

    if config.detector == "stack":
        # (asked once: the target check below wants it too when the target is missing)
        changing_sky = sky_level_varies(frames, sigma)
        candidates, stack = detect_stack(frames, times, velocity=velocity, n_s=n_s,
                                         noise_sigma=sigma, saturation=config.saturation,
                                         local_background=changing_sky, peak=peak,
                                         config=config.detection)
        if rec:
            recorder.stage("stack", stack=stack)
    else:
        candidates = detect_lines(fused, segmented, times, velocity=velocity, length=length,
                                  config=config.detection)
    accepted = [c for c in candidates if c.accepted]
    # Every recorder gets the candidates (a short list, already built): a summary recording
    # counts the rejections by reason from them.
    recorder.stage("detect", candidates=candidates, expected_length=length,
                   expected_velocity=velocity)
    if rec:
        for k, c in enumerate(candidates):
            what = "accepted" if c.accepted else f"rejected: {c.reason}"
            recorder.log(f"candidate {k} at ({c.x_ref:.1f}, {c.y_ref:.1f}) score {c.score:.1f}: "
                         f"{what}", level="INFO" if c.accepted else "DEBUG")

    stars: list[StarResult] = []
    if config.psf.exposure is None:  # the exposure fills the frame period of this sequence
        config = dataclasses.replace(
            config, psf=dataclasses.replace(config.psf, exposure=1.0 / sequence.frame_rate))
    reach = config.psf.half_width + FIT_ROW_MARGIN_PX  # how far the fit reaches past a track
    # the PSF fit's chi-square test needs sigma to a fraction of a per cent (its docstring)
    fit_sigma = (max(temporal_noise_sigma(frames), instrument.ROUNDING_SIGMA)
                 if accepted and config.refine == "psf" else None)
    dropped: dict[str, int] = {}  # accepted tracks dropped after their measurement
    for cand in accepted:
        # tracks whose fitted columns would overlap (same rows, within a region width in y)
        neighbours = tuple(o.y_ref for o in accepted if o is not cand
                           and abs(o.y_ref - cand.y_ref) < 2 * reach
                           and min(o.x0, o.x1) - reach < max(cand.x0, cand.x1)
                           and max(o.x0, o.x1) + reach > min(cand.x0, cand.x1))
        m = measure_track(frames, times, cand, n_s=n_s, noise_sigma=sigma, config=config,
                          fit_noise_sigma=fit_sigma,
                          denoised=denoised, unclipped=unclipped,
                          segmented=segmented if config.detector == "line" else None,
                          neighbours_y=neighbours)
        if m.lsf is None and m.psf is None:
            recorder.log(f"candidate at ({cand.x_ref:.1f}, {cand.y_ref:.1f}) dropped: fewer than "
                         "3 frames with a centre of mass", level="WARN")
            continue
        why = drift_rejection(m, config, velocity)
        if why:
            recorder.log(f"candidate at ({cand.x_ref:.1f}, {cand.y_ref:.1f}) dropped: {why}",
                         level="WARN")
            dropped["drift_consistency"] = dropped.get("drift_consistency", 0) + 1
            continue
        k = len(stars)
        star = star_result(m, times)
        stars.append(star)
        if m.fallback:
            recorder.log(f"star {k}: {m.fallback}", level="WARN")
        if rec:
            recorder.stage("centroid", star=k, t=times, x_com=m.x_com, y_com=m.y_com,
                           flux=m.com_flux)
            for fit_name, fit in (("lsf", m.lsf), ("psf", m.psf)):
                if fit is None:
                    continue
                xf, yf = fit.at(times)
                recorder.stage("fit", star=k, method=fit_name, x0=fit.x0, vx=fit.vx, y0=fit.y0,
                               vy=fit.vy, t_ref=fit.t_ref, x_fit=xf, y_fit=yf,
                               residual_x=m.x_com - xf, residual_y=m.y_com - yf,
                               inliers=getattr(fit, "inliers", getattr(fit, "frames_used", None)))
            recorder.log(f"star {k}: {m.method} fit x0 = {star.fit.x0:.3f}, y0 = {star.fit.y0:.3f}"
                         f" at t_ref = {star.fit.t_ref:.2f} s, residual RMS {star.residual_rms:.3f}"
                         " px")

    extra: dict[str, Any] = {
        "detector": config.detector,
        "n_candidates": len(candidates),
        "rejected_candidates": rejection_counts(candidates, dropped),
        "noise_sigma": sigma,
        "saturated_fraction": saturated,
        "expected_velocity": velocity,
    }
    status, reason, target = _select_target(sequence, stars, config, recorder, extra)
    if status != "ok" and sequence.target_xy is not None and (
            changing_sky if changing_sky is not None else sky_level_varies(frames, sigma)):
        # No target under a changing sky: say so when stray light covers where it should be.
        x_t = sequence.target_xy[0] + velocity * (times - times[0])
        why = target_obscured(frames, x_t, np.full_like(x_t, sequence.target_xy[1]), sigma,
                              config.saturation)
        if why:
            status, reason, target = "rejected", f"{why}; {reason}", None
    recorder.log(f"status {status}" + (f": {reason}" if reason else ""),
                 level="INFO" if status == "ok" else "WARN")
    return SequenceResult(sequence.seq_id, status, reason, target, tuple(stars), extra)
