"""Trajectory fits: the paper's least-squares line fit (Eq. 13-14, ``giirs.line_fit``,
re-exported here) and a trajectory-constrained PSF fit that goes beyond it.

The paper fits X_i and Y_i of the per-frame centres of mass (Eq. 12) against the frame times
with two straight lines. Its x accuracy improves because the track sweeps across pixel phases,
but y keeps one sub-pixel phase for the whole sequence, so the pixel-phase bias of the centre of
mass on a 0.3 px PSF stays in y (Fig. 15). :func:`fit_track_psf` instead fits one
pixel-integrated Gaussian moving on a straight line to all frames at once: it models the pixel
integration (and the drift during the exposure), so it has no pixel-phase bias, and it weights
every pixel by the information it carries. Its numerical core is ``giirs.track_model``, the
tests of its residuals ``giirs.misfit``; the PSF width is estimated with the trajectory
(docs/psf.md).
"""

from __future__ import annotations

import dataclasses
import math
from collections import namedtuple
from collections.abc import Mapping

import numpy as np

from giirs import instrument
from giirs.epsf import HeldPsf
from giirs.geometry import pixel_index
from giirs.line_fit import MIN_LINE_FRAMES, LineFit, fit_track_lsf
from giirs.misfit import MISFIT_P_VALUE, noise_test, solve_width_block, width_score, width_z2
from giirs.noise_stats import region_level_varies
from giirs.result import TrajectoryFit
from giirs.robust import median
from giirs.track_model import PSF_MODES, TrackModel, psf_parameter_count
from giirs.track_solver import gauss_newton, step_tolerance

__all__ = ["LineFit", "fit_track_lsf", "PsfFitConfig", "PsfTrackFit", "fit_track_psf",
           "track_model", "FIT_ROW_MARGIN_PX", "MIN_LINE_FRAMES", "MISFIT_P_VALUE",
           "WIDTH_TEST_CHI2", "PSF_MODES"]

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
#: Default ``PsfFitConfig.width_test_chi2``: the estimated width replaces the configured one
#: when they differ by more than two standard errors (Wald statistic 4, between Akaike's 2 and
#: the Bayesian criterion's ln(K) ~ 7.6). At the right 0.3 px the width stays held in 95 % of
#: fits (the PSF-as-nuisance cost, up to 1.18x in eps_o, is not paid); a width off by a sixth
#: is estimated wherever it matters (docs/psf.md).
WIDTH_TEST_CHI2 = 4.0
#: Default ``PsfFitConfig.halo_test_chi2``: a single-width fit whose residuals doubt it
#: (``p_chi2`` < ``HALO_TRY_P_VALUE``) is refitted with a core + halo; the two more parameters
#: stay when they lower the chi-square by more than 2 ln(2000) ~ 15 (the Bayesian criterion for
#: the ~2000 pixel values of a fit).
HALO_TEST_CHI2 = 15.0
#: The core + halo is tried when the single width's chi-square test gives a p-value below
#: this: over ~2000 pixel values that test has little power against this one alternative, so a
#: gate at MISFIT_P_VALUE missed most core + halo PSFs that the refit would have caught. It is
#: tried in 13 of 102 of the simulator's sequences (Gaussian PSF), at the cost of a trial
#: (HALO_TRIAL_EVALUATIONS), and HALO_TEST_CHI2 still decides.
HALO_TRY_P_VALUE = 0.05
#: The core + halo's first evaluations, after which an attempt that has not lowered the
#: chi-square by half of HALO_TEST_CHI2 is given up: on the simulator's Gaussian stars the
#: attempts had saved at most 4.9 by then and 6.4 at the end, after up to 32 evaluations; on
#: Moffat stars they had saved more than 37 after two (docs/psf.md).
HALO_TRIAL_EVALUATIONS = 6


