"""The simulator's PSF families (giirs.simulate.psf_families): pixel integrals against closed
forms and independent brute-force integration, energy, smear, specs, truth and speed."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from astropy.io import fits
from scipy.integrate import quad
from scipy.special import j0, j1

from giirs import psf as gauss
from giirs.cli import main
from giirs.simulate import BackgroundConfig, PixelStar, SceneConfig, simulate_scene
from giirs.simulate.psf_families import (
    FAMILIES,
    J11,
    AiryPsf,
    EllipticalPsf,
    GaussianPsf,
    HaloPsf,
    MoffatPsf,
    PsfSpecError,
    parse_psf_spec,
    psf_from_dict,
)
from giirs.simulate.psf_render import psf_stamps
from giirs.simulate.subsets import simulate_single_star, single_star_cases
from giirs.truth import read_truth

#: The issue's accuracy: every pixel integral exact to 1e-4 of the energy.
FLUX_TOL = 1e-4
#: What the quadrature reaches with its default step (measured worst 7e-7, Moffat beta 2).
QUAD_TOL = 2e-6
NOT_ALIGNED = (EllipticalPsf(0.35, 0.25, 30.0), MoffatPsf(0.69, 3.0), AiryPsf(0.87, 0.0),
               AiryPsf(0.87, 0.35))
ALL = (GaussianPsf(0.2), GaussianPsf(0.45), HaloPsf(0.3, 1.2, 0.1), *NOT_ALIGNED)


def _stamp(family, x=122.37, y=165.71, smear=0.0, **kw):
    hw = math.ceil(family.reach_px) + 1
    i0, j0, s = psf_stamps(family, np.array([x]), np.array([y]), np.array([smear]), hw, **kw)
    return int(i0[0]), int(j0[0]), s[0]


@pytest.mark.parametrize("smear", [0.0, 0.2, 0.434])
@pytest.mark.parametrize("sigma", [0.2, 0.3, 0.45])
def test_quadrature_matches_the_gaussian_closed_form(sigma, smear):
    exact = _stamp(GaussianPsf(sigma), smear=smear)[2]
    quadr = _stamp(GaussianPsf(sigma), smear=smear, quadrature=True)[2]
    assert np.abs(quadr - exact).max() < QUAD_TOL
    # the closed form of giirs.psf, the fit's own model
    i0, j0, px, py = gauss.spot_profiles(122.37, 165.71, sigma, smear_x=smear,
                                         half_width=math.ceil(7 * sigma) + 1)
    np.testing.assert_allclose(exact, np.outer(px, py), atol=1e-12)


def test_rotated_ellipse_against_brute_force_midpoint_sums():
    family = EllipticalPsf(0.35, 0.25, 30.0)
    i0, j0, stamp = _stamp(family)
    n = 400  # midpoint rule, 400 x 400 points per pixel: error ~ 1e-7
    h = (np.arange(n) + 0.5) / n - 0.5
    for di, dj in [(0, 0), (1, 0), (0, 1), (-1, 1), (1, -1)]:
        a, b = round(122.37) + di, round(165.71) + dj
        u = a + h[:, None] - 122.37
        v = b + h[None, :] - 165.71
        brute = float(family.intensity(u, v).mean())
        assert abs(stamp[a - i0, b - j0] - brute) < 1e-6


def test_ellipse_at_right_angles_is_the_separable_closed_form():
    a = _stamp(EllipticalPsf(0.35, 0.25, 90.0))[2]
    b = _stamp(EllipticalPsf(0.35, 0.25, 90.0 + 1e-9))[2]  # quadrature (not aligned)
    assert np.abs(a - b).max() < QUAD_TOL
    # rotating by 90 deg swaps the axes
    c = _stamp(EllipticalPsf(0.25, 0.35, 0.0))[2]
    np.testing.assert_allclose(a, c, atol=1e-15)


@pytest.mark.parametrize("family", NOT_ALIGNED, ids=lambda f: f.spec)
@pytest.mark.parametrize("smear", [0.0, 0.434])
def test_quadrature_converges(family, smear):
    coarse = _stamp(family, smear=smear)[2]
    fine = _stamp(family, smear=smear, quadrature=True, step_per_scale=0.25)[2]
    assert np.abs(coarse - fine).max() < QUAD_TOL


@pytest.mark.parametrize("family", [EllipticalPsf(0.35, 0.25, 30.0), AiryPsf(0.87, 0.35)],
                         ids=lambda f: f.spec)
def test_smear_is_the_time_average_of_still_spots(family):
    smear, hw = 0.434, math.ceil(family.reach_px) + 1
    i0, j0, smeared = psf_stamps(family, np.array([122.37]), np.array([165.71]),
                                 np.array([smear]), hw)
    offsets = (np.arange(64) + 0.5) / 64 - 0.5  # midpoint rule in time
    si, sj, still = psf_stamps(family, 122.37 + smear * offsets, np.full(64, 165.71),
                               np.zeros(64), hw + 2)
    avg = np.zeros_like(smeared[0])
    for k in range(64):  # each still stamp covers the smeared one; add its overlap
        a, b = i0[0] - si[k], j0[0] - sj[k]
        avg += still[k, a: a + avg.shape[0], b: b + avg.shape[1]] / 64
    assert np.abs(avg - smeared[0]).max() < 2e-5  # midpoint error ~ (L / 64)^2 / 24 * |P''|


@pytest.mark.parametrize("family", [GaussianPsf(0.2), GaussianPsf(0.45), HaloPsf(0.3, 1.2, 0.1),
                                    EllipticalPsf(0.35, 0.25, 30.0)], ids=lambda f: f.spec)
def test_gaussian_families_conserve_energy(family):
    assert abs(_stamp(family, smear=0.434)[2].sum() - 1.0) < 1e-9


def test_moffat_energy_between_the_discs_in_and_around_the_stamp():
    family = MoffatPsf(0.69, 3.0)
    _, _, stamp = _stamp(family)
    half = stamp.shape[1] / 2.0  # the stamp's square is +-half around the pixel centre
    tail = lambda r: (1.0 + r * r / family.alpha**2) ** (1.0 - family.beta)  # noqa: E731
    lo, hi = 1.0 - tail(half - 0.5), 1.0 - tail(math.sqrt(2.0) * (half + 0.5))
    assert lo - FLUX_TOL <= stamp.sum() <= hi + FLUX_TOL
    assert 1.0 - stamp.sum() < 1e-3


def test_airy_normalisation_is_rayleighs_encircled_energy():
    family = AiryPsf(0.87, 0.0)
    for radius in (0.5, 0.87, 2.0, 5.0):
        v = J11 * radius / family.first_zero
        ee = quad(lambda r: 2 * math.pi * r * family.radial(np.array(r)), 0, radius,
                  limit=200)[0]
        assert abs(ee - (1.0 - j0(v) ** 2 - j1(v) ** 2)) < 1e-8


def test_obstructed_airy_has_unit_energy_and_its_stamp_what_lies_inside():
    family = AiryPsf(0.87, 0.35)
    k = J11 / family.first_zero
    # energy inside radius R, by quadrature in v up to 400 rings; beyond, the mean of
    # [2 J1 / v]^2 terms falls as 8 / (pi v^3): the tail is 4 / (pi v (1 - eps^2)) in energy
    ee = lambda r: quad(lambda s: 2 * math.pi * s * family.radial(np.array(s)), 0, r,  # noqa
                        limit=2000)[0]
    v_big = 400 * math.pi
    tail = 4.0 / (math.pi * v_big * (1 - family.obstruction**2)) / (1 - family.obstruction**2)
    assert abs(ee(v_big / k) + tail - 1.0) < 2e-3
    _, _, stamp = _stamp(family)
    half = stamp.shape[1] / 2.0
    assert ee(half - 0.5) - FLUX_TOL <= stamp.sum() <= ee(math.sqrt(2) * (half + 0.5)) + FLUX_TOL


@pytest.mark.parametrize("family", ALL, ids=lambda f: f.spec)
def test_spec_and_dict_round_trip(family):
    assert parse_psf_spec(family.spec) == family
    assert psf_from_dict(json.loads(json.dumps(family.to_dict()))) == family
    assert family.to_dict()["family"] in FAMILIES


@pytest.mark.parametrize("text, what", [
    ("foo:1", "unknown PSF family"), ("gaussian", "takes 1"), ("gaussian:1,2", "takes 1"),
    ("elliptical:0.3,0.2", "takes 3"), ("airy:0.8,0.1,3", "1 to 2"), ("gaussian:x", "numbers"),
    ("gaussian:-1", "positive"), ("moffat:0.5,1", "beta"), ("airy:1,1", "obstruction"),
    ("halo:0.3,1,1.5", "fraction"),
])
def test_bad_specs_say_what_is_wrong(text, what):
    with pytest.raises(PsfSpecError, match=what):
        parse_psf_spec(text)


def test_bad_dicts_are_refused():
    with pytest.raises(ValueError, match="family"):
        psf_from_dict({"family": "nope"})
    with pytest.raises(ValueError, match="no parameter"):
        psf_from_dict({"family": "gaussian", "sigma": 0.3, "beta": 2})


def test_widths():
    assert GaussianPsf(0.3).width_px == pytest.approx(0.3)
    assert MoffatPsf(0.69, 3.0).width_px == pytest.approx(0.3, abs=0.005)
    # Airy FWHM 1.029 lambda / D = 1.029 / 1.22 of the first-zero radius
    assert AiryPsf(1.0).fwhm_px == pytest.approx(1.029 / 1.2197, rel=2e-3)
    # the obstruction narrows the core
    assert AiryPsf(1.0, 0.35).fwhm_px < AiryPsf(1.0).fwhm_px


# ---------------------------------------------------------------- in the simulator


def test_gaussian_family_renders_exactly_like_the_default():
    case = single_star_cases([5.0], [4.0], [0.37])[0]
    a, _ = simulate_single_star(case)
    b, truth = simulate_single_star(case, psf=GaussianPsf(0.3))
    np.testing.assert_array_equal(a.frames, b.frames)
    assert truth.params["psf"] == {"family": "gaussian", "sigma": 0.3}


@pytest.mark.parametrize("family", NOT_ALIGNED[:2] + NOT_ALIGNED[3:], ids=lambda f: f.spec)
def test_noiseless_sequence_holds_the_stamps_and_is_fast(family):
    config = SceneConfig(background=BackgroundConfig.noiseless(), psf=family)
    star = PixelStar(122.8, 165.3, 5.0)
    base, _ = simulate_scene([], config, seed=1)
    simulate_scene([star], config, seed=1)
    t = time.perf_counter()
    seq, truth = simulate_scene([star], config, seed=1)
    elapsed = time.perf_counter() - t
    signal = seq.frames.astype(float) - base.frames
    np.testing.assert_allclose(signal.sum(axis=(1, 2)), truth.stars[0].flux, rtol=1e-6)
    assert psf_from_dict(truth.params["psf"]) == family
    assert truth.params["psf_sigma"] is None
    assert elapsed < 1.0  # ~0.05-0.3 s; the issue asks well under 1 s


def test_cli_psf_goes_into_the_truth_only(tmp_path):
    code = main(["simulate", "single", "--psf", "elliptical:0.35,0.25,30", "--smear", "0.5",
                 "--out", str(tmp_path)])
    assert code == 0
    truth = read_truth(tmp_path / "single.truth.json")
    assert truth.params["psf"] == {"family": "elliptical", "sigma_a": 0.35, "sigma_b": 0.25,
                                   "angle": 30.0}
    assert truth.params["exposure_s"] == pytest.approx(0.5 / 3.0)
    with fits.open(tmp_path / "single.fits") as hdul:
        text = " ".join(repr(h.header) for h in hdul).lower()
    assert "psf" not in text and "ellip" not in text and "sigma" not in text


@pytest.mark.parametrize("argv", [["--psf", "airy:0"], ["--psf", "cone:1"],
                                  ["--smear", "1.5"], ["--smear", "0.5", "--exposure", "0.1"]])
def test_cli_bad_psf_or_smear_is_a_usage_error(tmp_path, argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "single", *argv, "--out", str(tmp_path)])
    assert exc.value.code == 2
    assert "error" in capsys.readouterr().err
