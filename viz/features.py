"""Anomaly features of a sequence, computed cheaply from the recorder payloads.

The ``failures`` policy records a sequence in full when its status is not ok *or* when these
features say it looks anomalous even though the pipeline was satisfied; the same features are
stored at ``summary/features`` in every recording so that :func:`viz.summary_table.summarize` can
tabulate them without decoding any image.

They are what an analyst sorts a night's failures by: the saturated area and its growth, the
background level and its trend during the sequence (:func:`frame_features`: midnight stray
light, Section V-A), the rejected candidates by reason (:func:`rejection_features`), the fit's
residuals and its own misfit verdict (:func:`fit_quality`) and the target's distance to its
predicted position (:func:`record_features`). Column meanings: ``docs/viz.md``.
"""

from __future__ import annotations

import dataclasses
import math
import re
import statistics
from collections import Counter
from collections.abc import Iterable
from typing import Any

import numpy as np

from giirs import instrument
from giirs.detection.sky_map import saturated_per_frame
from giirs.result import track_positions
from giirs.robust import row_medians

__all__ = ["AnomalyThresholds", "FeatureAccumulator", "anomalies", "fit_quality",
           "frame_features", "reason_category", "record_features", "rejection_features",
           "rejection_name", "robust_range"]

#: Row and column step of the per-frame background median (every 8th: ~1,300 pixels a frame,
#: whose median has a standard error of 1.25 sigma / 36, a fifth of a count at sigma_n = 6,
#: at a 64th of the cost of every pixel).
BACKGROUND_STEP = 8
#: Where a rejection reason's words end: its first number or parenthesis.
_NUMBER_OR_PAREN = re.compile(r"[-+]?\d|\(")
#: Record key of the pipeline's rejected candidates counted by check ({name: count}).
RECORD_REJECTION_KEY = "rejected_candidates"
#: Features that the record's own rejection counts replace (they name the checks).
_REJECTION_KEYS = ("n_rejected", "rejected_reasons", "top_rejection")


@dataclasses.dataclass(frozen=True)
class AnomalyThresholds:
    """When a sequence that came out ok is still worth a full recording.

    Attributes
    ----------
    saturated_fraction : float
        Fraction of raw pixels at the ADC full scale above which the sequence is anomalous
        (0: any saturated pixel, e.g. stray light clipping near the Sun).
    background : float
        Median raw level, counts, above which the background is "far above nominal" (the
        simulator's nominal offset is about 200 counts plus a 40-count gradient).
    residual_rms : float
        Trajectory-fit residual RMS, pixels, above which a fit is suspicious.
    rejected_near_target : int
        Number of *strong* rejected candidate lines (signal in at least half of the frames,
        ``support >= C / 2``) within ``near_target_px`` of the predicted target above which
        detection looks confused. Weak rejected peaks (noise around every bright star) do
        not count.
    near_target_px : float
        Radius around the predicted target position, pixels.
    """

    saturated_fraction: float = 0.0
    background: float = 1000.0
    residual_rms: float = 0.3
    rejected_near_target: int = 1
    near_target_px: float = 15.0


DEFAULT_THRESHOLDS = AnomalyThresholds()


def robust_range(cube: np.ndarray, lo_pct: float, hi_pct: float) -> tuple[float, float]:
    """A display range from percentiles of a subsample, always covering 0 and non-empty.

    A subsample (every 3rd frame, every 8th row and column: ~11k pixels of a 24-frame cube)
    is enough: the range only steers the viewer's colormap, it is not a measurement.

    Parameters
    ----------
    cube : ndarray
        2-D or 3-D array.
    lo_pct, hi_pct : float
        Percentiles of the low and high ends.

    Returns
    -------
    (float, float)
        ``(lo, hi)`` with ``lo <= min(0, p_lo)`` so negative values are never folded onto
        positive ones (the DepthImage colormap needs the range to cover them).
    """
    cube = np.asarray(cube)
    sample = (cube[::3, ::8, ::8] if cube.ndim == 3 else cube).astype(np.float32)
    finite = sample[np.isfinite(sample)]
    if finite.size == 0:
        return (0.0, 1.0)
    lo, hi = (float(v) for v in np.percentile(finite, [lo_pct, hi_pct]))
    lo = min(lo, 0.0) if lo < 0 or hi <= 0 else lo
    if not hi > lo:
        hi = lo + 1.0
    return (lo, hi)


