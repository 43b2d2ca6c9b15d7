"""The misfit flag of the PSF fit (a chi-square test of its pixel residuals, MISFIT_P_VALUE).

Small versions of the rates in docs/psf.md, on brute-force renders (tests/psf_render.py): the
flag must fire on sequences whose PSF is 30 % off a width held at 0.3 px (M <= 5.5,
sigma_n <= 6) and stay silent when the model is right; the record carries the test.
"""

import numpy as np
import pytest
from psf_render import T_REF, TIMES, V, gaussian, render_track

from giirs import instrument
from giirs.fit import MISFIT_P_VALUE, LineFit, PsfFitConfig, fit_track_psf
from giirs.pipeline import process
from giirs.simulate.subsets import SingleStarCase, simulate_single_star

NAN = np.full(24, np.nan)
FIXED = PsfFitConfig(psf_mode="fixed")


def _fits(sigma_true, magnitude, sigma_n, n, config, seed=0, shot_gain=None):
    """n fits of noisy draws (2 y phases) of a brute-force render, integer counts."""
    rng = np.random.default_rng(seed)
    energy = float(instrument.star_energy(magnitude))
    out = []
    for phase in (0.12, 0.37):
        x_ref, y0 = 15.3, 5.0 + phase
        clean = render_track(x_ref, y0, energy, gaussian(sigma_true), n_sub=24, n_t=10)
        for _ in range(n // 2):
            star = rng.poisson(clean * shot_gain) / shot_gain if shot_gain else clean
            cube = np.round(200.0 + star + sigma_n * rng.standard_normal(clean.shape))
            seed_fit = LineFit(x_ref + 0.05, V, y0 - 0.04, 0.0, T_REF, np.ones(24, bool), NAN,
                               NAN, 0.0)
            noise = float(np.sqrt(sigma_n**2 + instrument.ROUNDING_VARIANCE))
            out.append(fit_track_psf(cube, TIMES, seed_fit, noise_sigma=noise, config=config))
    return out


@pytest.mark.parametrize("sigma_true", [0.21, 0.39])
def test_flag_fires_when_the_held_width_is_30_percent_off(sigma_true):
    fits = _fits(sigma_true, 5.5, 6.0, 20, FIXED, seed=1)  # the hardest corner of the goal
    assert sum(f.misfit for f in fits) >= 19


@pytest.mark.parametrize("magnitude, sigma_n", [(4.5, 4.0), (6.0, 6.0), (7.0, 10.0)])
def test_flag_is_silent_when_the_model_is_right(magnitude, sigma_n):
    # (brighter stars would see the render's own midpoint error, ~1e-4 of the width: the
    # pipeline's rates on exact renders are in docs/psf.md)
    for config in (FIXED, PsfFitConfig()):
        fits = _fits(0.3, magnitude, sigma_n, 20, config, seed=2)
        # p-values of a right model are uniform: none of 20 below 1e-3 (P = 98 %), and their
        # median near 1/2
        assert sum(f.misfit for f in fits) == 0
        assert 0.2 < np.median([f.p_value for f in fits]) < 0.8


def test_shot_noise_enters_the_test_through_the_gain():
    # a star with Poisson noise (gain 0.5 e-/count: the photon noise dominates in its pixels):
    # without the gain the test takes the photon noise for misfit; with it the right model passes
    gain = 0.5
    plain = _fits(0.3, 4.5, 2.0, 10, FIXED, seed=3, shot_gain=gain)
    with_gain = _fits(0.3, 4.5, 2.0, 10, PsfFitConfig(psf_mode="fixed", shot_noise_gain=gain),
                      seed=3, shot_gain=gain)
    assert all(f.misfit for f in plain)
    assert not any(f.misfit for f in with_gain)


def test_the_record_says_how_far_to_trust_the_fit():
    case = SingleStarCase(3, 5.0, 4.0, 0.3, seed=4)
    seq, truth = simulate_single_star(case, psf_sigma=0.39)
    for config, flagged, mode in ((None, False, "estimate"),
                                  (FIXED, True, "fixed")):
        from giirs.pipeline import PipelineConfig

        star = process(seq, PipelineConfig() if config is None else
                       PipelineConfig(psf=config)).to_dict()["stars"][0]
        assert star["misfit"]["flagged"] is flagged
        assert star["misfit"]["threshold"] == MISFIT_P_VALUE
        assert star["misfit"]["dof"] > 1000 and star["misfit"]["chi2"] > 0
        assert star["psf"]["mode"] == mode
        if mode == "estimate":
            assert star["psf"]["sigma"] == pytest.approx(0.39, abs=5 * star["psf"]["sigma_err"])
            # the reported position errors cover the truth
            y_true = float(np.mean(truth.stars[0].y))
            assert abs(star["fit"]["y0"] - y_true) < 4 * star["position_sigma"]["y0"]
        else:
            assert star["psf"]["sigma"] == 0.3 and star["psf"]["sigma_err"] is None
        assert set(star["position_sigma"]) == {"x0", "vx", "y0", "vy"}