@dataclasses.dataclass(frozen=True)
class PsfFitConfig:
    """Parameters of the trajectory-constrained PSF fit.

    Attributes
    ----------
    sigma_psf : float
        Gaussian PSF standard deviation, pixels (0.3 for GIIRS, Section IV-A): the width held
        fixed (``psf_mode="fixed"``), else the start of the estimate and the prior's centre.
    psf_mode : {"fixed", "estimate", "estimate_xy"}
        ``"estimate"`` (default): one circular width fitted jointly with the trajectory;
        ``"estimate_xy"``: separate x and y widths; ``"fixed"``: the widths held (docs/psf.md).
    sigma_y_psf : float or None
        A y width different from ``sigma_psf`` (an elliptical PSF from a calibration), pixels.
    sigma_prior_px : float or None
        Standard deviation of a Gaussian prior on the estimated widths about their configured
        values, pixels (None: no prior).
    width_test_chi2 : float or None
        The estimated width is kept only when its Wald statistic against ``sigma_psf`` (the
        chi-square it saves) exceeds this; else the fit is redone with the width held
        (model choice, docs/psf.md). Default ``WIDTH_TEST_CHI2``; None keeps the estimate
        always.
    halo_test_chi2 : float or None
        With ``psf_mode="estimate"``: a fit whose chi-square test gives p below
        ``HALO_TRY_P_VALUE`` is redone with a core + halo model (``"core_halo"``), kept when
        the chi-square drops by more than this
        (default ``HALO_TEST_CHI2``; None: never).
    halo_sigma_px, halo_weight : float or None, float
        A halo held with the width (``psf_mode="fixed"``, from a core + halo calibration): the
        PSF is (1 - halo_weight) G(sigma_psf) + halo_weight G(halo_sigma_px).
    epsf : giirs.epsf.HeldPsf or None
        A PSF held by its effective PSF in place of the Gaussian (``psf_mode="fixed"``, from
        a tilted or radial calibration): pixel integration and the drift smear are inside it,
        so ``exposure`` does not enter; ``sigma_psf`` is then only the y width the fit's seed
        is corrected for.
    shot_noise_gain : float or None
        Detector gain, electrons per count: the misfit test's noise variance of a pixel is then
        noise_sigma^2 + (star counts) / gain. None: no shot noise of the star (the simulator's
        case; its background shot noise is in the measured noise_sigma).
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
    psf_mode: str = "estimate"
    sigma_y_psf: float | None = None
    sigma_prior_px: float | None = None
    width_test_chi2: float | None = WIDTH_TEST_CHI2
    halo_test_chi2: float | None = HALO_TEST_CHI2
    halo_sigma_px: float | None = None
    halo_weight: float = 0.0
    epsf: HeldPsf | None = None
    shot_noise_gain: float | None = None
    exposure: float | None = None
    half_width: int = 2
    fit_background: bool | str = "auto"
    outlier_chi2: float = 6.0
    max_nfev: int = 100
    step_tolerance: float = 0.05

    def __post_init__(self) -> None:
        psf_parameter_count(self.psf_mode)  # raises for an unknown mode
        for name in ("sigma_psf", "sigma_y_psf", "sigma_prior_px"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, int | float) and value > 0):
                raise ValueError(f"{name} must be a positive number of pixels, got {value!r}")
        if self.epsf is not None:
            if isinstance(self.epsf, Mapping):  # from a configuration's JSON form
                object.__setattr__(self, "epsf", HeldPsf.from_dict(self.epsf))
            if not isinstance(self.epsf, HeldPsf):
                raise ValueError(f"epsf must be a HeldPsf, got {type(self.epsf).__name__}")
            if self.psf_mode != "fixed":
                raise ValueError(f"an effective PSF is held: psf_mode must be 'fixed', "
                                 f"got {self.psf_mode!r}")


@dataclasses.dataclass(frozen=True)
class PsfTrackFit(TrajectoryFit):
    """Result of :func:`fit_track_psf`.

    Attributes
    ----------
    x0, vx, y0, vy, t_ref : float
        Trajectory, pixels, pixels per second, seconds.
    covariance : ndarray, shape (4, 4)
        Covariance of (x0, vx, y0, vy) from the Jacobian and the noise level, scaled by the
        reduced chi-square when that exceeds 1 (the residuals say the noise is larger), and
        with the estimated PSF widths marginalised.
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
    psf_mode : str
    psf_sigma : (float, float)
        PSF widths (sigma_x, sigma_y) of the fit, pixels (estimated or as held).
    psf_sigma_err : (float, float)
        Their standard errors, pixels (NaN for a width held fixed).
    chi2, dof : float, int
        Chi-square of the pixel residuals of the frames used, and its degrees of freedom.
    p_value : float
        Probability of a misfit statistic at least this large if the model and noise are right
        (see ``MISFIT_P_VALUE``).
    p_chi2, p_width : float
        The two tests' own p-values (``p_width`` NaN when the width was estimated).
    psf_halo : (float, float)
        Halo width (px) and energy fraction of a core + halo PSF (NaN for a Gaussian).
    halo_shape : (ndarray, ndarray) or None
        A fitted core + halo's (log core width, log halo width, logit fraction) and their
        covariance, what a calibration pools (giirs.psf_calibration).
    psf_covariance : ndarray, shape (2, 2)
        Covariance of the estimated (sigma_x, sigma_y), pixels^2 (NaN where held); what a
        calibration over many sequences weights each fit's widths by (giirs.psf_calibration).
    psf_model : str
        ``"epsf"`` for a fit with an effective PSF held, else "" (the model follows from the
        halo: ``"gaussian"`` or ``"core_halo"``).
    """

    covariance: np.ndarray
    amplitudes: np.ndarray
    backgrounds: np.ndarray
    frames_used: np.ndarray
    chi2_frames: np.ndarray
    success: bool
    nfev: int
    message: str = ""
    psf_mode: str = "fixed"
    psf_sigma: tuple[float, float] = (instrument.PSF_SIGMA_PX, instrument.PSF_SIGMA_PX)
    psf_sigma_err: tuple[float, float] = (float("nan"), float("nan"))
    chi2: float = float("nan")
    dof: int = 0
    p_value: float = float("nan")
    psf_covariance: np.ndarray = dataclasses.field(
        default_factory=lambda: np.full((2, 2), np.nan))
    p_chi2: float = float("nan")
    p_width: float = float("nan")
    psf_halo: tuple[float, float] = (float("nan"), float("nan"))
    halo_shape: tuple[np.ndarray, np.ndarray] | None = None
    psf_model: str = ""

    @property
    def misfit(self) -> bool:
        """The residuals reject the PSF model (p-value below ``MISFIT_P_VALUE``)."""
        return bool(self.p_value < MISFIT_P_VALUE)

    @property
    def position_sigma(self) -> np.ndarray:
        """Standard errors of (x0, vx, y0, vy) from :attr:`covariance`."""
        return np.sqrt(np.maximum(np.diag(self.covariance), 0.0))

    def trust_record(self) -> dict:
        """The result-record keys that say how far to trust this fit (docs/results.md):
        ``psf`` (the widths and their errors), ``position_sigma`` (standard errors of the
        trajectory, residual-scaled) and ``misfit`` (the chi-square test of the residuals)."""
        def num(v: float) -> float | None:  # (math.isfinite: np.isfinite's ufunc call on a
            return float(v) if math.isfinite(v) else None  # scalar costs 10 x more)

        err = self.position_sigma
        halo = {} if not np.isfinite(self.psf_halo[0]) else {
            "halo_sigma": num(self.psf_halo[0]), "halo_weight": num(self.psf_halo[1])}
        if self.halo_shape is not None:
            halo["shape"] = {"params": [num(v) for v in self.halo_shape[0]],
                             "covariance": [[num(v) for v in row] for row in self.halo_shape[1]]}
        return {
            "psf": {"model": self.psf_model or ("core_halo" if halo else "gaussian"),
                    "mode": self.psf_mode, **halo,
                    "sigma": num(self.psf_sigma[0]), "sigma_y": num(self.psf_sigma[1]),
                    "sigma_err": num(self.psf_sigma_err[0]),
                    "sigma_y_err": num(self.psf_sigma_err[1]),
                    "covariance": [[num(v) for v in row] for row in self.psf_covariance]},
            "position_sigma": {k: num(v) for k, v in zip(("x0", "vx", "y0", "vy"), err,
                                                         strict=True)},
            "misfit": {"chi2": num(self.chi2), "dof": int(self.dof),
                       "p_chi2": num(self.p_chi2), "p_width": num(self.p_width),
                       "p_value": num(self.p_value), "flagged": self.misfit,
                       "threshold": MISFIT_P_VALUE},
        }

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
    """Fit one pixel-integrated Gaussian moving on a straight line to all raw frames at once,
    with its width fitted too unless ``config.psf_mode`` is ``"fixed"``.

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
    takes over if they do not converge); ``giirs.track_model`` holds that core. The PSF width
    (``config.psf_mode``) is one more non-linear parameter. Unlike a fit to Eq. 4/5 frames,
    this model is exact: the masks of Eq. 4 contain the star's energy from the frames beyond
    N^s, which would bias a plain PSF fit by a few thousandths of a pixel at high SNR.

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
    model, use, config, box = track_model(cube, times, init, origin=origin,
                                          noise_sigma=noise_sigma, config=config,
                                          frames_mask=frames_mask, saturation=saturation,
                                          y_limits=y_limits)
    n = cube.shape[0]
    noise_sigma = model.noise
    pval = noise_test(cube, origin, box, use, noise_sigma)
    fit = _fit(model, model.initial([init.x0, init.vx, init.y0, init.vy]), use, config)
    p_width = float("nan")
    if model.n_psf and not model.halo and config.width_test_chi2 is not None:
        # Keep the estimated width only if the data ask for it: the Wald statistic of the
        # width(s) against the configured ones stands for the chi-square they save (docs/psf.md)
        z2 = width_z2(fit.p, fit.covariance, model)
        if z2 < config.width_test_chi2:
            fixed = dataclasses.replace(config, psf_mode="fixed")
            held = model.variant(fixed)
            refit = _fit(held, held_start(fit.p, fit.covariance, model), fit.use, fixed,
                         refit_outliers=False)
            fit = refit._replace(nfev=fit.nfev + refit.nfev)
            # the Wald statistic is the held width's test already (asymptotically the score's)
            p_width = pval(z2, model.n_psf)
            model = held
    fit = _settled(model, fit, config)
    if (model.n_psf == 0 and model.held_halo is None and model.epsf is None
            and not np.isfinite(p_width)):
        # a width held as configured (psf_mode "fixed"): its score test
        free = dataclasses.replace(config, psf_mode="estimate")
        p_width = pval(width_score(model.variant(free), fit.p_eval, fit.use,
                                    config.shot_noise_gain), 1)
    result = _assemble(model, fit, init.t_ref, n, config, pval, p_width)
    if (config.psf_mode == "estimate" and config.halo_test_chi2 is not None
            and result.p_chi2 < HALO_TRY_P_VALUE):
        halo_config = dataclasses.replace(config, psf_mode="core_halo",
                                          sigma_psf=float(result.psf_sigma[0]),
                                          sigma_y_psf=None)
        halo_model = model.variant(halo_config)
        try:
            halo_fit = _fit(halo_model, halo_model.initial(fit.p[:4]), fit.use, halo_config,
                            refit_outliers=False, budget=HALO_TRIAL_EVALUATIONS)
            # (the frames' reduced chi-squares, over the same pixels in both models)
            saved = halo_model.k_used * float(np.sum(fit.chi2[fit.use])
                                              - np.sum(halo_fit.chi2[halo_fit.use]))
            if not halo_fit.success and saved > 0.5 * config.halo_test_chi2:
                more = _fit(halo_model, halo_fit.p, fit.use, halo_config, refit_outliers=False)
                halo_fit = more._replace(nfev=more.nfev + halo_fit.nfev)
            halo = None if not halo_fit.success else _assemble(
                halo_model, _settled(halo_model, halo_fit, halo_config), init.t_ref, n,
                halo_config, pval)
        except (ValueError, np.linalg.LinAlgError):  # the single width's fit stands
            halo = None
        if halo is not None:
            shape = halo.psf_halo
            if (halo.success and result.chi2 - halo.chi2 > config.halo_test_chi2
                    and 0.0 < shape[1] < 1.0 and shape[0] > halo.psf_sigma[0]):
                return dataclasses.replace(halo, nfev=halo.nfev + result.nfev)
    return result