class FeatureAccumulator:
    """Collects anomaly features as the sequence and the stages arrive.

    Every recorder policy sees the same calls for these features: the sequence (``begin``),
    the ``detect`` and ``recognise`` stages (sent to every recorder: they are small) and the
    result record (``end``), so a summary-only recording carries the same features as a full
    one. ``full`` recordings add what only the full-frame stages give (``n_segmented``) and
    the per-frame fit residuals.

    Parameters
    ----------
    target_xy : tuple of float or None
        Predicted target position (x, y) at t = 0, pixels (TARG_X/TARG_Y), for "rejected
        near target" and the target's distance to it.
    """

    def __init__(self, target_xy: tuple[float, float] | None = None) -> None:
        self.target_xy = None if target_xy is None else (float(target_xy[0]),
                                                         float(target_xy[1]))
        self.values: dict[str, Any] = {}
        self._fit_rms: dict[int, float] = {}

    def update(self, name: str, payload: dict[str, Any]) -> None:
        """Update the features from one stage payload (unknown stages are ignored)."""
        handler = getattr(self, f"_on_{name}", None)
        if handler is not None:
            handler(payload)

    def from_sequence(self, sequence: Any) -> None:
        """Frame features straight from the sequence's cube (:func:`frame_features`)."""
        frames = getattr(sequence, "frames", None)
        if frames is not None:
            times = getattr(sequence, "times", None)
            self.values.update(frame_features(frames, times))

    def _on_segment(self, p: dict[str, Any]) -> None:
        seg = p.get("segmented")
        if seg is not None:
            self.values["n_segmented"] = int(np.count_nonzero(seg))

    def _on_detect(self, p: dict[str, Any]) -> None:
        cands = list(p.get("candidates") or [])
        rejected = [c for c in cands if not c.accepted]
        self.values["n_candidates"] = len(cands)
        self.values["n_accepted"] = len(cands) - len(rejected)
        self.values.update(_rejection_counts(Counter(rejection_name(c) for c in rejected)))
        if self.target_xy is not None:
            tx, ty = self.target_xy
            min_support = 0.5 * self.values.get("n_frames", 24)
            near = [c for c in rejected if int(getattr(c, "support", 0)) >= min_support
                    and _distance_to_segment(tx, ty, c.x0, c.y0, c.x1, c.y1)
                    <= DEFAULT_THRESHOLDS.near_target_px]
            self.values["n_rejected_near_target"] = len(near)

    def _on_fit(self, p: dict[str, Any]) -> None:
        rx, ry = p.get("residual_x"), p.get("residual_y")
        if rx is None or ry is None:
            return
        r2 = np.asarray(rx, float) ** 2 + np.asarray(ry, float) ** 2
        inl = p.get("inliers")
        if inl is not None and np.any(inl):
            r2 = r2[np.asarray(inl, bool)]
        rms = float(np.sqrt(np.nanmean(r2))) if np.isfinite(r2).any() else math.nan
        self._fit_rms[int(p.get("star", 0))] = rms  # a later fit (psf) supersedes lsf

    def result(self, record: dict[str, Any] | None = None) -> dict[str, Any]:
        """The features (a fresh dict), completed from the result record when given.

        ``residual_rms`` is the worst star's RMS (the fit stages' when they were sent, else
        the record's); :func:`record_features` adds the target's fit quality and distance.
        """
        out = dict(self.values)
        finite = [v for v in self._fit_rms.values() if math.isfinite(v)]
        out["residual_rms"] = max(finite) if finite else math.nan
        if record is not None:
            for key, value in record_features(record, self.target_xy).items():
                current = out.get(key)
                if current is None or (isinstance(current, float) and math.isnan(current)) \
                        or key in _REJECTION_KEYS:
                    out[key] = value
        return out


def _slope(t: np.ndarray, v: np.ndarray) -> float:
    """Least-squares slope of ``v`` against ``t`` (NaN with fewer than two distinct times).

    In plain Python: for the ~24 values of a sequence, numpy's per-call overhead is most of
    the cost.
    """
    pairs = [(a, b) for a, b in zip(np.asarray(t, float).tolist(), np.asarray(v, float).tolist(),
                                    strict=True) if math.isfinite(a) and math.isfinite(b)]
    if len(pairs) < 2 or len({a for a, _ in pairs}) < 2:
        return math.nan
    t_mean = math.fsum(a for a, _ in pairs) / len(pairs)
    v_mean = math.fsum(b for _, b in pairs) / len(pairs)
    return (math.fsum((a - t_mean) * (b - v_mean) for a, b in pairs)
            / math.fsum((a - t_mean) ** 2 for a, _ in pairs))


