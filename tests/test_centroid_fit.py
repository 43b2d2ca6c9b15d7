"""Centre of mass (Eq. 12), line fit (Eq. 13-14) and the trajectory PSF fit against truth."""

import numpy as np
import pytest
from fit_checks import assert_at_the_cramer_rao_bound

from giirs import instrument
from giirs.centroid import center_of_mass, track_com
from giirs.fit import LineFit, PsfFitConfig, fit_track_lsf, fit_track_psf
from giirs.psf import render_spot

TIMES = np.arange(24) / 3.0
V = float(instrument.drift_velocity(0.0))
T_REF = float(TIMES.mean())


def _track_cube(x_ref, y0, energy, *, shape=(30, 11), bg=None, sigma_n=0.0, seed=0,
                exposure=1 / 3, origin=(0, 0)):
    """Raw ROI cube of one star drifting at V with an optional fixed background."""
    rng = np.random.default_rng(seed)
    cube = np.zeros((24,) + shape)
    for i, t in enumerate(TIMES):
        x = x_ref + V * (t - T_REF) - origin[0]
        render_spot(cube[i], x, y0 - origin[1], energy, 0.3, smear_x=V * exposure)
    if bg is not None:
        cube += bg
    return cube + sigma_n * rng.standard_normal(cube.shape)


def test_com_of_symmetric_blob_is_its_centre():
    frame = np.zeros((9, 9))
    frame[3:6, 4:7] = [[1, 2, 1], [2, 8, 2], [1, 2, 1]]
    x, y, flux = center_of_mass(frame, 4.4, 5.3)
    assert (x, y) == pytest.approx((4.0, 5.0))
    assert flux == pytest.approx(20.0)


def test_com_exact_at_half_pixel_phase_and_biased_elsewhere():
    frame = np.zeros((11, 11))
    render_spot(frame, 5.0, 5.5, 100.0, 0.3)  # y on a pixel edge: symmetric over two pixels
    x, y, _ = center_of_mass(frame, 5, 5)
    assert x == pytest.approx(5.0, abs=1e-9)
    frame = np.zeros((11, 11))
    render_spot(frame, 5.0, 5.25, 100.0, 0.3)
    _, y, _ = center_of_mass(frame, 5, 5)
    assert abs(y - 5.25) > 0.02  # the pixel-phase bias the paper's Fig. 15 shows


def test_track_com_gives_nan_outside():
    frames = np.zeros((2, 5, 5))
    frames[0, 2, 2] = 1
    x, y, f = track_com(frames, np.array([2.0, 2.0]), np.array([2.0, 2.0]))
    assert x[0] == pytest.approx(2.0) and np.isnan(x[1]) and f[1] == 0


def test_lsf_recovers_a_line_and_ignores_an_outlier_frame():
    x = 100.0 + V * (TIMES - T_REF)
    y = np.full(24, 50.3)
    x_noisy = x + np.random.default_rng(0).normal(0, 0.05, 24)
    x_noisy[7] += 3.0  # a cosmic ray pulled the COM of frame 7
    fit = fit_track_lsf(TIMES, x_noisy, y)
    assert not fit.inliers[7]
    assert fit.x0 == pytest.approx(100.0, abs=0.05)
    assert fit.vx == pytest.approx(V, abs=0.03)
    assert fit.y0 == pytest.approx(50.3) and fit.vy == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError):
        fit_track_lsf(TIMES[:2], x[:2], y[:2])


def _seed(x_ref, y0, dx=0.1, dy=-0.08):
    nan = np.full(24, np.nan)
    return LineFit(x_ref + dx, V * 1.02, y0 + dy, 0.0, T_REF, np.ones(24, bool), nan, nan, 0.0)


@pytest.mark.parametrize("psf_mode", ["fixed", "estimate"])
@pytest.mark.parametrize("y_phase", [0.0, 0.25, 0.5, 0.8])
def test_psf_fit_is_exact_on_noiseless_data_with_fixed_pattern(y_phase, psf_mode):
    bg = 200 + 5 * np.random.default_rng(3).standard_normal((30, 11))
    x_ref, y0 = 15.37, 5.0 + y_phase
    cube = _track_cube(x_ref, y0, 300.0, bg=bg)
    # a small noise level: the statistical stopping rule then leaves no visible step
    fit = fit_track_psf(cube, TIMES, _seed(x_ref, y0), noise_sigma=0.01,
                        config=PsfFitConfig(psf_mode=psf_mode))
    assert fit.success
    assert fit.psf_sigma[0] == pytest.approx(0.3, abs=1e-6)
    assert fit.x0 == pytest.approx(x_ref, abs=1e-6)
    assert fit.y0 == pytest.approx(y0, abs=1e-6)
    assert fit.vx == pytest.approx(V, abs=1e-6)
    np.testing.assert_allclose(fit.amplitudes, 300.0, rtol=1e-5)


