"""Evaluation protocol (DESIGN.md section 4) and the Cramer-Rao lower bound of centroiding.

Detection (Tables 3-4): per frame, each reported position is a detection; it is a true positive
when within 1.5 px of a true star position in that frame (each true star matched at most once),
else a false positive; a true star with no detection within 1.5 px is a false negative.

Centroiding (Tables 6-7): eps_x = mean |x_est - x_true| over all frames of all sequences, eps_y
likewise, eps_o the mean Euclidean distance.

The Cramer-Rao lower bound is computed for the same setting as the simulation: a pixel-
integrated Gaussian PSF, smeared by the drift during the exposure, moving on a straight line
with known energy, over a fixed noise that is unknown (each pixel's level is a free parameter,
as it is for any pipeline that must learn it from the sequence), in white Gaussian noise plus
the 1/12 count^2 of a rounded detector. It bounds the covariance of any unbiased estimator of
the trajectory (x0, vx, y0, vy) from all C frames, and through it the error of the position at
each frame.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.special import ellipe

from giirs import instrument
from giirs.geometry import pixel_edges, pixel_index
from giirs.psf import STAMP_HALF_WIDTH_PX, profile_derivatives
from giirs.result import StarResult, track_positions

__all__ = [
    "DetectionCounts",
    "match_frame",
    "count_detections",
    "CentroidErrors",
    "frame_sigmas",
    "centroid_errors",
    "nearest_star",
    "expected_norm",
    "trajectory_crlb",
    "crlb_errors",
]

#: Match radius of the detection protocol, pixels.
MATCH_RADIUS_PX: float = 1.5
#: Assignment cost of a pair farther apart than the match radius: never chosen over a match.
_NO_MATCH_COST = 1e6


@dataclasses.dataclass
class DetectionCounts:
    """True positives, false positives and false negatives, summed over frames."""

    tp: int = 0
    fp: int = 0
    fn: int = 0

    def __iadd__(self, other: DetectionCounts) -> DetectionCounts:
        self.tp += other.tp
        self.fp += other.fp
        self.fn += other.fn
        return self

    @property
    def precision(self) -> float:
        """TP / (TP + FP); 1 when nothing was reported (no false positive was made)."""
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else 1.0

    @property
    def recall(self) -> float:
        """TP / (TP + FN); 1 when there was nothing to find."""
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else 1.0


def match_frame(
    detected: np.ndarray, true: np.ndarray, radius: float = MATCH_RADIUS_PX
) -> DetectionCounts:
    """Count TP / FP / FN in one frame with a one-to-one assignment within ``radius``.

    Parameters
    ----------
    detected : ndarray, shape (n, 2)
        Reported (x, y) positions, pixels.
    true : ndarray, shape (m, 2)
        True (x, y) positions of the stars in this frame, pixels.
    radius : float
        Match radius (1.5 px).

    Returns
    -------
    DetectionCounts
    """
    detected = np.asarray(detected, dtype=float).reshape(-1, 2)
    true = np.asarray(true, dtype=float).reshape(-1, 2)
    if detected.size == 0 or true.size == 0:
        return DetectionCounts(0, len(detected), len(true))
    dist = np.linalg.norm(detected[:, None, :] - true[None, :, :], axis=-1)
    # Minimum-cost assignment where too-distant pairs cost more than any valid one.
    cost = np.where(dist <= radius, dist, _NO_MATCH_COST)
    rows, cols = linear_sum_assignment(cost)
    tp = int(np.sum(dist[rows, cols] <= radius))
    return DetectionCounts(tp, len(detected) - tp, len(true) - tp)


def count_detections(
    detected_per_frame: list[np.ndarray],
    true_per_frame: list[np.ndarray],
    radius: float = MATCH_RADIUS_PX,
) -> DetectionCounts:
    """Sum :func:`match_frame` over the frames of one or more sequences."""
    total = DetectionCounts()
    for det, tru in zip(detected_per_frame, true_per_frame, strict=True):
        total += match_frame(det, tru, radius)
    return total


@dataclasses.dataclass(frozen=True)
class CentroidErrors:
    """Mean absolute errors eps_x, eps_y and mean Euclidean error eps_o, pixels."""

    eps_x: float
    eps_y: float
    eps_o: float
    n: int


def centroid_errors(estimated: np.ndarray, true: np.ndarray) -> CentroidErrors:
    """eps_x, eps_y, eps_o of Tables 6-7 over matched positions (rows of (x, y))."""
    est = np.asarray(estimated, dtype=float).reshape(-1, 2)
    tru = np.asarray(true, dtype=float).reshape(-1, 2)
    d = est - tru
    ok = np.all(np.isfinite(d), axis=1)
    d = d[ok]
    if d.size == 0:
        return CentroidErrors(np.nan, np.nan, np.nan, 0)
    return CentroidErrors(float(np.mean(np.abs(d[:, 0]))), float(np.mean(np.abs(d[:, 1]))),
                          float(np.mean(np.hypot(d[:, 0], d[:, 1]))), int(len(d)))


def nearest_star(stars: Sequence[StarResult], true_xy: np.ndarray,
                 radius: float = MATCH_RADIUS_PX) -> StarResult | None:
    """The reported star that is a simulated star: the nearest to its true track.

    Parameters
    ----------
    stars : sequence of StarResult
        The stars of a result record.
    true_xy : ndarray, shape (C, 2)
        The true (x, y) of the simulated star in every frame, pixels.
    radius : float
        The match radius of the protocol, pixels.

    Returns
    -------
    StarResult or None
        The star whose median distance to the true position, over the frames it reports, is
        smallest and at most ``radius`` (on a tie the later star); None if there is none.
    """
    best, best_d = None, radius
    for star in stars:
        d = np.array([np.hypot(f.x - true_xy[f.i, 0], f.y - true_xy[f.i, 1])
                      for f in star.frames], dtype=float)
        d = d[np.isfinite(d)]
        if d.size and float(np.median(d)) <= best_d:
            best, best_d = star, float(np.median(d))
    return best


def expected_norm(sx: np.ndarray, sy: np.ndarray) -> np.ndarray:
    """E|e| of a zero-mean 2-D Gaussian error with independent standard deviations sx, sy.

    E|e| = sqrt(2 / pi) * a * E(1 - b^2 / a^2) with a = max, b = min and E the complete elliptic
    integral of the second kind (a * sqrt(pi / 2) when a = b, sqrt(2 / pi) a when b = 0).
    """
    sx, sy = np.broadcast_arrays(np.asarray(sx, float), np.asarray(sy, float))
    a, b = np.maximum(sx, sy), np.minimum(sx, sy)
    m = np.where(a > 0, 1.0 - (b / np.where(a > 0, a, 1.0)) ** 2, 0.0)
    return np.sqrt(2.0 / np.pi) * a * ellipe(m)


def trajectory_crlb(
    x0: float,
    y0: float,
    times: np.ndarray,
    energy: float | np.ndarray,
    noise_sigma: float,
    *,
    vx: float | None = None,
    vy: float = 0.0,
    t_ref: float | None = None,
    sigma_psf: float = instrument.PSF_SIGMA_PX,
    exposure: float = 1.0 / instrument.FRAME_RATE_HZ,
    quantized: bool = True,
    fixed_noise: str = "unknown",
    flux: str = "known",
    psf: str = "known",
    sigma_y_psf: float | None = None,
    half_width: int = STAMP_HALF_WIDTH_PX,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cramer-Rao bound of the per-frame position of a star on a straight track.

    The mean counts of pixel p in frame i are mu = B_p + E_i P_p(x_i, y_i) with
    x_i = x0 + vx (t_i - t_ref), y_i = y0 + vy (t_i - t_ref), P the pixel-integrated Gaussian
    smeared over the exposure and B_p the fixed noise of the pixel. With white Gaussian noise of
    variance s^2 the Fisher information is F = sum_{i,p} grad(mu) grad(mu)^T / s^2 over the
    parameters; nuisance parameters are handled by inverting the full matrix (their Schur
    complement). The position at frame i has variance g_i^T F^-1 g_i with
    g_i = (1, t_i - t_ref, 0, 0) for x and (0, 0, 1, t_i - t_ref) for y.

    Parameters
    ----------
    x0, y0 : float
        Position at ``t_ref``, pixels.
    times : ndarray, shape (C,)
        Mid-exposure frame times, seconds.
    energy : float or ndarray of shape (C,)
        Spot energy per frame, counts (Eq. 19).
    noise_sigma : float
        White noise standard deviation sigma_n, counts.
    vx, vy : float
        Drift, pixels per second (default V_x at the equator, 0).
    t_ref : float, optional
        Default: the mean frame time.
    sigma_psf, exposure : float
        PSF standard deviation (pixels) and exposure time (seconds).
    quantized : bool
        Add the 1/12 count^2 of rounding to the noise variance.
    fixed_noise : {"unknown", "known"}
        ``"unknown"`` (default): every pixel's fixed noise B_p is a free parameter, as it is for
        a pipeline that must estimate it from the sequence itself (Eq. 1, 4). ``"known"``: the
        background is given, a lower (unreachable in practice) bound.
    flux : {"known", "free"}
        Whether the per-frame energies E_i are known or nuisance parameters.
    psf : {"known", "free", "free_xy"}
        Whether the PSF width is known (the known-PSF bound), one nuisance parameter (a
        circular Gaussian of unknown width: the bound of the per-sequence estimate,
        ``PsfFitConfig(psf_mode="estimate")``), or two (unknown x and y widths).
    sigma_y_psf : float, optional
        A y width different from ``sigma_psf`` (elliptical PSF), pixels.
    half_width : int
        The pixel grid spans the track +- half_width pixels (4: the spot's energy beyond is
        negligible).

    Returns
    -------
    sx, sy : ndarray, shape (C,)
        Lower bounds of the standard deviation of x and y at each frame, pixels.
    covariance : ndarray, shape (4, 4)
        Bound on the covariance of (x0, vx, y0, vy).
    """
    if fixed_noise not in ("unknown", "known") or flux not in ("known", "free") or psf not in (
            "known", "free", "free_xy"):
        raise ValueError("fixed_noise must be 'unknown' or 'known', flux 'known' or 'free', psf "
                         "'known', 'free' or 'free_xy'")
    times = np.asarray(times, dtype=float)
    n = times.size
    vx = float(instrument.drift_velocity(0.0)) if vx is None else float(vx)
    t_ref = float(np.mean(times)) if t_ref is None else float(t_ref)
    tt = times - t_ref
    energy = np.broadcast_to(np.asarray(energy, dtype=float), times.shape)
    var = noise_sigma**2 + (instrument.ROUNDING_VARIANCE if quantized else 0.0)
    if var <= 0:
        zero = np.zeros(times.shape)
        return zero, zero, np.zeros((4, 4))
    xc, yc = track_positions(x0, vx, y0, vy, t_ref, times)
    xc, yc = xc[:, None], yc[:, None]
    # One pixel grid for all frames, so that the fixed noise of each pixel is one parameter.
    r0 = pixel_index(float(xc.min())) - half_width
    c0 = pixel_index(float(yc.min())) - half_width
    n_rows = pixel_index(float(xc.max())) + half_width + 1 - r0
    n_cols = pixel_index(float(yc.max())) + half_width + 1 - c0
    sigma_y = sigma_psf if sigma_y_psf is None else sigma_y_psf
    px, dpx, spx = profile_derivatives(xc, vx * exposure, pixel_edges(r0, n_rows)[None],
                                       sigma_psf)
    py, dpy, spy = profile_derivatives(yc, 0.0, pixel_edges(c0, n_cols)[None], sigma_y)
    e = energy[:, None, None]
    dmu_dx = (e * dpx[:, :, None] * py[:, None, :]).reshape(n, -1)
    dmu_dy = (e * px[:, :, None] * dpy[:, None, :]).reshape(n, -1)
    t2 = tt[:, None]
    grads = [dmu_dx, t2 * dmu_dx, dmu_dy, t2 * dmu_dy]
    if psf != "known":
        ds_x = (e * spx[:, :, None] * py[:, None, :]).reshape(n, -1)
        ds_y = (e * px[:, :, None] * spy[:, None, :]).reshape(n, -1)
        # one circular width moves both axes' widths together (in proportion if elliptical)
        grads += [ds_x + (sigma_y / sigma_psf) * ds_y] if psf == "free" else [ds_x, ds_y]
    if flux == "free":
        stamp = (px[:, :, None] * py[:, None, :]).reshape(n, -1)
        for i in range(n):
            g = np.zeros_like(stamp)
            g[i] = stamp[i]
            grads.append(g)
    g = np.stack(grads)  # (n_params, C, K)
    if fixed_noise == "unknown":
        # Schur complement of the per-pixel fixed noise: centre each pixel's gradient in time.
        g = g - g.mean(axis=1, keepdims=True)
    g = g.reshape(g.shape[0], -1)
    cov = np.linalg.inv(g @ g.T / var)[:4, :4]
    return (*frame_sigmas(cov, tt), cov)