def track_model(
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
) -> tuple[TrackModel, np.ndarray, PsfFitConfig, tuple[int, int, int, int]]:
    """The model :func:`fit_track_psf` minimises, on the region it cuts around ``init``
    (parameters as there): also for a calibration that needs the model's Jacobians.

    Returns
    -------
    model : TrackModel
    frames : ndarray of bool
        The frames allowed in the fit.
    config : PsfFitConfig
        ``config`` with ``exposure`` and ``fit_background="auto"`` settled.
    box : (int, int, int, int)
        Detector rows r0..r1 (x) and columns c0..c1 (y) of the region, ends excluded.
    """
    times = np.asarray(times, dtype=float)
    n = cube.shape[0]
    x_init, y_init = init.at(times)
    hw = config.half_width
    reach_x = hw + FIT_ROW_MARGIN_PX
    r0 = max(pixel_index(float(x_init.min())) - reach_x, origin[0])
    r1 = min(pixel_index(float(x_init.max())) + reach_x + 1, origin[0] + cube.shape[1])
    yc = pixel_index(float(y_init.mean()))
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
    settled = {}
    if config.exposure is None:
        settled["exposure"] = 1.0 / instrument.FRAME_RATE_HZ
    if config.fit_background == "auto":
        settled["fit_background"] = region_level_varies(region, pixels, use, noise_sigma)
    if settled:
        config = dataclasses.replace(config, **settled)
    model = TrackModel(region, pixels, r0, c0, times - init.t_ref, config, noise_sigma)
    return model, use, config, (r0, r1, c0, c1)


