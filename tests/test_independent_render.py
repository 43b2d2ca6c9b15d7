"""Centroids and fits on data rendered by an independent path, not by the model they fit.

The render here integrates a Gaussian PSF over each pixel and over the exposure by fine
sampling (the midpoint rule on ``n_sub`` points per pixel and ``n_t`` instants per exposure,
the density written out), with pixel i covering [i - 0.5, i + 0.5) as DESIGN.md section 1 says.
It shares no code with ``giirs.psf``'s closed forms. On it: giirs.psf's pixel integration to
the midpoint rule's error bound; the centre of mass's phase curve; the PSF fit without
pixel-phase bias when its PSF width is right; and, when it is not, what the fit honestly does.
"""

import numpy as np
import pytest
from fit_checks import assert_at_the_cramer_rao_bound

from giirs import instrument
from giirs.centroid import com_phase_bias, track_com
from giirs.fit import LineFit, PsfFitConfig, fit_track_psf
from giirs.psf import render_spot

TIMES = np.arange(24) / 3.0
T_REF = float(TIMES.mean())
V = float(instrument.drift_velocity(0.0))
EXPOSURE = 1.0 / 3.0
SHAPE = (30, 11)
FIXED = PsfFitConfig(psf_mode="fixed")


def _density(u: np.ndarray, sigma: float) -> np.ndarray:
    return np.exp(-0.5 * (u / sigma) ** 2) / (np.sqrt(2.0 * np.pi) * sigma)


def _pixel_fractions(centres: np.ndarray, n_pixels: int, sigma: float, n_sub: int) -> np.ndarray:
    """(len(centres), n_pixels): the density at n_sub midpoints of each pixel, averaged."""
    u = -0.5 + (np.arange(n_pixels * n_sub) + 0.5) / n_sub
    values = _density(u[None, :] - np.asarray(centres, float)[:, None], sigma)
    return values.reshape(len(centres), n_pixels, n_sub).mean(axis=2)


def render_track(x_ref, y0, energy, sigma, *, n_sub=200, n_t=50, exposure=EXPOSURE):
    """Frames (24, 30, 11) of a star on x(t) = x_ref + V (t - T_REF), y = y0, exposure-smeared."""
    cube = np.zeros((len(TIMES),) + SHAPE)
    py = _pixel_fractions([y0], SHAPE[1], sigma, n_sub)[0]
    instants = ((np.arange(n_t) + 0.5) / n_t - 0.5) * exposure
    for i, t in enumerate(TIMES):
        px = _pixel_fractions(x_ref + V * (t + instants - T_REF), SHAPE[0], sigma, n_sub)
        cube[i] = energy * np.outer(px.mean(axis=0), py)
    return cube


def midpoint_error_bound(sigma, n_sub, n_t, smear):
    """Largest error of a rendered pixel's energy fraction (the midpoint rule's bound).

    Over an interval of width w with n points the midpoint rule errs by at most
    w (w / n)^2 max|f''| / 24. Along each axis f is the density, |f''| <= 1 / (sqrt(2 pi)
    sigma^3); over the exposure f is the pixel's fraction as the spot moves, |f''| <=
    2 max|phi'| / sigma^2 = 2 exp(-1/2) / (sqrt(2 pi) sigma^2), on a width of ``smear`` pixels.
    The stamp is a product of fractions at most 1, so the errors add.
    """
    axis = (1.0 / n_sub) ** 2 / (np.sqrt(2.0 * np.pi) * sigma**3) / 24.0
    motion = (smear / n_t) ** 2 * 2.0 * np.exp(-0.5) / (np.sqrt(2.0 * np.pi) * sigma**2) / 24.0
    return 2 * axis + motion


def _seed(x_ref, y0, dx=0.1, dy=-0.08):
    nan = np.full(24, np.nan)
    return LineFit(x_ref + dx, V * 1.02, y0 + dy, 0.0, T_REF, np.ones(24, bool), nan, nan, 0.0)


@pytest.mark.parametrize("sigma", [0.3, 0.45])
def test_psf_pixel_integration_matches_the_supersampled_render(sigma):
    energy = 300.0
    for x_ref, y0 in [(15.37, 5.0), (15.02, 5.25), (15.81, 5.93)]:
        sampled = render_track(x_ref, y0, energy, sigma)
        closed = np.zeros_like(sampled)
        for i, t in enumerate(TIMES):
            render_spot(closed[i], x_ref + V * (t - T_REF), y0, energy, sigma,
                        smear_x=V * EXPOSURE)
        bound = energy * midpoint_error_bound(sigma, 200, 50, V * EXPOSURE)
        assert np.abs(closed - sampled).max() <= bound, (np.abs(closed - sampled).max(), bound)
        # ... and the render is right, not merely alike: all the energy, centred on the track
        assert sampled.sum(axis=(1, 2)) == pytest.approx(energy, rel=1e-6)


