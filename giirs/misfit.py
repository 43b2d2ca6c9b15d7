"""How far to trust a PSF fit: the tests of its residuals (docs/psf.md).

A fit is flagged as a misfit of its PSF model by the chi-square of its pixel residuals (any
misfit) and, for a width held fixed, by the score test of that width; both compare with the
local noise of the pixels around the fitted region (F-tests), so that a noise varying over
the detector is not taken for a misfit. The Wald statistic of an estimated width against the
configured one is the model choice's (``giirs.fit.WIDTH_TEST_CHI2``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.special import chdtrc, fdtrc

from giirs import instrument
from giirs.noise_stats import difference_noise
from giirs.track_model import TrackModel

__all__ = ["MISFIT_P_VALUE", "LOCAL_NOISE_MARGIN_PX", "MIN_LOCAL_NOISE_VALUES", "noise_test",
           "solve_width_block", "width_score", "width_z2"]

#: A fit is flagged as a misfit of its PSF model when its p-value is below this: one false alarm
#: in a thousand fits with the right model and the noise right (docs/psf.md). The p-value is the
#: Bonferroni combination 2 min(p_chi2, p_width) of the chi-square of the pixel residuals (any
#: misfit) and, for a width held fixed, the score test of that width (a wrong width: 1 degree of
#: freedom instead of thousands, hence the power at faint stars).
MISFIT_P_VALUE = 1e-3
#: The misfit tests take the noise from the frame differences of the pixels within this many
#: pixels around the fitted region (the pipeline's region of interest: no light of the spot),
#: so that a noise that varies over the detector (stray light's photon noise) is the local one.
LOCAL_NOISE_MARGIN_PX = 5
#: Fewest such differences for the local noise (its variance then to 4.5 %, and the tests
#: F-tests with that many degrees of freedom); with fewer, ``noise_sigma`` stands.
MIN_LOCAL_NOISE_VALUES = 1000


def noise_test(cube: np.ndarray, origin: tuple[int, int], box: tuple[int, int, int, int],
               frames: np.ndarray, noise_sigma: float) -> Callable[[float, int], float]:
    """The misfit tests' p-value of a statistic (in units of ``noise_sigma``^2) and its
    degrees of freedom: an F-test against the local noise of the pixels around the fitted
    region (``LOCAL_NOISE_MARGIN_PX``) when there are enough of them, else chi-square."""
    r0, r1, c0, c1 = (v - o for v, o in zip(box, (origin[0], origin[0], origin[1], origin[1]),
                                            strict=True))
    m = LOCAL_NOISE_MARGIN_PX
    a0, b0 = max(r0 - m, 0), max(c0 - m, 0)
    around = cube[:, a0 : min(r1 + m, cube.shape[1]), b0 : min(c1 + m, cube.shape[2])]
    outside = np.ones(around.shape[1:], bool)
    outside[r0 - a0 : r1 - a0, c0 - b0 : c1 - b0] = False
    values = around[:, outside][np.flatnonzero(frames)].astype(np.float32)  # no uint wrap
    sigma, n_values = (difference_noise(values[1:] - values[:-1], sample_step=3, overwrite=True)
                       if values.shape[0] > 1 and values.shape[1] else (0.0, 0))
    if n_values < MIN_LOCAL_NOISE_VALUES:
        return lambda stat, dof: float(chdtrc(dof, stat))
    # rounding alone leaves 1/sqrt(12) count (constant pixels differ by nothing)
    ratio = noise_sigma**2 / max(sigma**2, instrument.ROUNDING_VARIANCE)
    return lambda stat, dof: float(fdtrc(dof, n_values, stat * ratio / dof))


def width_score(free: TrackModel, p_held: np.ndarray, frames: np.ndarray,
                gain: float | None) -> float:
    """Score (Lagrange multiplier) statistic of a held width.

    With the residuals r and the Jacobian J of the model whose width is free, both at the held
    solution, and j the width's column projected off the others, (j^T r)^2 / (j^T V j) is
    chi-square with one degree of freedom if the width is right; V is the pixels' noise
    variance over the fit's (1 without a shot-noise gain).
    """
    free.select(frames)
    p = free.initial(p_held[:4])
    if not gain:
        # V = 1: j^T j and j^T r are the Schur complements of J^T J and J^T r over the
        # trajectory's block, and J itself is not needed
        normal, grad = free.normal_equations(p)
        try:
            a = np.linalg.solve(normal[:4, :4], np.column_stack([normal[:4, 4], grad[:4]]))
        except np.linalg.LinAlgError:
            return float("nan")
        denominator = float(normal[4, 4] - normal[4, :4] @ a[:, 0])
        if not denominator > 0:
            return float("nan")
        return float(grad[4] - normal[4, :4] @ a[:, 1]) ** 2 / denominator
    r, jac = free.residuals(p), free.jacobian(p)
    traj, width = jac[:, :4], jac[:, 4]
    try:
        width = width - traj @ np.linalg.solve(traj.T @ traj, traj.T @ width)
    except np.linalg.LinAlgError:
        return float("nan")
    _, model, _, _, u = free.residual_matrix(p)
    star = np.clip(u[: model.shape[0], None] * model, 0.0, None).ravel()
    var = 1.0 + star / (gain * free.noise**2)
    denominator = float(np.sum(width * width * var))
    if not denominator > 0:
        return float("nan")
    return float(width @ r) ** 2 / denominator


def solve_width_block(covariance: np.ndarray, d: np.ndarray) -> np.ndarray:
    """C_ww^-1 d for the widths' block C_ww = covariance[4:, 4:] (a division for one width)."""
    if d.shape[0] == 1:
        c = covariance[4, 4]
        if not c != 0:
            raise np.linalg.LinAlgError("zero variance of the width")
        return d / c
    return np.linalg.solve(covariance[4:, 4:], d)


def width_z2(p: np.ndarray, covariance: np.ndarray | None, model: TrackModel) -> float:
    """Wald statistic of the fitted log widths against the configured ones (noise-scaled).

    ``covariance`` is (J^T J)^-1 of the noise-scaled residuals (None: J^T J singular)."""
    if covariance is None:
        return float("inf")
    d = p[4:] - np.log(model.sigma_fixed[: model.n_psf])
    try:
        return float(d @ solve_width_block(covariance, d))
    except np.linalg.LinAlgError:
        return float("inf")
