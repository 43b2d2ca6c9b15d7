"""Trajectory detection (Section III-B): find the l-pixel-long star tracks of a sequence.

Two interchangeable detectors return the same :class:`giirs.tracks.TrackCandidate` list (every
candidate, accepted or rejected with its reason), configured by one :class:`DetectionConfig`:

``detect_lines`` (:mod:`giirs.detection.lines`, the paper's method)
    Searches the fused image of the segmented frames (Eq. 6-8) for l-pixel-long lines (Eq. 9)
    along the expected drift direction.
``detect_stack`` (:mod:`giirs.detection.stack`, ours, the default)
    A matched filter for a point drifting at the known velocity (Eq. 2): the co-moving stack
    as a detection image (:mod:`giirs.detection.stack_image`), each peak checked frame by
    frame on the exactly (Eq. 4) denoised region of interest
    (:mod:`giirs.detection.frame_checks`).

Modules
-------
config
    :class:`DetectionConfig`, the parameters of both.
stack, stack_image, frame_checks
    The stack detector, its detection image and its per-candidate checks.
point_source
    The stack detector's point-source checks against stray light (named, with thresholds).
lines
    The line detector.

Every rejected candidate carries the short name of the test that rejected it
(``TrackCandidate.check``, one of :data:`REJECTION_NAMES`); the result record counts them in
``extra["rejected_candidates"]`` (:func:`rejection_counts`).
"""

from giirs.detection.config import DetectionConfig
from giirs.detection.lines import detect_lines, line_integrals
from giirs.detection.point_source import CHECKS
from giirs.detection.stack import detect_stack

__all__ = ["DetectionConfig", "detect_stack", "detect_lines", "line_integrals",
           "REJECTION_NAMES", "rejection_counts"]

#: Names of the tests that reject candidates, with what each means.
REJECTION_NAMES: dict[str, str] = {
    "duplicate": "the same track as a stronger accepted one",
    "sidelobe": "a ripple of a much brighter accepted track",
    "off_detector": "on the detector in too few frames",
    "stack_snr": "co-moving stack SNR below the acceptance threshold",
    "not_spread": "signal not spread over the frames (an impulse hit, changing sky)",
    "saturated_faint": "saturated pixels on a faint track (clipped sky, hot pixel)",
    "extended": "not concentrated like a point source in the stack",
    "saturated_surroundings": "next to a saturated structure (point_source check)",
    "profile_width": "spot wider across the drift than the PSF (point_source check)",
    "flux_consistency": "per-frame flux not steady (point_source check)",
    "local_snr": "too faint against its own surroundings (point_source check)",
    "drift_consistency": "measured trajectory not at the sidereal drift (point_source check, "
                         "after the measurement)",
    "motion": "per-frame centres not moving at the sidereal drift, or not straight",
    "line_integral": "line detector: line integral below the fraction of the strongest",
    "line_coverage": "line detector: too few non-zero pixels along the line",
}
assert set(CHECKS) <= set(REJECTION_NAMES)


def rejection_counts(candidates, more: dict[str, int] | None = None) -> dict[str, int]:
    """Rejected candidates by the name of the test that rejected them (sorted by name), plus
    the counts ``more`` (tracks dropped after detection)."""
    counts: dict[str, int] = dict(more or {})
    for c in candidates:
        if not c.accepted:
            name = c.check or "other"
            counts[name] = counts.get(name, 0) + 1
    return dict(sorted(counts.items()))