def held_start(p: np.ndarray, covariance: np.ndarray, model: TrackModel) -> np.ndarray:
    """Where the trajectory moves when the fitted width is set back to the configured one.

    The minimum of the quadratic approximation of the sum of squares about the free fit's
    solution p with the log width(s) held at the configured values: the trajectory shifts by
    -A^-1 b (log sigma_0 - log sigma), A and b the trajectory's and the width's blocks of
    J^T J; with C = (J^T J)^-1 (``covariance``), A^-1 b = -C_tw C_ww^-1 (the inverse of a
    block matrix). Started there, the held fit's Gauss-Newton iterations stop after their
    first Jacobian instead of taking one more step from the free fit's trajectory.
    """
    d = np.log(model.sigma_fixed[: model.n_psf]) - p[4:]
    try:
        return p[:4] + covariance[:4, 4:] @ solve_width_block(covariance, d)
    except np.linalg.LinAlgError:
        return p[:4].copy()


#: One fit: solution, last evaluated point, J^T J there and its inverse (None: singular), how the
#: optimiser ended, the frames' reduced chi-square, the frames used, evaluations.
_Fit = namedtuple("_Fit", "p p_eval normal covariance success message chi2 use nfev")


def _fit(model: TrackModel, p: np.ndarray, use: np.ndarray, config: PsfFitConfig,
         refit_outliers: bool = True, budget: int | None = None) -> _Fit:
    """Gauss-Newton on ``model`` from p over the frames ``use``, and once more without the
    frames it cannot explain (impulse hit, crossing neighbour); with a ``budget``, a trial
    of that many evaluations (``giirs.track_solver.gauss_newton``)."""
    nfev = 0
    for attempt in range(2 if refit_outliers else 1):
        model.select(use)
        p, p_eval, normal, cov, n_eval, success, message = gauss_newton(model, p, config,
                                                                        budget)
        nfev += n_eval
        chi2 = model.frame_chi2(p_eval)
        if not refit_outliers:
            break
        med = median(chi2[use]) if use.any() else np.inf
        bad = use & (chi2 > config.outlier_chi2) & (chi2 > OUTLIER_OVER_MEDIAN * med)
        if attempt or not bad.any() or (use & ~bad).sum() < MIN_FIT_FRAMES:
            break
        use = use & ~bad
    return _Fit(p, p_eval, normal, cov, success, message, chi2, use, nfev)