def frame_features(frames: np.ndarray, times: np.ndarray | None = None) -> dict[str, Any]:
    """Saturated area and background of a cube, and how both change during the sequence.

    Stray light near local midnight shows as a background that rises during the 8 s of a
    sequence and a saturated region that grows with it (Section V-A); these are the columns
    an analyst sorts a night's failures by.

    Parameters
    ----------
    frames : ndarray, shape (C, 256, 330)
        The raw cube, counts (integer or float).
    times : ndarray, shape (C,), optional
        Frame times, seconds (None: the trends are NaN).

    Returns
    -------
    dict
        ``n_frames``; ``saturated_fraction`` (of all pixel samples at the ADC full scale),
        ``saturated_area_px`` (mean saturated pixels per frame), ``saturated_area_max_px``
        (the largest frame's), ``saturated_growth_px_s`` (least-squares slope of the per-frame
        area, pixels per second); ``background`` (median level, counts) and
        ``background_trend`` (slope of the per-frame median, counts per second).
    """
    frames = np.asarray(frames)
    c = int(frames.shape[0])
    t = np.full(c, math.nan) if times is None else np.asarray(times, float)
    # every saturated sample counts (giirs.detection.sky_map.saturated_per_frame)
    area = saturated_per_frame(frames, instrument.SATURATION_COUNTS)
    sample = frames[:, ::BACKGROUND_STEP, ::BACKGROUND_STEP]
    level = row_medians(sample.reshape(c, -1).astype(np.float64)) if c else np.zeros(0)
    return {
        "n_frames": c,
        "saturated_fraction": float(area.sum() / frames.size) if frames.size else math.nan,
        "saturated_area_px": float(area.mean()) if c else math.nan,
        "saturated_area_max_px": int(area.max()) if c else 0,
        "saturated_growth_px_s": _slope(t, area),
        "background": statistics.median(level.tolist()) if c else math.nan,
        "background_trend": _slope(t, level),
    }


def reason_category(reason: str) -> str:
    """The kind of a rejection, without its numbers: ``"stack SNR 3.1 < 5"`` -> ``"stack SNR"``.

    The detectors' reasons are sentences with the measured values in them; the words before
    the first number or parenthesis name the check that failed.

    Parameters
    ----------
    reason : str

    Returns
    -------
    str
        ``"unspecified"`` for an empty reason.
    """
    head = _NUMBER_OR_PAREN.split(str(reason), maxsplit=1)[0].strip(" :,;<>=")
    return head or "unspecified"


def rejection_name(candidate: Any) -> str:
    """The name of the check that rejected a candidate: its ``check`` when the detector names
    it, else :func:`reason_category` of its reason sentence."""
    check = getattr(candidate, "check", None)
    return str(check) if check else reason_category(str(getattr(candidate, "reason", "")))


def rejection_features(reasons: Iterable[str]) -> dict[str, Any]:
    """How many candidates were rejected and why, from their reasons.

    Returns
    -------
    dict
        ``n_rejected`` (int), ``rejected_reasons`` (dict: :func:`reason_category` -> count,
        stored as JSON) and ``top_rejection`` (the most frequent category, ``"none"``).
    """
    return _rejection_counts(Counter(reason_category(r) for r in reasons))


def _rejection_counts(counts: Counter[str]) -> dict[str, Any]:
    """:func:`rejection_features` of ready counts."""
    return {"n_rejected": int(sum(counts.values())), "rejected_reasons": dict(counts),
            "top_rejection": counts.most_common(1)[0][0] if counts else "none"}


def _position_at_t0(star: dict[str, Any]) -> tuple[float, float] | None:
    """A record star's fitted position at t = 0 (the time of TARG_X/TARG_Y), pixels."""
    fit = star.get("fit") or {}
    try:
        x, y = track_positions(float(fit["x0"]), float(fit["vx"]), float(fit["y0"]),
                               float(fit["vy"]), float(fit["t_ref"]), 0.0)
    except (KeyError, TypeError, ValueError):
        return None
    return float(x), float(y)