@pytest.mark.parametrize("phase", [-0.4, -0.25, -0.1, 0.0, 0.15, 0.3, 0.45])
def test_com_phase_curve_is_the_centre_of_mass_of_supersampled_spots(phase):
    # Eq. 12 on an independently rendered, unsmeared spot measures what com_phase_bias says.
    sigma, n_sub = 0.3, 200
    y0 = 5.0 + phase
    frames = render_track(15.0, y0, 500.0, sigma, n_sub=n_sub, n_t=1, exposure=0.0)
    _, y_com, _ = track_com(frames, 15.0 + V * (TIMES - T_REF), np.full(24, y0))
    d, measured = com_phase_bias(sigma)  # its grid (steps of 0.0005) holds these phases
    expected = 5.0 + np.interp(phase, d, measured)
    # y of the 3 x 3 COM uses the three column fractions only (the rows' sum cancels): each
    # off by at most eps, the COM moves by at most (2 + 3 x 0.5) eps / (their sum, > 0.99).
    eps = (1.0 / n_sub) ** 2 / (np.sqrt(2.0 * np.pi) * sigma**3) / 24.0
    np.testing.assert_allclose(y_com, expected, rtol=0, atol=3.5 * eps / 0.99)
    if 0.05 < abs(phase) < 0.45:
        assert abs(float(np.mean(y_com)) - y0) > 0.02  # these frames carry the phase bias


@pytest.mark.parametrize("phase", [0.0, 0.1, 0.25, 0.4, 0.5, 0.75, 0.9])
def test_psf_fit_of_supersampled_frames_has_no_pixel_phase_bias(phase):
    bg = 200 + 5 * np.random.default_rng(3).standard_normal(SHAPE)
    x_ref, y0 = 15.37, 5.0 + phase
    cube = render_track(x_ref, y0, 300.0, 0.3) + bg
    fit = fit_track_psf(cube, TIMES, _seed(x_ref, y0), noise_sigma=1.0)
    # The render differs from the fit's model by < 3e-5 of the energy per pixel, which can pull
    # the fit by about that over the fraction's slope (~3 per px): ~1e-5 px. The centre of
    # mass errs by up to 0.054 px on the same frames.
    assert fit.success
    assert abs(fit.x0 - x_ref) < 1e-4 and abs(fit.y0 - y0) < 1e-4, (fit.x0 - x_ref, fit.y0 - y0)


@pytest.mark.parametrize("psf_mode", ["fixed", "estimate"])
def test_psf_fit_of_supersampled_noisy_frames_is_unbiased_at_the_cramer_rao_spread(psf_mode):
    x_ref, y0, energy, sigma_n = 15.2, 5.25, 150.0, 4.0  # y phase 0.25: the COM's worst
    clean = render_track(x_ref, y0, energy, 0.3) + 200.0
    cubes = (clean + sigma_n * np.random.default_rng(seed).standard_normal(clean.shape)
             for seed in range(40))
    assert_at_the_cramer_rao_bound(cubes, TIMES, _seed(x_ref, y0), x_ref, y0, energy, sigma_n,
                                   psf_mode)


@pytest.mark.parametrize("sigma_true", [0.25, 0.35])
def test_psf_fit_with_a_wrong_psf_width_keeps_x_says_so_and_biases_y_predictably(sigma_true):
    # The fit holds sigma = 0.3 px (psf_mode="fixed"); the star's is a sixth narrower or
    # wider. What it should honestly do: (1) its residuals grow past what the same noise
    # gives with the right width (the frames' median reduced chi-square, over 8 noise draws),
    # so the misfit shows;
    # (2) along y, where the track keeps one pixel phase, the phase bias returns: towards the
    # pixel centre for a narrower star (less light in the neighbour pixel than the model puts
    # there), away from it for a wider one, but never across the pixel centre or edge (which
    # neighbour is brighter does not depend on the width); (3) along x the drift sweeps every
    # phase, so the x error stays a small part of the y error.
    bg = 200 + 5 * np.random.default_rng(3).standard_normal(SHAPE)
    x_ref, sigma_n = 15.37, 2.0
    dx, dy = [], []
    for phase in (0.1, 0.25, 0.4):
        y0 = 5.0 + phase
        wrong = render_track(x_ref, y0, 300.0, sigma_true, n_sub=100, n_t=50) + bg
        right = render_track(x_ref, y0, 300.0, 0.3, n_sub=100, n_t=50) + bg
        fit = fit_track_psf(wrong, TIMES, _seed(x_ref, y0), noise_sigma=1.0, config=FIXED)
        dx.append(fit.x0 - x_ref)
        dy.append(fit.y0 - y0)
        assert 0.0 < np.sign(sigma_true - 0.3) * dy[-1] < (0.5 - phase if dy[-1] > 0 else phase)
        chi2 = np.array([[np.median(f.chi2_frames[f.frames_used]) for f in (
            fit_track_psf(c + sigma_n * np.random.default_rng(seed).standard_normal(c.shape),
                          TIMES, _seed(x_ref, y0), noise_sigma=sigma_n, config=FIXED)
            for c in (wrong, right))]
            for seed in range(8)])  # (noise draw, wrong / right width)
        mean, sem = chi2.mean(axis=0), chi2.std(axis=0, ddof=1) / np.sqrt(len(chi2))
        assert mean[0] > mean[1] + 5 * np.hypot(*sem), (mean, sem)
    assert max(abs(v) for v in dx) < 0.1 * max(abs(v) for v in dy), (dx, dy)
