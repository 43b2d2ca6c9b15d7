"""Checks shared by the PSF-fit tests (imported by them; pytest puts tests/ on the path)."""

import numpy as np

from giirs.evaluate import trajectory_crlb
from giirs.fit import PsfFitConfig, fit_track_psf


def assert_at_the_cramer_rao_bound(cubes, times, init, x_ref, y0, energy, sigma_n,
                                   psf_mode="fixed"):
    """Fit every cube and check the estimates of (x0, y0) against the Cramer-Rao bound.

    The bound is that of the estimator's own setting (each pixel's fixed noise unknown, the
    per-frame energies free, the PSF width known for ``psf_mode="fixed"`` and a nuisance
    parameter when it is estimated). With n samples the sample standard deviation lies within about
    +-25 % of the truth at 2 sigma for n = 40: the spread must lie in [0.75, 1.35] x the bound,
    and the mean within 3 standard errors (plus 1e-4 px) of the truth.
    """
    est = np.array([[f.x0, f.y0] for f in (
        fit_track_psf(cube, times, init, noise_sigma=sigma_n,
                      config=PsfFitConfig(fit_background=False, psf_mode=psf_mode))
        for cube in cubes)])
    _, _, cov = trajectory_crlb(x_ref, y0, times, energy, sigma_n, quantized=False,
                                fixed_noise="unknown", flux="free",
                                psf="known" if psf_mode == "fixed" else "free")
    bound = np.sqrt(np.diag(cov))[[0, 2]]
    spread = est.std(axis=0, ddof=1)
    assert np.all(spread > 0.75 * bound) and np.all(spread < 1.35 * bound), (spread, bound)
    error = np.abs(est.mean(axis=0) - [x_ref, y0])
    assert np.all(error < 3 * bound / np.sqrt(len(est)) + 1e-4), (error, bound)