@pytest.mark.parametrize("psf_mode", ["fixed", "estimate"])
def test_psf_fit_precision_matches_the_cramer_rao_bound(psf_mode):
    # the width held: the known-PSF bound; estimated: the bound with the width a nuisance
    x_ref, y0, energy, sigma = 15.2, 5.3, 150.0, 4.0
    cubes = (_track_cube(x_ref, y0, energy, sigma_n=sigma, seed=seed,
                         bg=np.full((30, 11), 200.0)) for seed in range(40))
    assert_at_the_cramer_rao_bound(cubes, TIMES, _seed(x_ref, y0), x_ref, y0, energy, sigma,
                                   psf_mode)


def test_psf_fit_drops_a_frame_hit_by_a_cosmic_ray():
    x_ref, y0 = 15.2, 5.3
    cube = _track_cube(x_ref, y0, 300.0, sigma_n=2.0, bg=np.full((30, 11), 200.0))
    x9 = x_ref + V * (TIMES[9] - T_REF)
    cube[9, int(round(x9)) + 1, 6] += 800.0  # impulse next to the spot in frame 9
    fit = fit_track_psf(cube, TIMES, _seed(x_ref, y0), noise_sigma=2.0)
    assert not fit.frames_used[9]
    assert fit.frames_used.sum() == 23
    assert fit.x0 == pytest.approx(x_ref, abs=0.02)
    assert fit.y0 == pytest.approx(y0, abs=0.02)


def test_psf_fit_follows_a_star_dimming_into_shade():
    # Per-frame energies are free: a star losing half its light over the track stays unbiased.
    x_ref, y0 = 15.2, 5.6
    cube = np.zeros((24, 30, 11))
    gain = np.linspace(1.0, 0.5, 24)
    for i, t in enumerate(TIMES):
        render_spot(cube[i], x_ref + V * (t - T_REF), y0, 400.0 * gain[i], 0.3, smear_x=V / 3)
    cube += 100.0
    fit = fit_track_psf(cube, TIMES, _seed(x_ref, y0), noise_sigma=1.0)
    assert fit.x0 == pytest.approx(x_ref, abs=1e-6)
    np.testing.assert_allclose(fit.amplitudes, 400.0 * gain, rtol=1e-5)


def test_vectorised_track_com_equals_per_frame_com_including_edges():
    for seed in range(5):
        rng = np.random.default_rng(seed)
        frames = np.clip(rng.normal(0, 1, (24, 15, 9)), 0, None)
        frames[:, 5:8, 3:6] += 10 * rng.random((24, 3, 3))
        xp, yp = rng.uniform(-2.5, 16.5, 24), rng.uniform(-2.5, 10.5, 24)
        xp[3] = np.nan
        x, y, flux = track_com(frames, xp, yp)
        for k in range(24):
            ref = center_of_mass(frames[k], xp[k], yp[k]) if np.isfinite(xp[k]) else (
                np.nan, np.nan, 0.0)
            np.testing.assert_allclose([x[k], y[k], flux[k]], ref, atol=1e-12)


@pytest.mark.parametrize("phase", [-0.45, -0.3, -0.1, 0.0, 0.17, 0.25, 0.49])
def test_com_phase_correction_inverts_the_pixel_phase_error(phase):
    from giirs.centroid import com_phase_bias, correct_com_phase

    frame = np.zeros((9, 9))
    render_spot(frame, 4.0, 4.0 + phase, 1000.0, 0.3)
    _, y_com, _ = center_of_mass(frame, 4.0, 4.0 + phase)
    # The 3 x 3 centre of mass of a 0.3 px Gaussian is pulled towards the pixel centre...
    if 0.05 < abs(phase) < 0.45:
        assert abs(y_com - 4.0) < abs(phase) - 0.02
    # ... and the analytic curve undoes it (up to the table's interpolation).
    assert float(correct_com_phase(y_com, 0.3)) == pytest.approx(4.0 + phase, abs=2e-5)
    d, measured = com_phase_bias(0.3)
    assert np.all(np.diff(measured) > 0) and measured[[0, -1]] == pytest.approx([-0.4994, 0.4994],
                                                                               abs=1e-4)


def test_gauss_newton_reaches_the_least_squares_minimum():
    from scipy.optimize import least_squares

    from giirs import track_model

    x_ref, y0, sigma = 15.2, 5.3, 4.0
    config = PsfFitConfig(fit_background=False, exposure=1 / 3, psf_mode="fixed")
    for seed in range(5):
        cube = _track_cube(x_ref, y0, 150.0, sigma_n=sigma, seed=seed,
                           bg=np.full((30, 11), 200.0))
        init = _seed(x_ref, y0)
        fit = fit_track_psf(cube, TIMES, init, noise_sigma=sigma, config=config)
        # The same model minimised by MINPACK to tight tolerances.
        region = cube[:, :, 3:8]
        model = track_model.TrackModel(region, np.ones(region.shape[1:], bool), 0, 3,
                                       TIMES - T_REF, config, sigma)
        model.select(np.ones(24, bool))
        ref = least_squares(model.residuals, np.array([init.x0, init.vx, init.y0, init.vy]),
                            jac=model.jacobian, method="lm", xtol=1e-12, ftol=1e-12)
        std = np.sqrt(np.diag(fit.covariance))
        got = np.array([fit.x0, fit.vx, fit.y0, fit.vy])
        assert np.all(np.abs(got - ref.x) < 0.01 * std), (got - ref.x) / std
        assert fit.nfev <= 5


