"""The model the trajectory-constrained PSF fit minimises, and its Gauss-Newton solver.

:func:`giirs.fit.fit_track_psf` fits one pixel-integrated Gaussian moving on a straight line to
all raw frames at once. This module holds its numerical core: the temporally centred data, the
variable-projection residuals (per-frame energies and background offsets solved exactly for
each trial of the non-linear parameters), Kaufman's Jacobian and its normal equations; the
Gauss-Newton iterations that minimise them are ``giirs.track_solver``.

The non-linear parameters are the trajectory (x0, vx, y0, vy) and, when the PSF is estimated
(``PsfFitConfig.psf_mode``), its width: ``"estimate"`` one width (both axes, in their
configured ratio), ``"estimate_xy"`` separate x and y widths. Widths enter as log(sigma), so
that every step keeps them positive; their derivative is the analytic one of
:func:`giirs.psf.profile_derivatives`.
A Gaussian prior on the width (``PsfFitConfig.sigma_prior_px``) enters as one more residual.
"""

from __future__ import annotations

import copy
import math

import numpy as np
from scipy.linalg.lapack import dposv, dpotrs
from scipy.special import expit  # the logistic function, without exp overflow warnings

from giirs.geometry import pixel_edges
from giirs.psf import profile_derivatives, track_profiles

__all__ = ["TrackModel", "psf_parameter_count", "PSF_MODES", "SIGMA_LIMITS_PX"]

#: How the fit treats the PSF: width held at ``sigma_psf``; one circular width fitted with the
#: trajectory; separate x and y widths fitted (the y one weakly, docs/psf.md); a core + halo of
#: two circular Gaussians (core width, halo width, halo fraction: 3 parameters).
PSF_MODES = ("fixed", "estimate", "estimate_xy", "core_halo")
#: Start of the core + halo model: halo width over the core's and the halo's energy fraction
#: (a Moffat of beta 2.5 or an obstructed Airy pattern are fitted best near 2.3-3.5 and 0.3-0.45).
HALO_START_RATIO, HALO_START_WEIGHT = 2.5, 0.3
#: Relative condition number below which the Gram matrix's singular values are dropped.
GRAM_RCOND = 1e-10
#: Range of the fitted widths, pixels: a faint star's y width, weakly tied (docs/psf.md), may
#: otherwise run to zero or infinity; the profiles need 0 < sigma < inf.
SIGMA_LIMITS_PX = (0.03, 5.0)
_LOG_LIMITS = np.log(SIGMA_LIMITS_PX)
_LOG_LIMITS_F = tuple(float(v) for v in _LOG_LIMITS)


def psf_parameter_count(mode: str) -> int:
    """Number of PSF parameters the fit adds to the four of the trajectory."""
    if mode not in PSF_MODES:
        raise ValueError(f"psf_mode must be one of {PSF_MODES}, got {mode!r}")
    return PSF_MODES.index(mode)


class _Projection:
    """What projecting off the centred design's span needs at one evaluation: the Gram matrix
    factorised once (Cholesky, LAPACK dposv/dpotrs; singular when a frame's model vanishes:
    minimum-norm least squares) and, with background offsets, the model's frame sums."""

    __slots__ = ("chol", "gram", "sums")

    def __init__(self, gram: np.ndarray, sums: np.ndarray | None = None) -> None:
        self.gram, self.sums, self.chol = gram, sums, None

    def first(self, rhs: np.ndarray) -> np.ndarray:
        # the bare LAPACK call spares np.linalg.solve's checks, which dominate at 24 x 24
        chol, solution, info = dposv(self.gram, rhs)
        if info == 0:
            self.chol = chol
            return solution
        return self.again(rhs)

    def again(self, rhs: np.ndarray) -> np.ndarray:
        if self.chol is not None:
            return dpotrs(self.chol, rhs)[0]
        return np.linalg.lstsq(self.gram, rhs, rcond=GRAM_RCOND)[0]


