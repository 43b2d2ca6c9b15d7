"""Star tracks between detection and measurement: candidates, their regions and evidence.

Both detectors of :mod:`giirs.detection` return a list of :class:`TrackCandidate` (every
candidate, accepted or rejected with its reason). The measurement (``giirs.pipeline``) works
on the :class:`RegionOfInterest` of each accepted track (:func:`roi_for_track`), and takes over
the stack detector's :class:`TrackEvidence` where it would compute the same numbers.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from giirs.fit import LineFit
from giirs.result import TrajectoryFit, track_positions

__all__ = [
    "TRACK_MARGIN_PX",
    "TrackCandidate",
    "RegionOfInterest",
    "TrackEvidence",
    "roi_for_track",
    "roi_for_tracks",
]

#: Margin of the region of interest around a predicted track, pixels: room for the 7 x 7 boxes
#: of the checks and the PSF fit's rows and columns (2 + 1 px) plus a seed error.
TRACK_MARGIN_PX = 5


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
        Frames in which the predicted position lies on the detector.
    vx_fit, vy_fit : float
        Velocity of a line fitted to the per-frame centres, pixels per second (NaN if unmeasured).
    straightness : float
        RMS of the per-frame centres about that line, pixels (NaN if unmeasured).
    accepted : bool
    reason : str
        Why it was rejected (empty when accepted).
    check : str
        Short name of the test that rejected it (``giirs.detection.REJECTION_NAMES``; empty
        when accepted): what the result record counts in ``rejected_candidates``.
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
    check: str = ""
    detector: str = "stack"
    saturated: bool = False
    evidence: TrackEvidence | None = dataclasses.field(default=None, repr=False, compare=False)

    def trajectory(self) -> TrajectoryFit:
        """The predicted track: through (x_ref, y_ref) at t_ref, drifting along +x only."""
        return TrajectoryFit(self.x_ref, self.velocity, self.y_ref, 0.0, self.t_ref)

    def positions(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predicted (x, y) at the given times, seconds."""
        return track_positions(self.x_ref, self.velocity, self.y_ref, 0.0, self.t_ref, times)


@dataclasses.dataclass(frozen=True)
class RegionOfInterest:
    """A box of the detector around a track: rows [r0, r1) (x), columns [c0, c1) (y)."""

    r0: int
    r1: int
    c0: int
    c1: int

    @property
    def origin(self) -> tuple[int, int]:
        """Detector (x, y) of the box's first pixel."""
        return self.r0, self.c0

    @property
    def size(self) -> tuple[int, int]:
        """Rows and columns of the box."""
        return self.r1 - self.r0, self.c1 - self.c0

    def cut(self, cube: np.ndarray) -> np.ndarray:
        """The box of ``cube`` (..., N_x, N_y): a view, shape (..., r1 - r0, c1 - c0)."""
        return cube[..., self.r0 : self.r1, self.c0 : self.c1]


@dataclasses.dataclass(frozen=True)
class TrackEvidence:
    """The stack detector's per-track work, handed on to ``giirs.measure.measure_track``.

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


def roi_for_track(
    x: np.ndarray, y: np.ndarray, shape: tuple[int, int], margin: int = TRACK_MARGIN_PX
) -> RegionOfInterest:
    """Smallest box holding the positions ``x, y`` plus ``margin`` pixels, clipped to ``shape``."""
    return roi_for_tracks(np.asarray(x, float)[None], np.asarray(y, float)[None], shape,
                          margin)[0]


def roi_for_tracks(
    x: np.ndarray, y: np.ndarray, shape: tuple[int, int], margin: int = TRACK_MARGIN_PX
) -> list[RegionOfInterest]:
    """:func:`roi_for_track` of every row of ``x, y`` (shape (K, C); NaN positions ignored)."""
    # fmin/fmax skip NaN as nanmin/nanmax do, without their copies and checks
    x_lo, x_hi = np.fmin.reduce(x, axis=1), np.fmax.reduce(x, axis=1)
    y_lo, y_hi = np.fmin.reduce(y, axis=1), np.fmax.reduce(y, axis=1)
    r0 = np.maximum(np.floor(x_lo).astype(int) - margin, 0)
    r1 = np.maximum(np.minimum(np.ceil(x_hi).astype(int) + margin + 1, shape[0]), r0 + 1)
    c0 = np.maximum(np.floor(y_lo).astype(int) - margin, 0)
    c1 = np.maximum(np.minimum(np.ceil(y_hi).astype(int) + margin + 1, shape[1]), c0 + 1)
    return [RegionOfInterest(*box)
            for box in zip(r0.tolist(), r1.tolist(), c0.tolist(), c1.tolist(), strict=True)]
