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
lines
    The line detector.
"""

from giirs.detection.config import DetectionConfig
from giirs.detection.lines import detect_lines, line_integrals
from giirs.detection.stack import detect_stack

__all__ = ["DetectionConfig", "detect_stack", "detect_lines", "line_integrals"]
