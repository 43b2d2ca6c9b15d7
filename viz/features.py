"""Anomaly features of a sequence, computed cheaply from the recorder payloads.

The ``failures`` policy records a sequence in full when its status is not ok *or* when these
features say it looks anomalous even though the pipeline was satisfied; the same features are
stored at ``summary/features`` in every recording so that :func:`viz.summary_table.summarize` can
tabulate them without decoding any image.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from giirs import instrument

__all__ = ["AnomalyThresholds", "FeatureAccumulator", "anomalies", "robust_range"]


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
    """Collects anomaly features as the stages arrive, from subsamples of the payloads.

    Parameters
    ----------
    target_xy : tuple of float or None
        Predicted target position (x, y) at t = 0, for "rejected near target".
    """

    def __init__(self, target_xy: tuple[float, float] | None = None) -> None:
        self.target_xy = target_xy
        self.values: dict[str, Any] = {}
        self._fit_rms: dict[int, float] = {}

    def update(self, name: str, payload: dict[str, Any]) -> None:
        """Update the features from one stage payload (unknown stages are ignored)."""
        handler = getattr(self, f"_on_{name}", None)
        if handler is not None:
            handler(payload)

    def from_sequence(self, sequence: Any) -> None:
        """The cheapest features straight from the sequence (used when no stage is sent).

        Only the background, from a 1/256 subsample; the pipeline's own result supplies the
        saturated fraction and the noise level.
        """
        frames = getattr(sequence, "frames", None)
        if frames is not None:
            self.values["background"] = float(np.median(np.asarray(frames)[::4, ::8, ::8]))
            self.values["n_frames"] = int(frames.shape[0])

    def _on_raw(self, p: dict[str, Any]) -> None:
        frames = p.get("frames")
        if frames is None:
            return
        frames = np.asarray(frames)
        # Every 4th frame/row/column: a median of ~33k pixels is stable to a count, at a
        # small fraction of the full cube's cost.
        self.values["background"] = float(np.median(frames[::4, ::4, ::4]))
        self.values["saturated_fraction"] = float(
            np.count_nonzero(frames >= instrument.SATURATION_COUNTS) / frames.size)
        self.values["n_frames"] = int(frames.shape[0])

    def _on_segment(self, p: dict[str, Any]) -> None:
        seg = p.get("segmented")
        if seg is not None:
            self.values["n_segmented"] = int(np.count_nonzero(seg))

    def _on_detect(self, p: dict[str, Any]) -> None:
        cands = list(p.get("candidates") or [])
        self.values["n_candidates"] = len(cands)
        self.values["n_accepted"] = sum(bool(c.accepted) for c in cands)
        if self.target_xy is not None:
            tx, ty = self.target_xy
            min_support = 0.5 * self.values.get("n_frames", 24)
            near = [c for c in cands if not c.accepted
                    and int(getattr(c, "support", 0)) >= min_support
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

    def result(self) -> dict[str, Any]:
        """The features so far (a fresh dict); ``residual_rms`` is the worst star's RMS."""
        out = dict(self.values)
        finite = [v for v in self._fit_rms.values() if math.isfinite(v)]
        out["residual_rms"] = max(finite) if finite else math.nan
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