def test_psf_fit_converges_from_a_poor_seed():
    # 0.8 px off in x and 0.45 px in y: the Gauss-Newton steps (or their fallback) still land.
    bg = 200 + 5 * np.random.default_rng(3).standard_normal((30, 11))
    x_ref, y0 = 15.37, 5.2
    cube = _track_cube(x_ref, y0, 300.0, bg=bg)
    fit = fit_track_psf(cube, TIMES, _seed(x_ref, y0, dx=0.8, dy=0.45), noise_sigma=1.0)
    assert fit.success
    assert fit.x0 == pytest.approx(x_ref, abs=1e-5)
    assert fit.y0 == pytest.approx(y0, abs=1e-5)


@pytest.mark.parametrize("mode", ["estimate", "fixed"])
def test_psf_fit_with_frame_offsets_and_saturated_pixels_is_exact_without_noise(mode):
    # Stray light adds a level that changes from frame to frame; saturated pixels are left out.
    # Held from the line fit's seed ("fixed"), the Gauss-Newton iterations end with a step
    # after their last evaluation: the backgrounds and chi-square are still the solution's.
    bg = 200 + 5 * np.random.default_rng(4).standard_normal((30, 11))
    x_ref, y0 = 15.37, 5.3
    cube = _track_cube(x_ref, y0, 3000.0, bg=bg)
    cube += np.linspace(0.0, 40.0, 24)[:, None, None]
    peak = cube.max()
    fit = fit_track_psf(cube, TIMES, _seed(x_ref, y0), noise_sigma=1.0,
                        saturation=0.8 * peak,  # clips the brightest pixels of some frames
                        config=PsfFitConfig(psf_mode=mode))
    assert fit.chi2 < 1e-4
    assert fit.success
    assert fit.x0 == pytest.approx(x_ref, abs=1e-6)
    assert fit.y0 == pytest.approx(y0, abs=1e-6)
    np.testing.assert_allclose(fit.backgrounds - fit.backgrounds.mean(),
                               np.linspace(0.0, 40.0, 24) - 20.0, atol=1e-6)


def _staircase_track():
    """A line whose outliers come to light one per refit: each hides behind a larger one."""
    x = 100.0 + V * (TIMES - T_REF) + np.random.default_rng(5).normal(0, 0.02, 24)
    y = np.full(24, 50.3) + np.random.default_rng(6).normal(0, 0.02, 24)
    for k, dx in enumerate((20.0, 8.0, 3.5, 1.6, 0.8, 0.45)):
        x[k] += dx  # bunched at the start, so each bends the line towards the next
    return x, y


@pytest.mark.parametrize("max_iter", [1, 2, 3, 5, 7])
def test_lsf_line_inliers_and_rms_are_one_fit_when_the_refits_run_out(max_iter):
    # The staircase needs 7 fits (6 rejections, one per refit, and a last fit that rejects
    # nothing more): with fewer allowed (the default 5 among them) the rejection is cut short,
    # and the line, its residuals, its RMS and its inlier mask must still be one fit.
    x, y = _staircase_track()
    fit = fit_track_lsf(TIMES, x, y, max_iter=max_iter)
    ref = fit_track_lsf(TIMES, x, y, max_iter=50)
    assert ref.inliers[6:].all() and not ref.inliers[:6].any()
    assert (fit.inliers.sum() > ref.inliers.sum()) == (max_iter < 7)
    tt = TIMES - T_REF
    vx, bx = np.polyfit(tt[fit.inliers], x[fit.inliers], 1)
    vy, by = np.polyfit(tt[fit.inliers], y[fit.inliers], 1)
    assert (fit.x0, fit.vx, fit.y0, fit.vy) == pytest.approx((bx, vx, by, vy), abs=1e-9)
    np.testing.assert_allclose(fit.residual_x, x - fit.at(TIMES)[0], atol=1e-12)
    np.testing.assert_allclose(fit.residual_y, y - fit.at(TIMES)[1], atol=1e-12)
    assert fit.rms == pytest.approx(np.sqrt(np.mean(fit.residual_x[fit.inliers] ** 2
                                                    + fit.residual_y[fit.inliers] ** 2)))


def test_psf_fit_says_why_it_did_not_converge():
    x_ref, y0 = 15.2, 5.3
    cube = _track_cube(x_ref, y0, 300.0, sigma_n=2.0, bg=np.full((30, 11), 200.0))
    fit = fit_track_psf(cube, TIMES, _seed(x_ref, y0), noise_sigma=2.0,
                        config=PsfFitConfig(max_nfev=1))
    assert not fit.success
    assert "Levenberg-Marquardt" in fit.message and "evaluations" in fit.message
    converged = fit_track_psf(cube, TIMES, _seed(x_ref, y0), noise_sigma=2.0)
    assert converged.success and converged.message == ""
