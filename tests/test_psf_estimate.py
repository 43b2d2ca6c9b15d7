"""The PSF width estimated with the trajectory (PsfFitConfig.psf_mode), on brute-force renders.

The frames come from tests/psf_render.py (midpoint sums of the PSF density over sub-pixels and
instants), not from giirs.psf's closed forms: the fit's model and the data share no code.
"""

import numpy as np
import pytest
from psf_render import T_REF, TIMES, V, gaussian, render_track

from giirs.evaluate import trajectory_crlb
from giirs.fit import LineFit, PsfFitConfig, fit_track_psf
from giirs.psf import profile_derivatives

NAN = np.full(24, np.nan)
NO_CHOICE = PsfFitConfig(width_test_chi2=None)


def _seed(x_ref, y0, dx=0.06, dy=-0.05):
    return LineFit(x_ref + dx, V * 1.01, y0 + dy, 0.0, T_REF, np.ones(24, bool), NAN, NAN, 0.0)


def test_width_derivative_is_the_derivative():
    bounds = np.arange(-4, 5) - 0.5
    centres = np.array([[0.13], [-0.41]])
    for smear in (0.0, 0.43):
        for s in (0.22, 0.4):
            _, _, ds = profile_derivatives(centres, smear, bounds, s)
            hi = profile_derivatives(centres, smear, bounds, s + 1e-6)[0]
            lo = profile_derivatives(centres, smear, bounds, s - 1e-6)[0]
            np.testing.assert_allclose(ds, (hi - lo) / 2e-6, atol=1e-8)
            assert abs(ds.sum()) < 1e-6  # widening moves energy, it does not make any


@pytest.mark.parametrize("sigma_true", [0.22, 0.42])
def test_estimate_recovers_width_and_removes_the_y_bias_of_a_wrong_fixed_width(sigma_true):
    x_ref = 15.37
    for phase in (0.1, 0.3):
        y0 = 5.0 + phase
        cube = render_track(x_ref, y0, 1000.0, gaussian(sigma_true), n_sub=24, n_t=10) + 200.0
        fixed = fit_track_psf(cube, TIMES, _seed(x_ref, y0), noise_sigma=1.0,
                              config=PsfFitConfig(psf_mode="fixed"))
        est = fit_track_psf(cube, TIMES, _seed(x_ref, y0), noise_sigma=1.0, config=NO_CHOICE)
        assert est.success and est.psf_mode == "estimate"
        # the render's midpoint rule errs by ~1e-3 of a pixel's energy: the width to ~1 %
        assert est.psf_sigma[0] == pytest.approx(sigma_true, rel=0.01)
        assert abs(est.y0 - y0) < 2e-3 and abs(est.x0 - x_ref) < 2e-3
        assert abs(fixed.y0 - y0) > 8 * abs(est.y0 - y0)
        assert est.chi2 < 0.05 * fixed.chi2


def test_elliptical_widths_with_both_widths_free():
    x_ref = 15.1
    for phase in (0.15, 0.35):
        y0 = 5.0 + phase
        cube = render_track(x_ref, y0, 1000.0, gaussian(0.27, 0.36), n_sub=24, n_t=10) + 200.0
        fit = fit_track_psf(cube, TIMES, _seed(x_ref, y0), noise_sigma=1.0,
                            config=PsfFitConfig(psf_mode="estimate_xy"))
        assert fit.psf_sigma == pytest.approx((0.27, 0.36), abs=4e-3)
        assert abs(fit.y0 - y0) < 2e-3


def test_estimate_is_unbiased_at_its_bound_and_its_errors_say_so():
    # 40 noise draws of one brute-force render (sigma 0.4, y phase 0.3): the spread of y0 and
    # sigma against the bound with the width a nuisance, and the fit's own standard errors
    # (covariance scaled by the residuals) against that spread.
    x_ref, y0, energy, sigma_n, sigma_true = 15.2, 5.3, 400.0, 3.0, 0.4
    clean = render_track(x_ref, y0, energy, gaussian(sigma_true), n_sub=24, n_t=10) + 200.0
    rng = np.random.default_rng(5)
    fits = [fit_track_psf(clean + sigma_n * rng.standard_normal(clean.shape), TIMES,
                          _seed(x_ref, y0), noise_sigma=sigma_n, config=NO_CHOICE)
            for _ in range(40)]
    est = np.array([[f.x0, f.y0, f.psf_sigma[0]] for f in fits])
    reported = np.array([[f.position_sigma[0], f.position_sigma[2], f.psf_sigma_err[0]]
                         for f in fits])
    _, _, cov = trajectory_crlb(x_ref, y0, TIMES, energy, sigma_n, sigma_psf=sigma_true,
                                quantized=False, flux="free", psf="free")
    bound = np.sqrt(np.diag(cov))[[0, 2]]
    spread = est.std(axis=0, ddof=1)
    # n = 40: the sample standard deviation is within about +-25 % of the truth at 2 sigma
    assert np.all(spread[:2] > 0.75 * bound) and np.all(spread[:2] < 1.35 * bound), (spread,
                                                                                       bound)
    assert np.all(np.abs(est.mean(axis=0) - [x_ref, y0, sigma_true]) < 3 * spread / np.sqrt(40)
                  + 1e-3)
    ratio = reported.mean(axis=0) / spread
    assert np.all((ratio > 0.75) & (ratio < 1.35)), ratio