class TrackModel:
    """Centred data, model, variable-projection residuals and Jacobian of the PSF fit.

    The region is flattened to K pixels (left-out pixels carry zero weight); ``select`` fixes
    the frames in the fit and centres the data over them. The linear parameters
    u = (A_1..A_n[, b_1..b_n]) of the n selected frames solve G u = X^T D with
    G = X^T (I - J/n) X, X the per-frame design (P_i[, 1]) and J/n the temporal mean. The
    background offsets are eliminated exactly: the per-frame mean over the pixels (H) commutes
    with the temporal centring, so fitting b_i is fitting the amplitudes alone to H D with the
    model H P, and G is the n x n Gram matrix of H P (the b_i follow from the A_i). G is built
    from its blocks (diagonal per frame minus the temporal-mean term), never from the design,
    because this is the hot loop of the pipeline.

    Parameters
    ----------
    region : ndarray, shape (C, h, w)
        Raw counts of the fitted region.
    pixels : ndarray of bool, shape (h, w)
        Pixels in the fit.
    r0, c0 : int
        Detector (x, y) of ``region[:, 0, 0]``.
    tt : ndarray, shape (C,)
        Frame times from t_ref, seconds.
    config : giirs.fit.PsfFitConfig
        ``sigma_psf`` (and ``sigma_y_psf``) give the widths held fixed and the prior's centre.
    noise : float
        Per-pixel noise standard deviation, counts.
    """

    def __init__(self, region, pixels, r0, c0, tt, config, noise):
        n, n_r, n_c = region.shape
        self.weight = None if pixels.all() else pixels.ravel().astype(float)
        self.k_used = int(pixels.sum())
        raw = region.reshape(n, -1)
        self.raw = raw if self.weight is None else raw * self.weight
        self.bounds_r = pixel_edges(r0, n_r)
        self.bounds_c = pixel_edges(c0, n_c)
        self.rows = np.arange(r0, r0 + n_r, dtype=float)  # pixel centres (DESIGN.md section 1)
        self.cols = np.arange(c0, c0 + n_c, dtype=float)
        self.tt_all, self.noise = tt, noise
        self.frames = None
        self._configure(config)

    def _configure(self, config) -> None:
        self.config = config
        self.background = bool(config.fit_background)
        self.n_psf = psf_parameter_count(config.psf_mode)
        self.n_params = 4 + self.n_psf
        sy = config.sigma_y_psf if config.sigma_y_psf is not None else config.sigma_psf
        self.sigma_fixed = (float(config.sigma_psf), float(sy))
        prior = config.sigma_prior_px
        self.halo = config.psf_mode == "core_halo"
        # a core + halo held at calibrated values (psf_mode "fixed" with a halo)
        self.held_halo = (None if self.n_psf or config.halo_sigma_px is None
                          or not config.halo_weight > 0
                          else (float(config.halo_sigma_px), float(config.halo_weight)))
        # an effective PSF held (giirs.epsf): the model is evaluated from it, not the Gaussian
        self.epsf = config.epsf.effective() if config.epsf is not None and self.n_psf == 0 \
            else None
        # a Gaussian: the model and its derivatives are outer products of 1-D profiles
        self.separable = not self.halo and self.held_halo is None and self.epsf is None
        self.prior = (None if prior is None or self.n_psf == 0 or self.halo
                      else 1.0 / float(prior))
        self._cache: tuple | None = None

    def variant(self, config) -> TrackModel:
        """The same region, noise and frame selection under another configuration (the
        held-width refit, the core + halo model, the width's score test): the flattened data
        and their centring are shared, not recomputed."""
        other = copy.copy(self)
        other._configure(config)
        if other.background != self.background and self.frames is not None:
            other.frames = None
            other.select(self.frames)
        return other

    def initial(self, trajectory: np.ndarray) -> np.ndarray:
        """The parameter vector of a trajectory (x0, vx, y0, vy) with the configured widths."""
        log_s = np.log(self.sigma_fixed)
        if self.halo:
            w = HALO_START_WEIGHT
            psf = [log_s[0], log_s[0] + np.log(HALO_START_RATIO), np.log(w / (1.0 - w))]
            return np.concatenate([np.asarray(trajectory, float), psf])
        return np.concatenate([np.asarray(trajectory, float), log_s[: self.n_psf]])

    def halo_shape(self, p: np.ndarray) -> tuple[float, float]:
        """(halo width, halo energy fraction) of the core + halo model at p."""
        return (float(np.exp(np.clip(p[5], *_LOG_LIMITS))),
                float(expit(p[6])))

    def widths(self, p: np.ndarray) -> tuple[float, float]:
        """PSF widths (sigma_x, sigma_y) at the parameters p, pixels."""
        if self.n_psf == 0:
            return self.sigma_fixed
        # clipped in log (math.exp of a run-away log width would overflow)
        lo, hi = _LOG_LIMITS_F
        if self.halo:  # the core's width, circular
            s = math.exp(min(max(p[4], lo), hi))
            return s, s
        if self.n_psf == 1:  # one scale of the configured shape (circular unless sigma_y_psf)
            s = math.exp(min(max(p[4], lo), hi))
            return s, s * self.sigma_fixed[1] / self.sigma_fixed[0]
        return math.exp(min(max(p[4], lo), hi)), math.exp(min(max(p[5], lo), hi))

    def select(self, frames: np.ndarray) -> None:
        """Fit the frames ``frames`` (bool, shape (C,)): centre the data over them."""
        self._cache = None
        if self.frames is not None and np.array_equal(frames, self.frames):
            return
        self.frames = np.array(frames, bool)
        self.tt = self.tt_all[frames]
        data = self.raw[frames]
        data = data - data.mean(axis=0)
        # the frame sums of the centred data, and with background offsets the data without
        # them (H D: each frame's mean over the fitted pixels removed)
        self._data_sums = data.sum(axis=1)
        if self.background:
            ones = 1.0 if self.weight is None else self.weight
            data -= (self._data_sums * (1.0 / max(self.k_used, 1)))[:, None] * ones
        self.data = data

    def profiles(self, p: np.ndarray) -> tuple[np.ndarray, tuple]:
        """Model P (n, K) of the selected frames, and what its derivatives along x, y and the
        log widths are made of: for a Gaussian the 1-D profiles and their derivatives
        (outer products, formed only for the Jacobian), else the derivative arrays."""
        x0, vx, y0, vy = p[:4]
        sx, sy = self.widths(p)
        # the track (giirs.result.track_positions) on the times from t_ref, written out: this
        # is the hot loop, and tt is computed once
        tt = self.tt[:, None]
        xc = x0 + vx * tt
        yc = y0 + vy * tt
        smear = vx * self.config.exposure
        shape = (xc.shape[0], -1)
        if self.epsf is not None:
            model, dx, dy = self.epsf.stamps(xc[:, 0], yc[:, 0], self.rows, self.cols)
            derivs = [dx.reshape(shape), dy.reshape(shape)]
            model = model.reshape(shape)
            if self.weight is not None:
                model *= self.weight
                for d in derivs:
                    d *= self.weight
            return model, tuple(derivs)
        if self.halo:
            return self._core_halo(xc, yc, smear, shape, sx, *self.halo_shape(p))
        if self.held_halo is not None:
            model, derivs = self._core_halo(xc, yc, smear, shape, sx, *self.held_halo)
            return model, tuple(derivs[:2])
        px, dpx, spx, py, dpy, spy = track_profiles(xc, smear, self.bounds_r, sx, yc,
                                                    self.bounds_c, sy, widths=self.n_psf > 0)
        model = (px[:, :, None] * py[:, None, :]).reshape(shape)
        if self.weight is not None:
            model *= self.weight
        return model, (px, dpx, spx, py, dpy, spy, sx, sy)

    def _core_halo(self, xc, yc, smear, shape, s_core: float, s_halo: float, w: float
                   ) -> tuple[np.ndarray, list[np.ndarray]]:
        """Model (1 - w) P(core) + w P(halo) and its derivatives along x, y, log core width,
        log halo width and the logit of w."""
        parts = []
        for weight, s in ((1.0 - w, s_core), (w, s_halo)):
            px, dpx, spx = profile_derivatives(xc, smear, self.bounds_r, s)
            py, dpy, spy = profile_derivatives(yc, 0.0, self.bounds_c, s)
            m = (px[:, :, None] * py[:, None, :]).reshape(shape)
            dx = (dpx[:, :, None] * py[:, None, :]).reshape(shape)
            dy = (px[:, :, None] * dpy[:, None, :]).reshape(shape)
            ds = (s * (spx[:, :, None] * py[:, None, :] + px[:, :, None] * spy[:, None, :])
                  ).reshape(shape)
            parts.append((weight, m, dx, dy, ds))
        (a, m1, dx1, dy1, ds1), (b, m2, dx2, dy2, ds2) = parts
        model = a * m1 + b * m2
        derivs = [a * dx1 + b * dx2, a * dy1 + b * dy2, a * ds1, b * ds2,
                  (w * (1.0 - w)) * (m2 - m1)]
        if self.weight is not None:
            model *= self.weight
            for d in derivs:
                d *= self.weight
        return model, derivs

    def _gram(self, model: np.ndarray) -> _Projection:
        """G from its blocks: diag(P_i.P_i) - P_i.P_j / n, and with background offsets that of
        H P, i.e. minus (diag(s_i^2) - s_i s_j / n) / k, s_i = <P_i, 1> and k pixels."""
        n = model.shape[0]
        mm = model @ model.T
        gram = mm * (-1.0 / n)
        diag = gram.ravel()[:: n + 1]
        diag += np.diagonal(mm)
        if not self.background:
            return _Projection(gram)
        sums = model.sum(axis=1)
        sums_k = sums * (1.0 / max(self.k_used, 1))
        gram += np.multiply.outer(sums_k, sums * (1.0 / n))
        diag -= sums_k * sums
        return _Projection(gram, sums)

    def residual_matrix(self, p: np.ndarray) -> tuple:
        """(r, model, parts, projection, u): the noise-scaled residuals (n, K) at p and what
        the Jacobian needs (the model's derivative parts, the factorised Gram matrix and the
        linear parameters u = (A[, b])); cached, residuals and Jacobian being asked for at one
        point."""
        key = p.tobytes()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        model, parts = self.profiles(p)
        proj = self._gram(model)
        # P_i . H D = H P_i . H D
        amp = proj.first(np.einsum("ik,ik->i", model, self.data))
        n = model.shape[0]
        # r = H D - centred(A_i H P_i), in units of the noise
        fitted = amp[:, None] * model
        fitted -= fitted.sum(axis=0) * (1.0 / n)
        r = self.data - fitted
        u = amp
        if self.background:
            # H P_i = P_i - s_i / k: the centred A_i s_i / k come back as a level per frame,
            # and the offsets b_i = (sum(D_i) - centred(A_i s_i)) / k (they sum to zero)
            level = amp * proj.sums
            level -= level.sum() * (1.0 / n)  # (np.mean's overhead dominates here)
            level *= 1.0 / max(self.k_used, 1)
            r += level[:, None] if self.weight is None else level[:, None] * self.weight
            u = np.concatenate([amp, self._data_sums * (1.0 / max(self.k_used, 1)) - level])
        r *= 1.0 / self.noise
        out = (r, model, parts, proj, u)
        self._cache = (key, out)
        return out

    def _prior_residual(self, p: np.ndarray) -> np.ndarray:
        centre = np.log(self.sigma_fixed[: self.n_psf])
        # a prior of sigma_prior_px on the width is one of sigma_prior_px / sigma on log(sigma)
        return (p[4:] - centre) * (np.asarray(self.sigma_fixed[: self.n_psf]) * self.prior)

    def residuals(self, p: np.ndarray) -> np.ndarray:
        r = self.residual_matrix(p)[0].ravel()
        if self.prior is None:
            return r
        return np.concatenate([r, self._prior_residual(p)])

    def _factors(self, p: np.ndarray, augmented: bool = False
                 ) -> tuple[np.ndarray, np.ndarray, tuple]:
        """The x and y factors (terms, n, h) and (terms, n, w) of a Gaussian's derivatives
        with the amplitudes held, A_i dP_i/dtheta = sum of outer products fx_ti (x) fy_ti over
        the terms t of theta (x0, vx, y0, vy[, the log widths' x and y parts]; d/dlog(s) =
        s d/ds), and the evaluation at p they belong to. ``augmented``: two more terms, the
        model P_i = px_i (x) py_i and the constant 1 (x) 1."""
        ev = self.residual_matrix(p)
        _, model, parts, _, u = ev
        px, dpx, spx, py, dpy, spy, sx, sy = parts
        amp = u[: model.shape[0]]
        at = amp * self.tt
        n_terms = 4 + 2 * (self.n_psf > 0)
        fx = np.empty((n_terms + 2 * augmented,) + px.shape)
        fy = np.empty((n_terms + 2 * augmented,) + py.shape)
        if augmented:
            fx[n_terms], fy[n_terms] = px, py
            fx[n_terms + 1] = fy[n_terms + 1] = 1.0
        np.multiply(amp[:, None], dpx, out=fx[0])
        np.multiply(at[:, None], dpx, out=fx[1])
        np.multiply(amp[:, None], px, out=fx[2])
        np.multiply(at[:, None], px, out=fx[3])
        fy[0] = fy[1] = py
        fy[2] = fy[3] = dpy
        if self.n_psf:
            np.multiply((sx * amp)[:, None], spx, out=fx[4])
            np.multiply((sy * amp)[:, None], px, out=fx[5])
            fy[4] = py
            fy[5] = spy
        return fx, fy, ev

    def _model_derivatives(self, p: np.ndarray) -> tuple[np.ndarray, tuple]:
        """g (n_params, n, K): the derivatives of the model with the linear parameters held,
        A_i dP_i/dtheta (uncentred), and the evaluation at p they belong to."""
        if self.separable:
            fx, fy, ev = self._factors(p)
            n_terms, n = fx.shape[:2]
            g = (fx[:, :, :, None] * fy[:, :, None, :]).reshape(n_terms, n, -1)
            if self.n_psf == 1:  # one width scales both axes
                g[4] += g[5]
                g = g[:5]
            if self.weight is not None:
                g *= self.weight
            return g, ev
        ev = self.residual_matrix(p)
        _, model, parts, _, u = ev
        amp = u[: model.shape[0]]
        at = amp * self.tt
        g = np.empty((self.n_params,) + model.shape)
        np.multiply(amp[:, None], parts[0], out=g[0])
        np.multiply(at[:, None], parts[0], out=g[1])
        np.multiply(amp[:, None], parts[1], out=g[2])
        np.multiply(at[:, None], parts[1], out=g[3])
        for j in range(self.n_psf):
            np.multiply(amp[:, None], parts[2 + j], out=g[4 + j])
        return g, ev

    def _products(self, p: np.ndarray) -> tuple:
        """(g_c^T g_c, V, g^T r) at p, H applied for background offsets (:meth:`normal_equations`),
        and the evaluation. For a Gaussian on all pixels from the 1-D factors, never forming g:
        per frame (a.b)(c.d) for outer products a (x) c and b (x) d (rows: the terms)."""
        if not self.separable or self.weight is not None:
            g, ev = self._model_derivatives(p)
            r, model = ev[0], ev[1]
            q, n = g.shape[:2]
            flat = g.reshape(q, -1)
            sums = g.sum(axis=1)
            normal = flat @ flat.T
            grad = flat @ r.ravel()
            v = np.einsum("ik,qik->qi", model, g)
            levels = g.sum(axis=2) if self.background else None  # 1.g_i (0 off the pixels)
        else:
            # per frame, the products of every two terms, the model and the constant among
            # them: (n, q + 2, q + 2)
            fx, fy, ev = self._factors(p, augmented=True)
            r, model = ev[0], ev[1]
            q, (_, n, n_r) = fx.shape[0] - 2, fx.shape
            fxt, fyt = fx.transpose(1, 0, 2), fy.transpose(1, 0, 2)
            per = (fxt @ fxt.transpose(0, 2, 1)) * (fyt @ fyt.transpose(0, 2, 1))
            normal = per[:, :q, :q].sum(axis=0)
            v = per[:, q, :q].T  # P_i.g_qi
            levels = per[:, q + 1, :q].T if self.background else None  # 1.g_qi
            fx, fy = fx[:q], fy[:q]
            sums = (fx.transpose(0, 2, 1) @ fy).reshape(q, -1)
            grad = np.einsum("qnr,nrq->q", fx, r.reshape(n, n_r, -1) @ fy.transpose(1, 2, 0))
        sums_n = sums * (1.0 / n)
        normal -= sums @ sums_n.T
        v -= sums_n @ model.T
        if levels is not None:
            proj = ev[3]
            k = max(self.k_used, 1)
            levels -= levels.sum(axis=1, keepdims=True) * (1.0 / n)
            normal -= levels @ levels.T * (1.0 / k)
            v -= levels * (proj.sums * (1.0 / k))
        return normal, v, grad, ev

    def normal_equations(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """J^T J and J^T r of Kaufman's Jacobian J (:meth:`jacobian`) at p, without forming J.

        With g the model's derivatives at fixed amplitudes, centred over the frames (and with
        background offsets, their per-frame pixel means removed: H g), and V = (H P)^T g,
        J = -(g - X G^-1 V) / noise; r is orthogonal to the design's span and centred, so
        J^T r = -g^T r / noise and J^T J = (g^T g - V^T G^-1 V) / noise^2. Centring and H enter
        by sums: g_c^T h_c = g^T h - S_g^T S_h / n (S the frame sums), (H g).(H h) = g.h -
        (1.g)(1.h) / k per frame.
        """
        normal, v, grad, ev = self._products(p)
        normal -= v @ ev[3].again(v.T)
        if normal.shape[0] > self.n_params:  # the x and y parts of one width: their sum
            normal[:, 4] += normal[:, 5]
            normal[4, :5] += normal[5, :5]
            grad[4] += grad[5]
            normal, grad = normal[:5, :5], grad[:5]
        normal *= 1.0 / self.noise**2
        grad *= -1.0 / self.noise
        if self.prior is not None:
            w = np.asarray(self.sigma_fixed[: self.n_psf]) * self.prior
            normal[4:, 4:] += np.diag(w * w)
            grad[4:] += w * self._prior_residual(p)
        return normal, grad

    def jacobian(self, p: np.ndarray) -> np.ndarray:
        """Kaufman's variable-projection Jacobian: the derivative of the centred model with the
        linear parameters held, projected off the span of the centred design."""
        g, ev = self._model_derivatives(p)
        jac = self.project(g, ev)
        if self.prior is None:
            return jac
        rows = np.zeros((self.n_psf, self.n_params))
        rows[:, 4:] = np.diag(np.asarray(self.sigma_fixed[: self.n_psf]) * self.prior)
        return np.vstack([jac, rows])

    def project(self, g: np.ndarray, ev: tuple | None = None, p: np.ndarray | None = None
                ) -> np.ndarray:
        """Columns of Kaufman's Jacobian for model derivatives ``g`` (q, n, K) taken with the
        amplitudes held, A_i dP_i/dtheta (uncentred, zero off the fitted pixels): centred,
        background offsets removed, projected off the design's span, in noise units. Also
        for parameters the model does not hold itself (a calibration's PSF shape, pooled over
        many stars). ``ev`` is the evaluation of :meth:`residual_matrix` (or give ``p``).

        Returns
        -------
        ndarray, shape (n K, q)
        """
        if ev is None:
            ev = self.residual_matrix(p)
        _, model, _, proj, _ = ev
        g = np.array(g, float)
        n = model.shape[0]
        if self.background:  # H g and H P
            ones = np.ones(model.shape[1]) if self.weight is None else self.weight
            k = max(self.k_used, 1)
            g -= (g.sum(axis=2) * (1.0 / k))[:, :, None] * ones
            model = model - (proj.sums * (1.0 / k))[:, None] * ones
        g -= g.sum(axis=1, keepdims=True) * (1.0 / n)
        w = proj.again(np.einsum("ik,qik->qi", model, g).T).T  # (q, n)
        fitted = w[:, :, None] * model
        fitted -= fitted.sum(axis=1, keepdims=True) * (1.0 / n)
        g -= fitted
        g *= -1.0 / self.noise
        return g.reshape(g.shape[0], -1).T

    def frame_chi2(self, p: np.ndarray) -> np.ndarray:
        """Reduced chi-square of every frame (NaN for frames not selected)."""
        r = self.residual_matrix(p)[0]
        out = np.full(self.tt_all.shape, np.nan)
        out[self.frames] = np.einsum("ik,ik->i", r, r) / max(self.k_used, 1)
        return out
