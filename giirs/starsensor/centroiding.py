"""Centroiding methods of the chapter (Section 2.4.2) behind one interface.

:func:`centroid` takes windows cut around star spots (``preprocess.cut_windows``) and returns
their centres by one of

``"com"``
    centre of mass of the thresholded window, F = f where f > T (2.28-2.29); the moment is
    ``giirs.centroid.track_com`` (Eq. 12 of the paper is the same formula);
``"square"``
    square weighting, F^2 as weights (2.30);
``"threshold"``
    centroid with threshold, F' = f - T where f >= T' = T + offset (2.31-2.32);
``"gauss1d"``
    Gaussian surface fitting the chapter's way: a least-squares parabola through ln(f - B) of
    the pixels above T in the peak's row and column, x_0 = -a_1 / (2 a_2) (2.34-2.36);
``"psf2d"``
    a 2-D least-squares fit of the pixel-integrated Gaussian (``giirs.psf``) with background,
    energy and optionally sigma free, saturated pixels left out (not in the chapter: the
    estimator the pixel model calls for).

and :func:`track_centroids` applies any of them per frame along a GIIRS track, which is how
``PipelineConfig(centroid=...)`` reaches it.

Checked against the chapter: (2.28) keeps f >= T; here f > T, which differs only on pixels
exactly at T, i.e. in noise-free, quantised images where T equals the background and (2.28)
would weigh every background pixel. (2.33) writes the correlation term with x / sigma_x and
y / sigma_y where (x - x_0) / sigma_x and (y - y_0) / sigma_y are meant; with rho = 0, as the
chapter then takes, it drops out. (2.35)-(2.36) are right.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from giirs.centroid import track_com
from giirs.psf import profile_and_derivative
from giirs.starsensor.preprocess import cut_windows

__all__ = [
    "CENTROID_METHODS",
    "CentroidConfig",
    "centroid",
    "e_p_sigma_p",
    "track_centroids",
]

#: Methods of :func:`centroid`.
CENTROID_METHODS: tuple[str, ...] = ("com", "square", "threshold", "gauss1d", "psf2d")
#: The chapter's T' - T of Figs. 2.14-2.16, counts.
CHAPTER_THRESHOLD_OFFSET: float = 20.0
#: PSF sigma the 2-D fit may take, pixels: below a tenth of a pixel the fit cannot tell the
#: spot from one pixel, above ten pixels from the background.
PSF2D_SIGMA_BOUNDS: tuple[float, float] = (0.1, 10.0)
#: Relative step of the finite difference of the profiles in sigma.
SIGMA_STEP: float = 1e-6
#: GIIRS: T' - T of the threshold method in noise sigmas (the chapter's 20 counts at
#: sigma_N = 8); T is 0, the background of the Eq. 5 frames.
GIIRS_OFFSET_SIGMAS: float = 2.5
#: GIIRS: window half-size of the fits (5 x 5: the spot of sigma 0.3 px smeared by 0.43 px
#: and a ring of background to pin the level); the moments keep Eq. 12's 3 x 3.
GIIRS_FIT_HALF: int = 2


@dataclasses.dataclass(frozen=True)
class CentroidConfig:
    """Parameters of :func:`centroid`.

    Attributes
    ----------
    method : str
        One of :data:`CENTROID_METHODS`.
    threshold_offset : float
        T' - T of the threshold method (2.31), counts.
    psf_sigma : float
        ``psf2d``: the PSF's sigma (start value, or held when ``fit_sigma`` is False), pixels.
    fit_sigma : bool
        ``psf2d``: fit sigma too.
    smear_x : float
        ``psf2d``: distance the spot moves along X during the exposure, pixels.
    saturation : float or None
        ``psf2d``: pixels at or above this are left out of the fit (their charge is clipped).
    """

    method: str = "com"
    threshold_offset: float = CHAPTER_THRESHOLD_OFFSET
    psf_sigma: float = 1.0
    fit_sigma: bool = True
    smear_x: float = 0.0
    saturation: float | None = None

    def __post_init__(self) -> None:
        if self.method not in CENTROID_METHODS:
            raise ValueError(f"method must be one of {CENTROID_METHODS}, got {self.method!r}")


def _moments(weights: np.ndarray) -> np.ndarray:
    """Weighted centre sum(u w) / sum(w) of each window, by Eq. 12's ``track_com``."""
    n, h, w = weights.shape
    half = max(h, w)
    ci, cj = np.full(n, h // 2, float), np.full(n, w // 2, float)
    x, y, _ = track_com(weights, ci, cj, half=half, search=0)
    return np.stack([x, y], axis=-1)


def _parabola_vertex(values: np.ndarray, ok: np.ndarray, peak: np.ndarray) -> np.ndarray:
    """Vertex -a_1 / (2 a_2) of least-squares parabolas through ln(values) where ``ok`` (2.36).

    ``values``, ``ok``: (n, m) along one axis; ``peak``: (n,) index the coordinates are taken
    from (for conditioning). NaN where fewer than 3 points or the parabola opens upwards.
    """
    u = np.arange(values.shape[1])[None, :] - peak[:, None]
    logs = np.where(ok, np.log(np.where(ok, values, 1.0)), 0.0)
    w = ok.astype(float)
    s = [np.sum(w * u**k, axis=1) for k in range(5)]
    t = [np.sum(w * u**k * logs, axis=1) for k in range(3)]
    gram = np.stack([np.stack(s[0:3], -1), np.stack(s[1:4], -1), np.stack(s[2:5], -1)], -2)
    rhs = np.stack(t, -1)
    enough = ok.sum(axis=1) >= 3
    gram = np.where(enough[:, None, None], gram, np.eye(3))
    a = np.linalg.solve(gram, rhs[..., None])[..., 0]
    good = enough & (a[:, 2] < 0)
    return np.where(good, peak - a[:, 1] / (2.0 * np.where(good, a[:, 2], -1.0)), np.nan)


def _gauss1d(f: np.ndarray, threshold: np.ndarray, background: np.ndarray) -> np.ndarray:
    """(2.34)-(2.36) along the brightest pixel's row (for x) and column (for y)."""
    n, h, w = f.shape
    above = np.where(f > threshold[:, None, None], f, -np.inf)
    flat = np.argmax(above.reshape(n, -1), axis=1)
    pi, pj = flat // w, flat % w
    rows = np.arange(n)
    g = f - background[:, None, None]
    ok = (f > threshold[:, None, None]) & (g > 0)
    x = _parabola_vertex(g[rows, :, pj], ok[rows, :, pj], pi)
    y = _parabola_vertex(g[rows, pi, :], ok[rows, pi, :], pj)
    return np.stack([x, y], axis=-1)


def _psf_model(p: np.ndarray, shape: tuple[int, int], smear: float, fixed_sigma: float | None
               ) -> tuple[np.ndarray, ...]:
    """x and y pixel profiles of the spot of parameters ``p`` and their derivatives in the
    centre (``giirs.psf.profile_and_derivative``), and the sigma used."""
    x0, y0, energy, bg = p[:4]
    sigma = fixed_sigma if fixed_sigma is not None else p[4]
    bx = np.arange(shape[0] + 1) - 0.5
    by = np.arange(shape[1] + 1) - 0.5
    px, dpx = profile_and_derivative(np.array([[x0]]), float(smear), bx, sigma)
    py, dpy = profile_and_derivative(np.array([[y0]]), 0.0, by, sigma)
    return px[0], dpx[0], py[0], dpy[0], sigma


def _fit_psf2d(f: np.ndarray, start: np.ndarray, background: float, config: CentroidConfig
               ) -> np.ndarray:
    """Least-squares fit of one window; (x0, y0) or NaN."""
    use = np.isfinite(f)
    if config.saturation is not None:
        use &= f < config.saturation
    if use.sum() < 6 or not np.all(np.isfinite(start)):
        return np.full(2, np.nan)
    data = f[use]
    fixed = None if config.fit_sigma else float(config.psf_sigma)
    smear = float(config.smear_x)

    def residuals(p: np.ndarray) -> np.ndarray:
        px, _, py, _, _ = _psf_model(p, f.shape, smear, fixed)
        return (p[3] + p[2] * np.outer(px, py))[use] - data

    def jacobian(p: np.ndarray) -> np.ndarray:
        px, dpx, py, dpy, sigma = _psf_model(p, f.shape, smear, fixed)
        cols = [p[2] * np.outer(dpx, py), p[2] * np.outer(px, dpy), np.outer(px, py),
                np.ones(f.shape)]
        if fixed is None:
            h = SIGMA_STEP * sigma
            hi = _psf_model(np.r_[p[:4], sigma + h], f.shape, smear, None)
            lo = _psf_model(np.r_[p[:4], sigma - h], f.shape, smear, None)
            cols.append(p[2] * (np.outer(hi[0], hi[2]) - np.outer(lo[0], lo[2])) / (2 * h))
        return np.stack([c[use] for c in cols], axis=-1)

    energy0 = max(float(np.nansum(f - background)), 1.0)
    p0 = [start[0], start[1], energy0, background]
    if fixed is None:
        p0.append(float(np.clip(config.psf_sigma, *PSF2D_SIGMA_BOUNDS)))
    try:  # Levenberg-Marquardt (MINPACK); a fit that leaves the window or the bounds fails
        fit = least_squares(residuals, np.array(p0), jac=jacobian, method="lm", x_scale="jac")
    except (ValueError, np.linalg.LinAlgError):
        return np.full(2, np.nan)
    x = fit.x
    inside = -0.5 <= x[0] <= f.shape[0] - 0.5 and -0.5 <= x[1] <= f.shape[1] - 0.5
    sane = x[2] > 0 and (fixed is not None or PSF2D_SIGMA_BOUNDS[0] <= x[4]
                         <= PSF2D_SIGMA_BOUNDS[1])
    return x[:2] if fit.success and inside and sane else np.full(2, np.nan)


def centroid(
    windows: np.ndarray,
    threshold: np.ndarray | float,
    *,
    background: np.ndarray | float = 0.0,
    config: CentroidConfig = CentroidConfig(),
) -> np.ndarray:
    """Centres of star spots by one of the chapter's methods (Section 2.4.2).

    Parameters
    ----------
    windows : ndarray, shape (n, h, w) or (h, w)
        Grey levels around each spot, counts; NaN outside the image.
    threshold : float or ndarray of shape (n,)
        Background threshold T of (2.28) (e.g. background + 5 sigma_N), counts.
    background : float or ndarray of shape (n,)
        Background level B, counts (``gauss1d``: subtracted before the logarithm; ``psf2d``:
        start value of the fitted level).
    config : CentroidConfig

    Returns
    -------
    ndarray, shape (n, 2) (or (2,) for one window)
        (x, y) in window pixels: index (a, b) of a window is the position (a, b). NaN where a
        method finds no centre (no pixel above threshold, too few for a fit, a failed fit).
    """
    f = np.asarray(windows, dtype=float)
    single = f.ndim == 2
    f = f[None] if single else f
    n = f.shape[0]
    t = np.broadcast_to(np.asarray(threshold, dtype=float), (n,))
    b = np.broadcast_to(np.asarray(background, dtype=float), (n,))
    above = f > t[:, None, None]  # False on NaN
    m = config.method
    if m == "com":
        out = _moments(np.where(above, f, 0.0))
    elif m == "square":
        out = _moments(np.where(above, f, 0.0) ** 2)
    elif m == "threshold":
        keep = f >= (t + config.threshold_offset)[:, None, None]
        out = _moments(np.where(keep, f - t[:, None, None], 0.0))
    elif m == "gauss1d":
        out = _gauss1d(f, t, b)
    else:
        start = _moments(np.where(above, f - t[:, None, None], 0.0))
        out = np.stack([_fit_psf2d(f[k], start[k], float(b[k]), config) for k in range(n)])
    return out[0] if single else out


def e_p_sigma_p(estimated: np.ndarray, true: np.ndarray) -> tuple[float, float, int]:
    """The chapter's deviation e_p and its standard deviation sigma_p (2.37), pixels.

    Parameters
    ----------
    estimated, true : ndarray, shape (n, 2)

    Returns
    -------
    e_p, sigma_p : float
        Mean and (n - 1)-normalised standard deviation of the Euclidean error over the finite
        estimates.
    failed : int
        Estimates that were NaN (left out of e_p and sigma_p).
    """
    d = np.hypot(*(np.asarray(estimated, float) - np.asarray(true, float)).T)
    ok = np.isfinite(d)
    if ok.sum() < 2:
        return float("nan"), float("nan"), int((~ok).sum())
    return float(d[ok].mean()), float(d[ok].std(ddof=1)), int((~ok).sum())


def _peak_pixels(frames: np.ndarray, x: np.ndarray, y: np.ndarray, search: int = 1
                 ) -> np.ndarray:
    """Brightest pixel within +-``search`` of each frame's predicted position (Eq. 12's rule)."""
    n, n_x, n_y = frames.shape
    i = np.clip(np.floor(np.nan_to_num(x, nan=-1e9) + 0.5).astype(int), 0, n_x - 1)
    j = np.clip(np.floor(np.nan_to_num(y, nan=-1e9) + 0.5).astype(int), 0, n_y - 1)
    win = np.stack([cut_windows(frames[k], np.array([[i[k], j[k]]]), search)[0]
                    for k in range(n)])
    best = np.nanargmax(np.where(np.isfinite(win), win, -np.inf).reshape(n, -1), axis=1)
    side = 2 * search + 1
    return np.stack([i + best // side - search, j + best % side - search], axis=-1)


def track_centroids(
    frames: np.ndarray,
    x_pred: np.ndarray,
    y_pred: np.ndarray,
    *,
    method: str,
    noise_sigma: float,
    pipeline: Any,
    velocity: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame centres along a GIIRS track by any method (``PipelineConfig.centroid``).

    The windows are centred on the brightest pixel near each predicted position, as for
    Eq. 12 (``giirs.centroid.track_com``): 3 x 3 for the moments, 5 x 5 for the fits. The
    frames are Eq. 5's, whose background is 0, so T = 0 (the pixels Eq. 12 weighs) and the
    threshold method keeps f >= 2.5 sigma_n; ``psf2d`` holds sigma at the pipeline's PSF
    sigma and smears the model by the drift in one exposure.

    Parameters
    ----------
    frames : ndarray, shape (C, N_x, N_y)
        Denoised frames (Eq. 5).
    x_pred, y_pred : ndarray, shape (C,)
        Predicted positions, pixels (NaN: none).
    method : str
        One of :data:`CENTROID_METHODS`.
    noise_sigma : float
        Pixel noise, counts.
    pipeline : PipelineConfig
        Supplies ``psf.sigma_psf`` and ``psf.exposure`` (seconds).
    velocity : float
        Drift along x, pixels per second.

    Returns
    -------
    x, y, flux : ndarray, shape (C,)
        As ``track_com`` (the flux is Eq. 12's 3 x 3 sum), NaN where no centre was found.
    """
    x_com, y_com, flux = track_com(frames, x_pred, y_pred)
    if method == "com":
        return x_com, y_com, flux
    known = np.isfinite(x_com) & np.isfinite(y_com)
    out = np.full((len(frames), 2), np.nan)
    if not known.any():
        return out[:, 0], out[:, 1], flux
    fit = method in ("gauss1d", "psf2d")
    half = GIIRS_FIT_HALF if fit else 1
    peaks = _peak_pixels(frames[known], np.asarray(x_pred)[known], np.asarray(y_pred)[known])
    windows = np.stack([cut_windows(frames[k], p[None], half)[0]
                        for k, p in zip(np.flatnonzero(known), peaks, strict=True)])
    exposure = pipeline.psf.exposure or 0.0
    config = CentroidConfig(method=method, threshold_offset=GIIRS_OFFSET_SIGMAS * noise_sigma,
                            psf_sigma=pipeline.psf.sigma_psf, fit_sigma=False,
                            smear_x=abs(velocity) * exposure)
    local = centroid(windows, 0.0, background=0.0, config=config)
    out[known] = local + peaks - half
    return out[:, 0], out[:, 1], flux
