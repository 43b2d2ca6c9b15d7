"""The line detector (the paper's method, Section III-B): l-pixel-long lines in the fused image.

The fused image of the segmented frames (Eq. 6-8) shows a star as a trail along the drift
direction; every 2-pixel-wide band of l pixels along x (Eq. 9) is integrated, and the
strongest bands are the candidate tracks.
"""

from __future__ import annotations

import numpy as np

from giirs.detection.config import DetectionConfig
from giirs.geometry import on_axis, pixel_index
from giirs.result import track_positions
from giirs.tracks import TrackCandidate

__all__ = ["line_integrals", "detect_lines"]

#: Bands examined per candidate wanted, strongest first: most bands overlap a stronger line,
#: so the search goes this far down the ranking for ``max_candidates`` distinct lines.
BANDS_PER_CANDIDATE = 50
#: A band closer than this along y (and than a track length along x) to a stronger line
#: overlaps it, pixels.
LINE_OVERLAP_Y_PX = 3
#: Shortest line searched, pixels (a band must be at least 2 pixels long).
MIN_LINE_PX = 2
#: Half-size along x of the window that counts a segmented frame as support (3 x 2 pixels).
SUPPORT_HALF_PX = 1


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
    n_x = fused.shape[0]
    n = max(pixel_index(length), MIN_LINE_PX)
    integ = line_integrals(fused, n)
    cover = line_integrals((fused > 0).astype(np.float32), n)
    flat = np.argsort(integ, axis=None)[::-1]
    best = float(integ.flat[flat[0]]) if flat.size else 0.0
    candidates: list[TrackCandidate] = []
    taken: list[tuple[int, int]] = []
    overlap_y = LINE_OVERLAP_Y_PX  # a local: the overlap test below runs ~10^5 times
    for idx in flat[: BANDS_PER_CANDIDATE * config.max_candidates]:
        value = float(integ.flat[idx])
        if value <= 0 or len(candidates) >= config.max_candidates:
            break
        i, j = np.unravel_index(int(idx), integ.shape)
        if any(abs(i - a) < n and abs(j - b) < overlap_y for a, b in taken):
            continue  # overlaps a stronger line
        taken.append((int(i), int(j)))
        x_mid = i + (n - 1) / 2.0
        y_mid = j + 0.5  # between the band's two columns
        x_pred, _ = track_positions(x_mid, velocity, y_mid, 0.0, t_ref, times)
        visible = on_axis(x_pred, n_x)
        rows = pixel_index(x_pred).tolist()
        support = 0
        for k in np.flatnonzero(visible).tolist():
            a = rows[k]
            window = segmented[k, max(a - SUPPORT_HALF_PX, 0) : a + SUPPORT_HALF_PX + 1, j : j + 2]
            support += bool(window.any())
        nonzero = float(cover[i, j])  # non-zero pixels in the 2-pixel-wide band
        reason = check = ""
        if value < config.line_fraction * best:
            reason = f"line integral {value:.0f} < {config.line_fraction:g} x strongest {best:.0f}"
            check = "line_integral"
        elif nonzero < config.line_min_coverage * n:
            reason = f"only {nonzero:.0f} non-zero pixels along the {n}-pixel line"
            check = "line_coverage"
        candidates.append(TrackCandidate(
            x0=float(x_pred[0]), y0=y_mid, x1=float(x_pred[-1]), y1=y_mid, x_ref=x_mid,
            y_ref=y_mid, t_ref=t_ref, velocity=velocity, score=value / best if best else 0.0,
            support=support, n_visible=int(np.sum(visible)), accepted=not reason,
            reason=reason, check=check, detector="line"))
    return candidates