def test_model_choice_holds_the_width_when_the_data_do_not_ask_for_another():
    # Right width (0.3 px), a faint star: the two-standard-error test keeps the width fixed in
    # most fits (a Wald statistic of one degree of freedom exceeds 4 in 5 % of them); a width a
    # third wider is estimated in every one.
    x_ref, y0, sigma_n = 15.2, 5.25, 4.0
    rng = np.random.default_rng(2)
    modes = {}
    for sigma_true in (0.3, 0.4):
        clean = render_track(x_ref, y0, 250.0, gaussian(sigma_true), n_sub=24, n_t=10) + 200.0
        modes[sigma_true] = [fit_track_psf(clean + sigma_n * rng.standard_normal(clean.shape),
                                           TIMES, _seed(x_ref, y0), noise_sigma=sigma_n).psf_mode
                             for _ in range(30)]
    assert 18 <= modes[0.3].count("fixed") <= 30, modes[0.3]
    assert modes[0.4].count("estimate") == 30, modes[0.4]


def test_core_halo_model_is_chosen_for_a_moffat_and_removes_most_of_its_y_bias():
    from psf_render import moffat

    x_ref = 14.37
    for phase in (0.1, 0.3):
        y0 = 5.0 + phase
        cube = render_track(x_ref, y0, 1000.0, moffat(0.7, 2.5), n_sub=16, n_t=8) + 200.0
        single = fit_track_psf(cube, TIMES, _seed(x_ref, y0), noise_sigma=1.0,
                               config=PsfFitConfig(halo_test_chi2=None))
        fit = fit_track_psf(cube, TIMES, _seed(x_ref, y0), noise_sigma=1.0)
        assert single.psf_mode == "estimate" and single.misfit
        assert fit.psf_mode == "core_halo"
        assert fit.psf_sigma[0] < fit.psf_halo[0] and 0.1 < fit.psf_halo[1] < 0.6
        assert abs(fit.y0 - y0) < 0.003 and abs(fit.y0 - y0) < 0.25 * abs(single.y0 - y0)
        assert fit.chi2 < 0.1 * single.chi2
        assert fit.trust_record()["psf"]["model"] == "core_halo"


def test_core_halo_is_tried_where_the_chi_square_test_only_doubts_the_single_width(
        monkeypatch):
    # A fainter Moffat (20 noise draws): the single width's chi-square test gives p between
    # 1e-3 and 0.05 in many draws, where the core + halo still saves more than HALO_TEST_CHI2.
    # Gated at the misfit flag's p < 1e-3 the refit was tried in hardly any of them. The right
    # Gaussian never keeps a halo: the Bayesian criterion, not the gate, decides.
    from psf_render import moffat

    import giirs.fit as fit_module

    x_ref, y0, sigma_n = 14.37, 5.3, 4.0
    rng = np.random.default_rng(3)
    draws = {}
    for name, psf in (("moffat", moffat(0.7, 2.5)), ("gaussian", gaussian(0.3))):
        clean = render_track(x_ref, y0, 500.0, psf, n_sub=16, n_t=8) + 200.0
        draws[name] = [clean + sigma_n * rng.standard_normal(clean.shape) for _ in range(20)]

    def fits(name):
        return [fit_track_psf(c, TIMES, _seed(x_ref, y0), noise_sigma=sigma_n)
                for c in draws[name]]

    default = fits("moffat")
    right = fits("gaussian")
    monkeypatch.setattr(fit_module, "HALO_TRY_P_VALUE", fit_module.MISFIT_P_VALUE)
    gated = fits("moffat")

    def rms_y(fs):
        return float(np.sqrt(np.mean([(f.y0 - y0) ** 2 for f in fs])))

    halos = [sum(f.psf_mode == "core_halo" for f in fs) for fs in (default, gated, right)]
    assert halos[0] >= 7 and halos[1] <= 3 and halos[2] == 0, halos
    assert rms_y(default) < 0.8 * rms_y(gated), (rms_y(default), rms_y(gated))


@pytest.mark.parametrize("psf_mode", ["estimate", "estimate_xy", "core_halo"])
def test_every_psf_mode_survives_the_levenberg_marquardt_fallback(psf_mode):
    # one evaluation allowed: the Gauss-Newton steps give way to MINPACK at once
    cube = render_track(15.2, 5.3, 600.0, gaussian(0.3), n_sub=8, n_t=4) + 200.0
    fit = fit_track_psf(cube, TIMES, _seed(15.2, 5.3, dx=0.3), noise_sigma=1.0,
                        config=PsfFitConfig(psf_mode=psf_mode, max_nfev=1))
    assert "Levenberg-Marquardt" in fit.message
    assert np.isfinite(fit.x0) and np.isfinite(fit.chi2)
