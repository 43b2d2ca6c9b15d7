"""A circular PSF of any radial profile, calibrated from many stars without ground truth.

The radial profile is a sum of circular Gaussians of fixed widths (:data:`RADIAL_WIDTHS_PX`,
a geometric ladder from a third of a pixel's core to a pixel and a half of halo) with free,
signed weights that sum to one,

    f(r) = sum_j w_j G(r; s_j),

so that a Moffat's wings and an obstructed Airy pattern's ring (a negative weight between two
positive ones) are as easy as a Gaussian. Its effective PSF is linear in the weights,
E = sum_j w_j E_j with E_j the effective PSF of G(s_j) (:func:`giirs.epsf.gaussian_epsf`),
and is held in the trajectory fit.

A free effective PSF is not identifiable from sequences whose tracks keep one y phase each
(docs/psf.md): its y profile can bend with the phase and every track move with it. A circular
one is: its y profile is its x profile, which the drift samples at every phase in every
sequence. The weights are found by Gauss-Newton steps on the chi-square summed over the
stars, each star's trajectory a nuisance parameter (its block eliminated by the Schur
complement, the amplitudes and backgrounds by the fit's variable projection,
:meth:`giirs.track_model.TrackModel.project`), every step accepted only if the summed
chi-square falls.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence as Seq

import numpy as np
from scipy.linalg import null_space

from giirs.epsf import MAX_RADIAL_WEIGHT, HeldPsf, gaussian_epsf
from giirs.fit import PsfFitConfig, track_model
from giirs.track_solver import gauss_newton
from giirs.width_profile import PROFILE_STEP_TOLERANCE, StarRegion

__all__ = ["RADIAL_WIDTHS_PX", "RadialFit", "start_weights", "fit_radial_profile",
           "MAX_STEPS", "CONVERGED_CHI2"]

#: Widths of the profile's Gaussians, pixels: a ladder of ratio 1.25 from 0.1 to 1.16 px, the
#: coarsest that leaves an obstructed Airy pattern's calibration at its floor (docs/psf.md).
RADIAL_WIDTHS_PX: tuple[float, ...] = tuple(round(0.1 * 1.25**k, 4) for k in range(12))
#: Gauss-Newton steps at most (each refits every star).
MAX_STEPS = 10
#: The steps stop once one lowers the summed chi-square by less than this.
CONVERGED_CHI2 = 0.5
#: Halvings of a step that raised the summed chi-square before giving up.
MAX_HALVINGS = 4
#: Levenberg damping of the weights' normal equations, relative to their diagonal: the
#: neighbouring Gaussians are nearly collinear.
DAMPING = 1e-6


@dataclasses.dataclass(frozen=True)
class RadialFit:
    """The calibrated radial profile.

    Attributes
    ----------
    weights : ndarray, shape (K,)
        w_j of the Gaussians of :data:`RADIAL_WIDTHS_PX` (sum 1).
    covariance : ndarray, shape (K, K)
        Their covariance (the pooled information's pseudo-inverse on the sum-one plane).
    chi2 : float
        The summed chi-square of the held fits at the weights.
    n_values : int
        Pixel values in the fits (the Bayesian criterion's n).
    chi2_steps : tuple of float
        The summed chi-square before each step and at the end.
    """

    weights: np.ndarray
    covariance: np.ndarray
    chi2: float
    n_values: int
    chi2_steps: tuple[float, ...]


def start_weights(profile, widths: Seq[float] = RADIAL_WIDTHS_PX) -> np.ndarray:
    """The weights whose sum of Gaussians is nearest ``profile`` (f(r) per px^2), by least
    squares over the plane (weight 2 pi r dr), summing to one."""
    r = np.linspace(0.0, 5.0, 501)
    basis = np.stack([np.exp(-0.5 * (r / s) ** 2) / (2 * np.pi * s * s) for s in widths], axis=1)
    root = np.sqrt(r)[:, None]
    k = len(widths)
    z = null_space(np.ones((1, k)))
    w0 = np.full(k, 1.0 / k)
    a = root * (basis @ z)
    b = root[:, 0] * (profile(r) - basis @ w0)
    return w0 + z @ np.linalg.lstsq(a, b, rcond=1e-10)[0]


def _pooled(regions: Seq[StarRegion], psf: PsfFitConfig, weights: np.ndarray, smear: float,
            widths: Seq[float], saturation: float | None) -> tuple[float, np.ndarray, np.ndarray,
                                                                    int] | None:
    """Summed chi-square, the weights' Schur-complemented normal matrix and gradient, and the
    pixel values, of every star fitted with the profile held; None when a fit fails."""
    epsf = HeldPsf("radial", float(smear), widths=tuple(float(s) for s in widths),
                   weights=tuple(float(w) / float(np.sum(weights)) for w in weights))
    bases = [gaussian_epsf(float(s), float(s), 0.0, float(smear)) for s in widths]
    held = dataclasses.replace(psf, psf_mode="fixed", epsf=epsf, width_test_chi2=None,
                               halo_test_chi2=None, sigma_prior_px=None, halo_sigma_px=None,
                               halo_weight=0.0, step_tolerance=PROFILE_STEP_TOLERANCE)
    k = len(widths)
    chi2, normal, grad, n_values = 0.0, np.zeros((k, k)), np.zeros(k), 0
    for r in regions:
        config = held if held.exposure is not None else dataclasses.replace(held,
                                                                            exposure=r.exposure)
        try:
            model, use, _, _ = track_model(r.cube, r.times, r.init, origin=r.origin,
                                           noise_sigma=r.noise_sigma, config=config,
                                           frames_mask=r.frames, saturation=saturation)
            model.select(use)
            start = model.initial([r.init.x0, r.init.vx, r.init.y0, r.init.vy])
            _, p, _, _, _, success, _ = gauss_newton(model, start, model.config)
            if not success:
                return None
            ev = model.residual_matrix(p)
            res, fitted, _, _, u = ev
            jt = model.jacobian(p)  # the trajectory's columns (no prior: the PSF is held)
            amp = u[: fitted.shape[0]]
            x0, vx, y0, vy = p[:4]
            xc, yc = x0 + vx * model.tt, y0 + vy * model.tt
            g = np.stack([(amp[:, None, None] * b.stamps(xc, yc, model.rows, model.cols)[0]
                           ).reshape(fitted.shape) for b in bases])
            if model.weight is not None:
                g *= model.weight
            jw = model.project(g, ev)
        except (ValueError, np.linalg.LinAlgError):
            return None
        rv = res.ravel()
        ntt, ntw = jt.T @ jt, jt.T @ jw
        solve = np.linalg.lstsq(ntt, np.column_stack([ntw, jt.T @ rv]), rcond=1e-12)[0]
        normal += jw.T @ jw - ntw.T @ solve[:, :k]
        grad += jw.T @ rv - ntw.T @ solve[:, k]
        chi2 += float(rv @ rv)
        n_values += int(use.sum()) * model.k_used
    return chi2, normal, grad, n_values


def fit_radial_profile(regions: Seq[StarRegion], psf: PsfFitConfig, weights: np.ndarray,
                       smear_px: float, saturation: float | None = None,
                       widths: Seq[float] = RADIAL_WIDTHS_PX) -> RadialFit | None:
    """The weights of the radial profile where the stars' summed chi-square is least.

    Parameters
    ----------
    regions : sequence of StarRegion
        The stars (their ``init`` the first trajectories).
    psf : PsfFitConfig
        The fit; the profile's effective PSF replaces its model.
    weights : ndarray, shape (K,)
        Start (:func:`start_weights` of the parametric calibration's profile).
    smear_px : float
        Drift along x during an exposure, pixels.
    saturation : float, optional
    widths : sequence of float
        The Gaussians' widths (:data:`RADIAL_WIDTHS_PX`).

    Returns
    -------
    RadialFit or None
        None when a fit fails or the weights run beyond ``giirs.epsf.MAX_RADIAL_WEIGHT``.
    """
    w = np.asarray(weights, float)
    w = w / w.sum()
    z = null_space(np.ones((1, w.size)))
    got = _pooled(regions, psf, w, smear_px, widths, saturation)
    if got is None:
        return None
    history = [got[0]]
    for _ in range(MAX_STEPS):
        chi2, normal, grad, _ = got
        hz = z.T @ normal @ z
        hz[np.diag_indices_from(hz)] *= 1.0 + DAMPING
        step = z @ -np.linalg.lstsq(hz, z.T @ grad, rcond=1e-12)[0]
        for _ in range(MAX_HALVINGS + 1):
            trial = w + step
            new = (_pooled(regions, psf, trial, smear_px, widths, saturation)
                   if np.abs(trial).max() <= MAX_RADIAL_WEIGHT else None)
            if new is not None and new[0] < chi2:
                break
            step *= 0.5
        else:
            break
        w, got = trial, new
        history.append(got[0])
        if history[-2] - history[-1] < CONVERGED_CHI2:
            break
    chi2, normal, _, n_values = got
    cov = z @ np.linalg.pinv(z.T @ normal @ z, rcond=1e-12) @ z.T
    if not (np.all(np.isfinite(w)) and math.isfinite(chi2)):
        return None
    return RadialFit(w, cov, chi2, n_values, tuple(history))
