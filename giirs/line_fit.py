"""The paper's trajectory fit: least-squares lines of the per-frame positions (Eq. 13-14).

The paper fits X_i and Y_i of the per-frame centres of mass (Eq. 12) against the frame times
with two straight lines. Its x accuracy improves because the track sweeps across pixel phases,
but y keeps one sub-pixel phase for the whole sequence, so the pixel-phase bias of the centre of
mass on a 0.3 px PSF stays in y (Fig. 15); ``giirs.fit.fit_track_psf`` goes beyond it. The line
fit also seeds that PSF fit and is re-exported by ``giirs.fit``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from giirs.result import TrajectoryFit
from giirs.robust import MAD_TO_SIGMA, median

__all__ = ["LineFit", "fit_track_lsf", "MIN_LINE_FRAMES"]

#: Fewest frames a line fit (Eq. 13-14) is made from: two points always lie on a line.
MIN_LINE_FRAMES = 3


@dataclasses.dataclass(frozen=True)
class LineFit(TrajectoryFit):
    """x(t) = x0 + vx (t - t_ref), y(t) = y0 + vy (t - t_ref) fitted to per-frame positions.

    Attributes
    ----------
    x0, vx, y0, vy, t_ref : float
        Pixels, pixels per second, seconds.
    inliers : ndarray of bool, shape (C,)
        Frames used by the final fit (finite and not rejected as outliers).
    residual_x, residual_y : ndarray, shape (C,)
        Measured minus fitted position in every frame (NaN where not measured).
    rms : float
        Root-mean-square of the 2-D residual over the inliers, pixels.
    """

    inliers: np.ndarray
    residual_x: np.ndarray
    residual_y: np.ndarray
    rms: float

    @classmethod
    def unmeasured(cls, track: TrajectoryFit, n: int) -> LineFit:
        """``track`` as a line fit of ``n`` frames with no measured centres (no inliers, NaN
        residuals and rms): the starting trajectory of a PSF fit without a line fit."""
        return cls(track.x0, track.vx, track.y0, track.vy, track.t_ref, np.zeros(n, bool),
                   np.full(n, np.nan), np.full(n, np.nan), float("nan"))


def _line_lstsq(t: np.ndarray, v: np.ndarray) -> tuple[float, float]:
    """Intercept and slope of the least-squares line v = b + slope t (the normal equations in
    closed form: a dozen points do not need ``np.linalg.lstsq``'s general machinery)."""
    t_mean, v_mean = float(t.mean()), float(v.mean())
    dt = t - t_mean
    spread = float(dt @ dt)
    slope = float(dt @ (v - v_mean)) / spread if spread > 0 else 0.0
    return v_mean - slope * t_mean, slope


def fit_track_lsf(
    t: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    *,
    t_ref: float | None = None,
    clip_sigma: float = 3.5,
    min_clip_px: float = 0.25,
    max_iter: int = 5,
) -> LineFit:
    """Least-squares fit of X and Y against frame time (Eq. 13-14), robust to outlier frames.

    Each axis is fitted separately by linear least squares, as in the paper. Frames whose
    residual exceeds ``clip_sigma`` robust standard deviations (1.4826 MAD, but at least
    ``min_clip_px``) on either axis are rejected and the fit repeated, so that one frame
    corrupted by a cosmic ray or a neighbouring star does not bend the line. The rejection
    stops when the inliers no longer change, when fewer than 3 would be left, or after
    ``max_iter`` fits; the line returned is always the fit of the inliers returned, its
    residuals and RMS those of that line.

    Parameters
    ----------
    t : ndarray, shape (C,)
        Frame times, seconds.
    x, y : ndarray, shape (C,)
        Per-frame positions (Eq. 12), pixels; NaN where a frame gave none.
    t_ref : float, optional
        Reference time of the fit; default the mean frame time.
    clip_sigma : float
        Rejection threshold, robust standard deviations of the residuals.
    min_clip_px : float
        Smallest rejection threshold, pixels (noise-free centres have a tiny MAD).
    max_iter : int
        Most fits made (the first on every measured frame).

    Returns
    -------
    LineFit

    Raises
    ------
    ValueError
        If fewer than 3 frames have a finite position.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    t_ref = float(np.mean(t)) if t_ref is None else float(t_ref)
    inliers = np.isfinite(x) & np.isfinite(y)
    if inliers.sum() < MIN_LINE_FRAMES:
        raise ValueError(f"line fit needs at least {MIN_LINE_FRAMES} measured frames, got "
                         f"{int(inliers.sum())}")
    tt = t - t_ref
    measured = inliers.copy()
    for iteration in range(max_iter):
        bx, ax = _line_lstsq(tt[inliers], x[inliers])
        by, ay = _line_lstsq(tt[inliers], y[inliers])
        rx, ry = x - (bx + ax * tt), y - (by + ay * tt)
        if iteration == max_iter - 1:
            break  # no refit left: the fit, its residuals and its inliers stay one set
        sx = max(MAD_TO_SIGMA * median(np.abs(rx[inliers])), min_clip_px / clip_sigma)
        sy = max(MAD_TO_SIGMA * median(np.abs(ry[inliers])), min_clip_px / clip_sigma)
        keep = measured & (np.abs(rx) <= clip_sigma * sx) & (np.abs(ry) <= clip_sigma * sy)
        if keep.sum() < MIN_LINE_FRAMES or np.array_equal(keep, inliers):
            break
        inliers = keep
    rms = float(np.sqrt(np.mean(rx[inliers] ** 2 + ry[inliers] ** 2)))
    return LineFit(bx, ax, by, ay, t_ref, inliers, rx, ry, rms)