def frame_sigmas(covariance: np.ndarray, tt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Standard deviations of x and y at each frame from the covariance of (x0, vx, y0, vy).

    Parameters
    ----------
    covariance : ndarray, shape (4, 4)
        Covariance of the straight track's parameters (pixels, pixels per second).
    tt : ndarray, shape (C,)
        Frame times from ``t_ref``, seconds.

    Returns
    -------
    sx, sy : ndarray, shape (C,)
        sqrt(g_i^T C g_i) with g_i = (1, t_i - t_ref, 0, 0) for x, (0, 0, 1, t_i - t_ref) for y.
    """
    one, zero = np.ones_like(tt), np.zeros_like(tt)
    gx = np.stack([one, tt, zero, zero], axis=1)
    gy = np.stack([zero, zero, one, tt], axis=1)
    return (np.sqrt(np.einsum("ij,jk,ik->i", gx, covariance, gx)),
            np.sqrt(np.einsum("ij,jk,ik->i", gy, covariance, gy)))


def crlb_errors(sx: np.ndarray, sy: np.ndarray) -> CentroidErrors:
    """The eps_x, eps_y, eps_o that an efficient unbiased estimator would reach (means over frames
    of E|e_x| = sqrt(2/pi) s_x, E|e_y| and E|e| of :func:`expected_norm`)."""
    k = np.sqrt(2.0 / np.pi)
    return CentroidErrors(float(np.mean(k * sx)), float(np.mean(k * sy)),
                          float(np.mean(expected_norm(sx, sy))), int(np.size(sx)))
