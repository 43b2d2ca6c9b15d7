"""Trajectory fits: the paper's least-squares line fit (Eq. 13-14) and a trajectory-constrained
PSF fit that goes beyond it.

The paper fits X_i and Y_i of the per-frame centres of mass (Eq. 12) against the frame times
with two straight lines. Its x accuracy improves because the track sweeps across pixel phases,
but y keeps one sub-pixel phase for the whole sequence, so the pixel-phase bias of the centre of
mass on a 0.3 px PSF stays in y (Fig. 15). :func:`fit_track_psf` instead fits one
pixel-integrated Gaussian moving on a straight line to all frames at once: it models the pixel
integration (and the drift during the exposure), so it has no pixel-phase bias, and it weights
every pixel by the information it carries.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.linalg.lapack import dposv
from scipy.optimize import least_squares

from giirs import instrument
from giirs.geometry import pixel_edges, pixel_index
from giirs.noise_stats import region_level_varies
from giirs.psf import profile_and_derivative
from giirs.result import TrajectoryFit
from giirs.robust import MAD_TO_SIGMA, median

__all__ = ["LineFit", "fit_track_lsf", "PsfFitConfig", "PsfTrackFit", "fit_track_psf",
           "FIT_ROW_MARGIN_PX", "MIN_LINE_FRAMES"]

#: Fewest frames a line fit (Eq. 13-14) is made from: two points always lie on a line.
MIN_LINE_FRAMES = 3
#: The PSF fit's rows reach this many pixels further along x than ``half_width``: the spot is
#: smeared along x by the drift during the exposure.
FIT_ROW_MARGIN_PX = 1
#: Smallest per-pixel noise the PSF fit scales its residuals by, counts.
MIN_NOISE_SIGMA = 1e-6
#: A frame is dropped only if its reduced chi-square is also this many times the median
#: frame's (``PsfFitConfig.outlier_chi2``): a model that is a little off everywhere drops none.
OUTLIER_OVER_MEDIAN = 4.0
#: Frames that must be left after dropping the outliers, else none is dropped.
MIN_FIT_FRAMES = 6
#: Parameter steps below this (pixels, pixels per second) end the Gauss-Newton iterations
#: whatever the standard errors.
MIN_STEP = 1e-6
#: Times a Gauss-Newton step is halved before the direction is given up.
MAX_HALVINGS = 6
#: Relative rise of the sum of squares a step may cause and still count as descent (rounding).
SS_RISE_TOLERANCE = 1e-12
#: Relative condition number below which the Gram matrix's singular values are dropped.
GRAM_RCOND = 1e-10
#: Tolerances of the Levenberg-Marquardt fallback on the cost and on the parameters.
LM_FTOL, LM_XTOL = 1e-6, 1e-7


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


@dataclasses.dataclass(frozen=True)
class PsfFitConfig:
    """Parameters of the trajectory-constrained PSF fit.

    Attributes
    ----------
    sigma_psf : float
        Gaussian PSF standard deviation, pixels (0.3 for GIIRS, Section IV-A).
    exposure : float or None
        Exposure time, seconds; the spot drifts vx * exposure along x during it. None: the
        whole frame period 1 / f (the pipeline takes f from the sequence; a direct call uses
        the GIIRS 3 Hz).
    half_width : int
        The fitted region spans the track +- half_width pixels (plus one pixel along x).
    fit_background : bool or "auto"
        Fit one background offset per frame on top of the fixed per-pixel background (robust to
        stray light that changes during the sequence). ``"auto"`` does so only when the frame
        levels of the fitted region vary by more than their noise allows.
    outlier_chi2 : float
        A frame whose reduced chi-square exceeds this (and 4 times the median frame) is
        dropped and the fit repeated (cosmic ray on the spot, a neighbour crossing).
    max_nfev : int
        Cap on model evaluations of the optimiser.
    step_tolerance : float
        The Gauss-Newton iterations stop once every parameter's step is below this fraction
        of its standard error (or below ``MIN_STEP``): what is left of the error is then
        a few per cent of that fraction, nothing against the noise.
    """

    sigma_psf: float = instrument.PSF_SIGMA_PX
    exposure: float | None = None
    half_width: int = 2
    fit_background: bool | str = "auto"
    outlier_chi2: float = 6.0
    max_nfev: int = 100
    step_tolerance: float = 0.05


@dataclasses.dataclass(frozen=True)
class PsfTrackFit(TrajectoryFit):
    """Result of :func:`fit_track_psf`.

    Attributes
    ----------
    x0, vx, y0, vy, t_ref : float
        Trajectory, pixels, pixels per second, seconds.
    covariance : ndarray, shape (4, 4)
        Covariance of (x0, vx, y0, vy) from the Jacobian and the noise level.
    amplitudes : ndarray, shape (C,)
        Fitted spot energy of each frame, counts (NaN for dropped frames).
    backgrounds : ndarray, shape (C,)
        Fitted background offset of each frame about the sequence mean, counts per pixel.
    frames_used : ndarray of bool, shape (C,)
    chi2_frames : ndarray, shape (C,)
        Reduced chi-square of each frame in the fitted region.
    success : bool
    nfev : int
    message : str
        How the optimiser ended when not by its Gauss-Newton steps, and a singular covariance
        ("" when neither happened).
    """

    covariance: np.ndarray
    amplitudes: np.ndarray
    backgrounds: np.ndarray
    frames_used: np.ndarray
    chi2_frames: np.ndarray
    success: bool
    nfev: int
    message: str = ""

    @property
    def flux(self) -> float:
        """Median per-frame spot energy, counts."""
        used = self.amplitudes[self.frames_used]
        return median(used) if used.size else float("nan")


def fit_track_psf(
    cube: np.ndarray,
    times: np.ndarray,
    init: LineFit,
    *,
    origin: tuple[int, int] = (0, 0),
    noise_sigma: float = 1.0,
    config: PsfFitConfig = PsfFitConfig(),
    frames_mask: np.ndarray | None = None,
    saturation: float | None = None,
    y_limits: tuple[float, float] | None = None,
) -> PsfTrackFit:
    """Fit one pixel-integrated Gaussian moving on a straight line to all raw frames at once.

    Model of pixel p in frame i::

        I_i(p) = B(p) + A_i P_p(x_i, y_i) + b_i + noise,
        x_i = x0 + vx (t_i - t_ref),  y_i = y0 + vy (t_i - t_ref)

    with P the pixel-integrated Gaussian smeared by the drift ``vx * exposure`` (giirs.psf),
    B the fixed noise of each pixel (constant over the sequence, unknown), A_i the spot energy
    and b_i a background offset of each frame. For a trial trajectory the maximum-likelihood
    B(p) is the temporal mean of I - model, so B drops out by fitting the temporally centred
    data I_i - mean_k I_k (the Eq. 1 residual) with the centred model; A and b then enter
    linearly and are solved exactly (variable projection), and the four trajectory parameters
    are found by Gauss-Newton iterations with Kaufman's Jacobian (``scipy.optimize.least_squares``
    takes over if they do not converge). Unlike a fit to Eq. 4/5 frames, this model is exact:
    the masks of Eq. 4 contain the star's energy from the frames beyond N^s, which would bias
    a plain PSF fit by a few thousandths of a pixel at high SNR.

    Parameters
    ----------
    cube : ndarray, shape (C, h, w)
        RAW frames (counts), the full frames or a region of interest around the track.
    times : ndarray, shape (C,)
        Frame (mid-exposure) times, seconds.
    init : LineFit
        Starting trajectory, e.g. the centre-of-mass line fit; also fixes t_ref.
    origin : (int, int)
        Detector (x, y) of ``cube[:, 0, 0]``.
    noise_sigma : float
        Per-pixel noise standard deviation, counts; scales the covariance and chi-square.
    config : PsfFitConfig
    frames_mask : ndarray of bool, shape (C,), optional
        Frames allowed in the fit (default all).
    saturation : float, optional
        Pixels that reach this in any frame are left out.
    y_limits : (float, float), optional
        Keep the fitted columns strictly between these y values: a neighbouring star's track
        (closer than the region's half-width) stays out of the fit.

    Returns
    -------
    PsfTrackFit
    """
    times = np.asarray(times, dtype=float)
    n = cube.shape[0]
    x_init, y_init = init.at(times)
    hw = config.half_width
    reach_x = hw + FIT_ROW_MARGIN_PX
    r0 = max(pixel_index(float(np.min(x_init))) - reach_x, origin[0])
    r1 = min(pixel_index(float(np.max(x_init))) + reach_x + 1, origin[0] + cube.shape[1])
    yc = pixel_index(float(np.mean(y_init)))
    c0 = max(yc - hw, origin[1])
    c1 = min(yc + hw + 1, origin[1] + cube.shape[2])
    if y_limits is not None:
        if np.isfinite(y_limits[0]):
            c0 = max(c0, int(np.floor(y_limits[0])) + 1)
        if np.isfinite(y_limits[1]):
            c1 = min(c1, int(np.ceil(y_limits[1])))
        if c1 - c0 < 2:
            raise ValueError(f"columns {c0}..{c1 - 1} leave no room for the fit")
    region = cube[:, r0 - origin[0] : r1 - origin[0], c0 - origin[1] : c1 - origin[1]]
    use = np.ones(n, bool) if frames_mask is None else np.asarray(frames_mask, bool).copy()
    pixels = np.ones(region.shape[1:], bool)
    if saturation is not None:
        pixels &= ~(region >= saturation).any(axis=0)
    region = region.astype(float)
    noise_sigma = max(float(noise_sigma), MIN_NOISE_SIGMA)
    if config.exposure is None:
        config = dataclasses.replace(config, exposure=1.0 / instrument.FRAME_RATE_HZ)
    if config.fit_background == "auto":
        config = dataclasses.replace(
            config, fit_background=region_level_varies(region, pixels, use, noise_sigma))
    model = _TrackModel(region, pixels, r0, c0, times - init.t_ref, config, noise_sigma)
    p = np.array([init.x0, init.vx, init.y0, init.vy], dtype=float)
    nfev, success = 0, False
    for attempt in range(2):  # the fit, and once more without its outlier frames
        model.select(use)
        p, p_eval, jac, n_eval, success, message = _gauss_newton(model, p, config)
        nfev += n_eval
        # Drop frames the model cannot explain (impulse hit, crossing neighbour) and refit once.
        chi2 = model.frame_chi2(p_eval)
        med = median(chi2[use]) if use.any() else np.inf
        bad = use & (chi2 > config.outlier_chi2) & (chi2 > OUTLIER_OVER_MEDIAN * med)
        if attempt or not bad.any() or (use & ~bad).sum() < MIN_FIT_FRAMES:
            break
        use = use & ~bad
    r, _, _, _, _, u = model._residual_matrix(p_eval)
    n_used = int(use.sum())
    amp = np.full(n, np.nan)
    bkg = np.full(n, np.nan)
    amp[use] = u[:n_used]
    bkg[use] = u[n_used:] if config.fit_background else 0.0
    n_lin = (2 if config.fit_background else 1) * n_used
    dof = max(n_used * model.k_used - 4 - n_lin - model.k_used, 1)
    scale = max(float(np.einsum("ik,ik->", r, r)) / dof, 1.0)
    try:
        cov = np.linalg.inv(jac.T @ jac) * scale
    except np.linalg.LinAlgError:
        cov = np.full((4, 4), np.nan)
        message = "; ".join(filter(None, [message, "singular Jacobian: no covariance"]))
    x0, vx, y0, vy = (float(v) for v in p)
    return PsfTrackFit(x0, vx, y0, vy, init.t_ref, cov, amp, bkg, use, chi2, success, int(nfev),
                       message)


def _solve(gram: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve the normal equations; a frame whose model vanishes (spot off the region) makes
    the Gram matrix singular, and then the minimum-norm least-squares solution is taken."""
    # Cholesky (LAPACK dposv): the Gram matrix is symmetric positive definite unless singular,
    # and the bare LAPACK call spares np.linalg.solve's checks, which dominate at 24 x 24.
    _, solution, info = dposv(gram, rhs)
    if info == 0:
        return solution
    return np.linalg.lstsq(gram, rhs, rcond=GRAM_RCOND)[0]


class _TrackModel:
    """Centred data, model, variable-projection residuals and Jacobian of :func:`fit_track_psf`.

    The region is flattened to K pixels (left-out pixels carry zero weight); ``select`` fixes
    the frames in the fit and centres the data over them. The linear parameters
    u = (A_1..A_n[, b_1..b_n]) of the n selected frames solve G u = X^T D with
    G = X^T (I - J/n) X, X the per-frame design (P_i[, 1]) and J/n the temporal mean. The
    Gram matrix is built from its blocks (diagonal per frame minus the temporal-mean term),
    never from the (2n x K) design, because this is the hot loop of the pipeline.
    """

    def __init__(self, region, pixels, r0, c0, tt, config: PsfFitConfig, noise):
        n, n_r, n_c = region.shape
        self.weight = None if pixels.all() else pixels.ravel().astype(float)
        self.k_used = int(pixels.sum())
        raw = region.reshape(n, -1)
        self.raw = raw if self.weight is None else raw * self.weight
        self.bounds_r = pixel_edges(r0, n_r)
        self.bounds_c = pixel_edges(c0, n_c)
        self.tt_all, self.config, self.noise = tt, config, noise
        self.background = bool(config.fit_background)
        self._cache: tuple | None = None

    def select(self, frames: np.ndarray) -> None:
        self.frames = frames
        self.tt = self.tt_all[frames]
        data = self.raw[frames]
        self.data = data - data.mean(axis=0)
        self._cache = None

    def profiles(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Model P (n, K) of the selected frames and its derivatives along x and y."""
        x0, vx, y0, vy = p
        sig = self.config.sigma_psf
        # the track (giirs.result.track_positions) on the times from t_ref, written out: this
        # is the hot loop, and tt is computed once
        xc = (x0 + vx * self.tt)[:, None]
        yc = (y0 + vy * self.tt)[:, None]
        px, dpx = profile_and_derivative(xc, vx * self.config.exposure, self.bounds_r, sig)
        py, dpy = profile_and_derivative(yc, 0.0, self.bounds_c, sig)
        n = px.shape[0]
        shape = (n, -1)
        model = (px[:, :, None] * py[:, None, :]).reshape(shape)
        dx = (dpx[:, :, None] * py[:, None, :]).reshape(shape)
        dy = (px[:, :, None] * dpy[:, None, :]).reshape(shape)
        if self.weight is not None:
            model *= self.weight
            dx *= self.weight
            dy *= self.weight
        return model, dx, dy

    def _gram(self, model: np.ndarray) -> np.ndarray:
        n = model.shape[0]
        sums = model.sum(axis=1)
        if not self.background:
            gram = model @ model.T
            gram *= -1.0 / n
            gram.flat[:: n + 1] += np.einsum("ik,ik->i", model, model)
            return gram
        k = float(self.k_used)
        gram = np.empty((2 * n, 2 * n))
        gram[:n, :n] = model @ model.T
        gram[:n, n:] = sums[:, None]  # <P_i, 1>
        gram[n:, :n] = sums[None, :]
        gram[n:, n:] = k
        gram *= -1.0 / n
        idx = np.arange(n)
        gram[idx, idx] += np.einsum("ik,ik->i", model, model)
        gram[idx, idx + n] += sums
        gram[idx + n, idx] += sums
        gram[idx + n, idx + n] += k
        # A common offset of all b_i is absorbed by B(p): pin it with sum(b) = 0.
        gram[n:, n:] += 1.0 / n
        return gram

    def _xt(self, model: np.ndarray, target: np.ndarray) -> np.ndarray:
        """X^T target for target of shape (..., n, K)."""
        a = np.einsum("ik,...ik->...i", model, target)
        if not self.background:
            return a
        return np.concatenate([a, target.sum(axis=-1)], axis=-1)

    def _expand(self, model: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Centred X u for u of shape (..., 2n) or (..., n)."""
        n = model.shape[0]
        out = u[..., :n, None] * model
        if self.background:
            ones = 1.0 if self.weight is None else self.weight
            out += u[..., n:, None] * ones
        out -= out.sum(axis=-2, keepdims=True) * (1.0 / n)
        return out

    def _residual_matrix(self, p: np.ndarray) -> tuple[np.ndarray, ...]:
        # Residuals and Jacobian are asked for at the same point: compute the model once.
        key = p.tobytes()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        model, dx, dy = self.profiles(p)
        gram = self._gram(model)
        u = _solve(gram, self._xt(model, self.data))
        r = self.data - self._expand(model, u)
        r *= 1.0 / self.noise
        out = (r, model, dx, dy, gram, u)
        self._cache = (key, out)
        return out

    def residuals(self, p: np.ndarray) -> np.ndarray:
        return self._residual_matrix(p)[0].ravel()

    def jacobian(self, p: np.ndarray) -> np.ndarray:
        """Kaufman's variable-projection Jacobian: the derivative of the centred model with the
        linear parameters held, projected off the span of the centred design."""
        _, model, dx, dy, gram, u = self._residual_matrix(p)
        n = model.shape[0]
        amp = u[:n, None]
        g = np.empty((4,) + dx.shape)
        np.multiply(amp, dx, out=g[0])
        np.multiply(self.tt[:, None], g[0], out=g[1])
        np.multiply(amp, dy, out=g[2])
        np.multiply(self.tt[:, None], g[2], out=g[3])
        g -= g.sum(axis=1, keepdims=True) * (1.0 / n)
        w = _solve(gram, self._xt(model, g).T).T  # (4, n[, 2n])
        g -= self._expand(model, w)
        g *= -1.0 / self.noise
        return g.reshape(4, -1).T

    def frame_chi2(self, p: np.ndarray) -> np.ndarray:
        """Reduced chi-square of every frame (NaN for frames not selected)."""
        r = self._residual_matrix(p)[0]
        out = np.full(self.tt_all.shape, np.nan)
        out[self.frames] = np.einsum("ik,ik->i", r, r) / max(self.k_used, 1)
        return out


#: Parameter scales (x0, vx, y0, vy) of the optimiser: pixels and pixels per second.
_PARAM_SCALE = np.array([0.1, 0.05, 0.1, 0.05])


def _gauss_newton(model: _TrackModel, p: np.ndarray, config: PsfFitConfig
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, bool, str]:
    """Minimise the variable-projection residuals over the four trajectory parameters.

    Plain Gauss-Newton steps (halved while they raise the sum of squares) from a seed that is
    already within a fraction of a pixel take 2-4 evaluations of residuals and Jacobian on the
    simulator's tracks, fewer than ``least_squares(method="lm")`` needs from the same seed.
    The stopping rule is statistical (``config.step_tolerance``); MINPACK's Levenberg-Marquardt
    (``least_squares(method="lm")``) takes over when the steps fail, e.g. from a poor seed.

    Returns
    -------
    p : ndarray, shape (4,)
        The solution.
    p_eval : ndarray, shape (4,)
        The last point where the model was evaluated: p without its final step, which is a
        small fraction of the standard errors. Amplitudes, chi-square and covariance are taken
        there rather than paying one more evaluation.
    jac : ndarray, shape (M, 4)
        Jacobian at ``p_eval``.
    nfev : int
        Model evaluations.
    success : bool
    message : str
        Why the Gauss-Newton steps gave way to Levenberg-Marquardt and how that ended ("" when
        the steps converged).
    """
    r = model.residuals(p)
    ss = float(r @ r)
    nfev = 1
    why = "Gauss-Newton: out of evaluations"
    while nfev < config.max_nfev:
        jac = model.jacobian(p)
        try:
            inverse = np.linalg.inv(jac.T @ jac)
        except np.linalg.LinAlgError:
            why = "Gauss-Newton: singular normal matrix"
            break
        step = -(inverse @ (jac.T @ r))
        std = np.sqrt(np.abs(np.diag(inverse)))
        if np.all(np.abs(step) <= np.maximum(config.step_tolerance * std, MIN_STEP)):
            return p + step, p, jac, nfev, True, ""
        for _ in range(MAX_HALVINGS):
            trial = p + step
            r_new = model.residuals(trial)
            nfev += 1
            ss_new = float(r_new @ r_new)
            if ss_new <= ss * (1.0 + SS_RISE_TOLERANCE):
                break
            step *= 0.5
        else:
            why = "Gauss-Newton: no descent"
            break  # no descent along the Gauss-Newton direction
        p, r, ss = trial, r_new, ss_new
    res = least_squares(model.residuals, p, jac=model.jacobian, method="lm",
                        max_nfev=config.max_nfev, ftol=LM_FTOL, xtol=LM_XTOL,
                        x_scale=_PARAM_SCALE)
    return (res.x, res.x, res.jac, nfev + int(res.nfev), bool(res.success),
            f"{why}; Levenberg-Marquardt: {res.message}")