def _number(value: Any) -> float:
    """A finite float from a record value, else NaN (None, strings, NaN)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return math.nan
    return float(value) if math.isfinite(value) else math.nan


def fit_quality(star: dict[str, Any]) -> dict[str, Any]:
    """The fit's verdict on itself, from a record star (issue 11's keys), when it has them.

    Parameters
    ----------
    star : dict
        ``record["stars"][k]``.

    Returns
    -------
    dict
        ``misfit`` (bool: the PSF fit's chi-square test flagged the model as wrong),
        ``misfit_p`` (its p-value), ``misfit_chi2_dof`` (reduced chi-square), ``psf_sigma`` and
        ``psf_sigma_err`` (fitted Gaussian width and its error, px): those present only.
    """
    out: dict[str, Any] = {}
    misfit = star.get("misfit")
    if isinstance(misfit, dict):
        if isinstance(misfit.get("flagged"), bool):
            out["misfit"] = misfit["flagged"]
        out["misfit_p"] = _number(misfit.get("p_value"))
        chi2, dof = _number(misfit.get("chi2")), _number(misfit.get("dof"))
        out["misfit_chi2_dof"] = chi2 / dof if dof > 0 else math.nan
    elif isinstance(misfit, bool):
        out["misfit"] = misfit
    psf = star.get("psf")
    if isinstance(psf, dict):
        out["psf_sigma"] = _number(psf.get("sigma"))
        out["psf_sigma_err"] = _number(psf.get("sigma_err"))
    return out


def record_features(record: dict[str, Any],
                    target_xy: tuple[float, float] | None = None) -> dict[str, Any]:
    """Features that the result record holds (any policy: the recorder always gets it).

    Parameters
    ----------
    record : dict
        ``SequenceResult.to_dict()``.
    target_xy : tuple of float, optional
        Predicted t = 0 position of the target (TARG_X/TARG_Y), pixels.

    Returns
    -------
    dict
        ``saturated_fraction``, ``noise_sigma``, ``n_candidates`` (the pipeline's own);
        ``residual_rms`` (worst star's fit residual RMS, px), ``target_residual_rms``;
        ``target_distance_px``: the reported target's (else the nearest star's) fitted t = 0
        position to the predicted one, or the navigation offset when the target was
        recognised in the catalogue without TARG_X/TARG_Y (NaN: no star or no prediction);
        the target star's :func:`fit_quality`; the rejections by reason
        (:func:`rejection_features`) when the record counts them (``rejected_candidates``).
    """
    out: dict[str, Any] = {}
    for key in ("saturated_fraction", "noise_sigma", "n_candidates"):
        if isinstance(record.get(key), (int, float)):
            out[key] = record[key]
    stars = [s for s in record.get("stars") or [] if isinstance(s, dict)]
    rms = [_number(s.get("residual_rms")) for s in stars]
    rms = [v for v in rms if math.isfinite(v)]
    out["residual_rms"] = max(rms) if rms else math.nan
    target = record.get("target")
    tstar = stars[target] if isinstance(target, int) and 0 <= target < len(stars) else None
    out["target_residual_rms"] = _number((tstar or {}).get("residual_rms"))
    distance = math.nan
    if target_xy is not None:
        chosen = [tstar] if tstar is not None else stars
        d = [math.hypot(p[0] - target_xy[0], p[1] - target_xy[1])
             for p in map(_position_at_t0, chosen) if p is not None]
        distance = min(d) if d else math.nan
    nav = record.get("navigation")
    if not math.isfinite(distance) and isinstance(nav, dict):
        distance = math.hypot(_number(nav.get("dx_px")), _number(nav.get("dy_px")))
    out["target_distance_px"] = distance
    out.update(fit_quality(tstar or {}))
    by_reason = record.get(RECORD_REJECTION_KEY)
    if isinstance(by_reason, dict):  # the pipeline's own names for its checks
        counts = Counter({str(k): int(v) for k, v in by_reason.items()
                          if isinstance(v, (int, float)) and v > 0})
        out.update(_rejection_counts(counts))
    return out


def _distance_to_segment(px: float, py: float, x0: float, y0: float, x1: float,
                         y1: float) -> float:
    """Euclidean distance from point (px, py) to the segment (x0, y0)-(x1, y1)."""
    d = np.array([x1 - x0, y1 - y0], float)
    n2 = float(d @ d)
    s = 0.0 if n2 == 0 else min(1.0, max(0.0, float(np.dot([px - x0, py - y0], d)) / n2))
    return float(math.hypot(px - (x0 + s * d[0]), py - (y0 + s * d[1])))


def anomalies(features: dict[str, Any],
              thresholds: AnomalyThresholds = DEFAULT_THRESHOLDS) -> list[str]:
    """Why a sequence looks anomalous, from its features (empty list: it looks normal).

    Parameters
    ----------
    features : dict
        :meth:`FeatureAccumulator.result`.
    thresholds : AnomalyThresholds

    Returns
    -------
    list of str
        One short phrase per exceeded threshold.
    """
    out = []
    checks = [("saturated_fraction", thresholds.saturated_fraction, "saturated pixels"),
              ("background", thresholds.background, "background far above nominal"),
              ("residual_rms", thresholds.residual_rms, "large fit residual"),
              ("n_rejected_near_target", thresholds.rejected_near_target,
               "several candidates rejected near the target")]
    for key, limit, words in checks:
        value = features.get(key)
        if value is not None and isinstance(value, (int, float)) and math.isfinite(value) \
                and value > limit:
            out.append(f"{words} ({key} = {value:.4g} > {limit:g})")
    return out