def _settled(model: TrackModel, fit: _Fit, config: PsfFitConfig) -> _Fit:
    """``fit`` evaluated at its returned trajectory: after a predictive stop
    (``giirs.track_solver``) the last evaluation lies one step before it, and the amplitudes,
    backgrounds, chi-square and score test are the trajectory's own only there (one more
    evaluation when that step exceeds the tolerance; a refit started at its minimum needs
    none)."""
    if fit.covariance is None or fit.p_eval is fit.p:
        return fit
    if np.all(np.abs(fit.p - fit.p_eval) <= step_tolerance(fit.covariance, config)[1]):
        return fit
    chi2 = model.frame_chi2(fit.p)
    return fit._replace(p_eval=fit.p, chi2=chi2, nfev=fit.nfev + 1)


def _assemble(model: TrackModel, fit: _Fit, t_ref: float, n: int, config: PsfFitConfig,
              pval, p_width: float = float("nan")) -> PsfTrackFit:
    p, p_eval, _, cov, success, message, chi2, use, nfev = fit
    r, fitted, _, _, u = model.residual_matrix(p_eval)
    n_used = int(use.sum())
    amp = np.full(n, np.nan)
    bkg = np.full(n, np.nan)
    amp[use] = u[:n_used]
    bkg[use] = u[n_used:] if config.fit_background else 0.0
    n_lin = (2 if config.fit_background else 1) * n_used
    dof = max(n_used * model.k_used - model.n_params - n_lin - model.k_used, 1)
    chi2_total = float(np.einsum("ik,ik->", r, r))
    scale = max(chi2_total / dof, 1.0)
    chi2_test = chi2_total
    if config.shot_noise_gain:
        # the star's own photon noise in each pixel: counts A_i P_ip over the gain
        star = np.clip(u[:n_used, None] * fitted, 0.0, None)
        var = model.noise**2 + star / config.shot_noise_gain
        # a residual about its pixel's temporal mean: v_i (1 - 2/n) + mean_k(v_k) / n
        var = var * (1.0 - 2.0 / n_used) + var.mean(axis=0) / n_used
        chi2_test = float(np.sum(r * r * (model.noise**2 / var)))
    if cov is not None:
        cov_all = cov * scale
    else:
        cov_all = np.full((model.n_params, model.n_params), np.nan)
        message = "; ".join(filter(None, [message, "singular Jacobian: no covariance"]))
    widths = model.widths(p)
    # d sigma = sigma d log(sigma)
    log_err = np.sqrt(np.clip(np.diag(cov_all)[4:], 0.0, None))
    psf_cov = np.full((2, 2), np.nan)
    if model.n_psf == 0:
        errors = (float("nan"), float("nan"))
    elif model.n_psf == 1 or model.halo:
        errors = (widths[0] * float(log_err[0]),) * 2
        psf_cov[:] = errors[0] ** 2
    else:
        errors = (widths[0] * float(log_err[0]), widths[1] * float(log_err[1]))
        psf_cov = cov_all[4:, 4:] * np.outer(widths, widths)
    x0, vx, y0, vy = (float(v) for v in p[:4])
    halo = model.held_halo if model.held_halo is not None else (float("nan"), float("nan"))
    shape = None
    if model.halo:
        halo = model.halo_shape(p)
        shape = (np.array(p[4:7], float), cov_all[4:7, 4:7].copy())
    p_chi2 = pval(chi2_test, dof)
    # the Bonferroni combination with the width's test (MISFIT_P_VALUE)
    p_value = p_chi2
    if np.isfinite(p_width):  # (a NaN p_chi2 leaves the width's)
        p_value = min(1.0, 2.0 * (p_chi2 if p_chi2 <= p_width else p_width))
    return PsfTrackFit(x0, vx, y0, vy, t_ref, cov_all[:4, :4], amp, bkg, use, chi2,
                       success, int(nfev), message, model.config.psf_mode, widths, errors,
                       chi2_test, int(dof), p_value, psf_cov, p_chi2, p_width, psf_halo=halo,
                       halo_shape=shape, psf_model="epsf" if model.epsf is not None else "")
