"""The Gauss-Newton iterations of the trajectory-constrained PSF fit (``giirs.track_model``).

:func:`gauss_newton` minimises a :class:`giirs.track_model.TrackModel`'s variable-projection
residuals over the non-linear parameters (trajectory and PSF widths) from its normal
equations, with MINPACK's Levenberg-Marquardt as the fallback when the steps fail.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg.lapack import dposv
from scipy.optimize import least_squares

if TYPE_CHECKING:
    from giirs.fit import PsfFitConfig
    from giirs.track_model import TrackModel

__all__ = ["gauss_newton", "step_tolerance", "PARAM_SCALE", "MIN_STEP", "MAX_PREDICTED_RATE"]

#: Parameter steps below this (pixels, pixels per second, log width) end the Gauss-Newton
#: iterations whatever the standard errors.
MIN_STEP = 1e-6
#: Times a Gauss-Newton step is halved before the direction is given up.
MAX_HALVINGS = 6
#: Relative rise of the sum of squares a step may cause and still count as descent (rounding).
SS_RISE_TOLERANCE = 1e-12
#: Tolerances of the Levenberg-Marquardt fallback on the cost and on the parameters.
LM_FTOL, LM_XTOL = 1e-6, 1e-7
#: Largest change of log(width) in one Gauss-Newton step: a faint star's first step may point
#: far off, and a factor 1.5 per step still reaches any plausible width in two or three.
MAX_LOG_SIGMA_STEP = 0.4
#: Gauss-Newton converges linearly on a fit with residuals: the ratio of two successive steps
#: (in standard errors) estimates the rate, and the step after the current one is predicted
#: as the current one times rate / (1 - rate) (a geometric series). The prediction is trusted
#: only while the steps shrink at least this fast.
MAX_PREDICTED_RATE = 0.5
#: Parameter scales (x0, vx, y0, vy, log widths or the core + halo's log widths and logit fraction)
PARAM_SCALE = np.array([0.1, 0.05, 0.1, 0.05, 0.1, 0.1, 0.3])


def _inverse_and_step(normal: np.ndarray, grad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(J^T J)^-1 and the Gauss-Newton step -(J^T J)^-1 J^T r in one LAPACK call (Cholesky);
    a normal matrix that is not numerically positive definite goes to np.linalg.inv, which
    raises LinAlgError when it is singular."""
    m = normal.shape[0]
    rhs = np.empty((m, m + 1))
    rhs[:, :m] = np.eye(m)
    np.negative(grad, out=rhs[:, m])
    _, solution, info = dposv(normal, rhs)
    if info == 0:
        return solution[:, :m], solution[:, m]
    inverse = np.linalg.inv(normal)
    return inverse, -(inverse @ grad)


def step_tolerance(inverse: np.ndarray, config: PsfFitConfig) -> tuple[np.ndarray, np.ndarray]:
    """The parameters' standard errors sqrt(diag((J^T J)^-1)) and the step below which each
    has converged: ``config.step_tolerance`` of its standard error, at least ``MIN_STEP``."""
    std = np.sqrt(np.abs(np.diagonal(inverse)))
    return std, np.maximum(config.step_tolerance * std, MIN_STEP)


def gauss_newton(model: TrackModel, p: np.ndarray, config, budget: int | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None, int,
                            bool, str]:
    """Minimise the variable-projection residuals over the non-linear parameters.

    Plain Gauss-Newton steps (halved while they raise the sum of squares) from a seed that is
    already within a fraction of a pixel take 2-4 evaluations of residuals and Jacobian on the
    simulator's tracks, fewer than ``least_squares(method="lm")`` needs from the same seed.
    The steps solve the normal equations of :meth:`TrackModel.normal_equations`, which never
    form the Jacobian itself. The stopping rule is statistical (``config.step_tolerance``): the
    iterations end with a step below the tolerance, or with one after which the next is
    predicted below it from the rate at which the full steps shrink
    (:data:`MAX_PREDICTED_RATE`: on the simulator's tracks the second step is 0.02-0.1 of
    the first, so the evaluation that would only confirm the convergence is spared).
    MINPACK's Levenberg-Marquardt (``least_squares(method="lm")``) takes over when the steps
    fail, e.g. from a poor seed.

    With a ``budget`` (a trial, which the caller continues or gives up on), the steps stop
    after that many evaluations and nothing takes over: an unconverged trial returns its last
    point, no normal matrix, and ``success`` False.

    Returns
    -------
    p : ndarray, shape (n_params,)
        The solution.
    p_eval : ndarray, shape (n_params,)
        The last point where the model was evaluated: p without its final step, which is
        below the tolerance (:func:`step_tolerance`), or under one standard error with the
        step after it predicted below the tolerance. The covariance is taken there; a caller
        that reports the amplitudes and chi-square evaluates the model at p when the final
        step exceeds the tolerance (``giirs.fit``), and a caller that only moves on (a fit
        refitted with the width held) pays nothing.
    normal : ndarray, shape (n_params, n_params)
        J^T J of the noise-scaled residuals at ``p_eval``.
    covariance : ndarray, shape (n_params, n_params), or None
        Its inverse, the covariance of the parameters in units of the noise (None: singular).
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
    last = None  # the last full step's largest part, in standard errors
    limit = config.max_nfev if budget is None else min(budget, config.max_nfev)
    while nfev < limit:
        normal, grad = model.normal_equations(p)
        try:
            inverse, step = _inverse_and_step(normal, grad)
        except np.linalg.LinAlgError:
            why = "Gauss-Newton: singular normal matrix"
            break
        std, tolerance = step_tolerance(inverse, config)
        size = np.abs(step)
        if (size <= tolerance).all():
            return p + step, p, normal, inverse, nfev, True, ""
        scaled = float(np.max(size / np.maximum(std, MIN_STEP)))
        if last is not None and scaled < MAX_PREDICTED_RATE * last:
            # the step after this one is predicted below the tolerance: this one is the last
            rate = scaled / last
            if (size * (rate / (1.0 - rate)) <= tolerance).all():
                return p + step, p, normal, inverse, nfev, True, ""
        last = scaled
        if model.n_psf:  # (np.clip's wrapper costs more than the two ufuncs)
            clipped = np.abs(step[4:]) > MAX_LOG_SIGMA_STEP
            if clipped.any():
                last = None  # not a full step: no rate from it
                np.minimum(np.maximum(step[4:], -MAX_LOG_SIGMA_STEP, out=step[4:]),
                           MAX_LOG_SIGMA_STEP, out=step[4:])
        for halving in range(MAX_HALVINGS):
            trial = p + step
            r_new = model.residuals(trial)
            nfev += 1
            ss_new = float(r_new @ r_new)
            if ss_new <= ss * (1.0 + SS_RISE_TOLERANCE):
                if halving:
                    last = None
                break
            step *= 0.5
        else:
            why = "Gauss-Newton: no descent"
            break  # no descent along the Gauss-Newton direction
        p, r, ss = trial, r_new, ss_new
    if budget is not None:
        return p, p, None, None, nfev, False, why
    res = least_squares(model.residuals, p, jac=model.jacobian, method="lm",
                        max_nfev=config.max_nfev, ftol=LM_FTOL, xtol=LM_XTOL,
                        x_scale=PARAM_SCALE[: model.n_params])
    normal = res.jac.T @ res.jac
    try:
        inverse = np.linalg.inv(normal)
    except np.linalg.LinAlgError:
        inverse = None
    return (res.x, res.x, normal, inverse, nfev + int(res.nfev), bool(res.success),
            f"{why}; Levenberg-Marquardt: {res.message}")
