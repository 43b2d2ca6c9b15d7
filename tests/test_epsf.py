"""The effective PSF (giirs.epsf) and the tilted Gaussian calibration it carries.

Truths: scipy's B-spline design matrix for the closed-form basis; finite differences for the
stamps' derivatives; the separable pixel-integrated Gaussian of giirs.psf (closed form) for an
untilted Gaussian's effective PSF; and tracks rendered by brute force (tests/psf_render.py,
which does not call giirs) for the fits and the calibration.
"""

import dataclasses
import json

import numpy as np
import pytest
from psf_render import TIMES, V, pasted_sequences, render_track, target_y_errors
from scipy.interpolate import BSpline
from scipy.special import ndtr

from giirs import instrument
from giirs.epsf import HeldPsf, cubic_basis, gaussian_epsf, lattice_basis
from giirs.fit import LineFit, PsfFitConfig, fit_track_psf
from giirs.pipeline import PipelineConfig
from giirs.psf import smeared_pixel_fractions
from giirs.psf_calibration import PsfCalibration, PsfCalibrationError, build_calibration

SMEAR = V / 3.0  # the drift during the 1/3 s exposure of tests/psf_render.py
# a tilted ellipse: axes 0.35 and 0.25 px at 30 degrees from x
AXES, ANGLE = (0.35, 0.25), np.deg2rad(30.0)
COV = (np.array([[np.cos(ANGLE), -np.sin(ANGLE)], [np.sin(ANGLE), np.cos(ANGLE)]])
       @ np.diag(np.square(AXES))
       @ np.array([[np.cos(ANGLE), np.sin(ANGLE)], [-np.sin(ANGLE), np.cos(ANGLE)]]))
SX, SY = float(np.sqrt(COV[0, 0])), float(np.sqrt(COV[1, 1]))
RHO = float(COV[0, 1] / (SX * SY))


def tilted(u, v):
    inv = np.linalg.inv(COV)
    q = inv[0, 0] * u * u + 2 * inv[0, 1] * u * v + inv[1, 1] * v * v
    return np.exp(-0.5 * q) / (2 * np.pi * np.sqrt(np.linalg.det(COV)))


def test_the_basis_is_scipys_b_spline_design_matrix_and_its_derivative():
    h, half, n = 0.125, 4.0, 61
    rng = np.random.default_rng(0)
    x = np.r_[rng.uniform(-4.6, 4.6, 500), -4.0, 4.0, 3.999999]
    knots = -half + h * np.arange(-3, 2 * half / h + 4)  # 3 more either end: their bases cut
    values, slopes = cubic_basis(x, h, half, n)
    inside = np.abs(x) < half
    full = BSpline.design_matrix(x[inside], knots, 3).toarray()
    assert values[inside] == pytest.approx(full[:, 3:-3], abs=1e-13)
    deriv = BSpline(knots, np.eye(knots.size - 4), 3).derivative()(x[inside])
    assert slopes[inside] == pytest.approx(deriv[:, 3:-3], abs=1e-11)
    assert not values[~inside].any() and not slopes[~inside].any()
    # a row of pixels: the same numbers from the shifted pieces
    first = rng.uniform(-9.0, 2.0, 24)
    lat_v, lat_d = lattice_basis(first, 15, h, half, n)
    ref_v, ref_d = cubic_basis(first[:, None] + np.arange(15), h, half, n)
    assert lat_v == pytest.approx(ref_v, abs=1e-14) and lat_d == pytest.approx(ref_d, abs=1e-12)


def test_stamps_and_their_derivatives_along_the_star():
    epsf = gaussian_epsf(0.3, 0.26, 0.2, SMEAR)
    rng = np.random.default_rng(1)
    xc, yc = 100.0 + rng.uniform(0, 10, 24), 50.0 + rng.uniform(0, 1, 24)
    rows, cols = np.arange(97.0, 114.0), np.arange(47.0, 54.0)
    model, d_x, d_y = epsf.stamps(xc, yc, rows, cols)
    direct = epsf(rows[None, :, None] - xc[:, None, None], cols[None, None, :] - yc[:, None, None])
    assert model == pytest.approx(direct, abs=1e-15)
    step = 1e-6
    assert d_x == pytest.approx((epsf.stamps(xc + step, yc, rows, cols)[0]
                                 - epsf.stamps(xc - step, yc, rows, cols)[0]) / (2 * step),
                                abs=1e-7)
    assert d_y == pytest.approx((epsf.stamps(xc, yc + step, rows, cols)[0]
                                 - epsf.stamps(xc, yc - step, rows, cols)[0]) / (2 * step),
                                abs=1e-7)


def test_an_untilted_gaussian_is_the_closed_form_pixel_integral():
    """The rendered effective PSF of rho = 0 against giirs.psf's exact separable profile:
    within 1e-3 of the peak (5e-4 seen at these widths); unit integral and centroid at the star."""
    sx, sy = 0.3, 0.22
    epsf = gaussian_epsf(sx, sy, 0.0, SMEAR)
    assert epsf.integral() == pytest.approx(1.0, abs=1e-6)
    assert np.abs(epsf.centroid()) == pytest.approx([0, 0], abs=1e-9)
    rng = np.random.default_rng(2)
    for x, y in rng.uniform(0, 1, (20, 2)):
        rows, cols = np.arange(-4.0, 5.0), np.arange(-3.0, 4.0)
        edges_x, edges_y = rows[None, :] - 0.5, cols - 0.5
        px = smeared_pixel_fractions(np.array([[x - SMEAR / 2]]), np.array([[x + SMEAR / 2]]),
                                     edges_x, sx)[0]
        py = np.diff(ndtr((np.r_[edges_y, cols[-1] + 0.5] - y) / sy))
        exact = px[:, None] * py[None, :]
        got = epsf.stamps(np.array([x]), np.array([y]), rows, cols)[0][0]
        assert np.abs(got - exact).max() < 1e-3 * exact.max()


def _held_fit(cube, epsf=None, sigma=(0.3, 0.3), x_ref=14.0, y0=5.0):
    config = PsfFitConfig(psf_mode="fixed", sigma_psf=sigma[0], sigma_y_psf=sigma[1],
                          epsf=epsf, exposure=1.0 / 3.0, fit_background=False)
    t_ref = float(TIMES.mean())
    init = LineFit.unmeasured(LineFit(x_ref + 0.05, V, y0 + 0.04, 0.0, t_ref, np.zeros(24, bool),
                                      np.zeros(24), np.zeros(24), 0.0), 24)
    return fit_track_psf(cube, TIMES, init, noise_sigma=1.0, config=config)


def test_a_held_effective_psf_fits_a_tilted_ellipse_the_axis_aligned_gaussian_cannot():
    """A tilted ellipse rendered by brute force: the fit holding its effective PSF finds the
    track within 2e-3 px with residuals at the noise; the axis-aligned Gaussian of the same x
    and y widths misses y by several times that, and its misfit test says so."""
    rng = np.random.default_rng(3)
    energy = float(instrument.star_energy(5.0))
    errors = {"epsf": [], "gaussian": []}
    for y_phase in (-0.3, -0.1, 0.2, 0.4):
        cube = render_track(14.3, 5.0 + y_phase, energy, tilted, n_sub=16, n_t=12)
        cube = cube + rng.standard_normal(cube.shape)
        held = _held_fit(cube, HeldPsf("gaussian", SMEAR, SX, SY, RHO), y0=5.0 + y_phase,
                         x_ref=14.3)
        plain = _held_fit(cube, None, (SX, SY), y0=5.0 + y_phase, x_ref=14.3)
        assert held.psf_model == "epsf" and held.trust_record()["psf"]["model"] == "epsf"
        assert not held.misfit and plain.misfit
        assert held.chi2 / held.dof == pytest.approx(1.0, abs=0.1)
        for name, fit in (("epsf", held), ("gaussian", plain)):
            errors[name].append(np.hypot(fit.x0 - 14.3, fit.y0 - 5.0 - y_phase))
    assert max(errors["epsf"]) < 2e-3, errors
    assert max(errors["gaussian"]) > 3 * max(errors["epsf"]), errors


def test_configuration_with_a_held_psf_round_trips_small_and_is_checked():
    """The configuration names the held PSF by its few numbers (a task stays ~1 kB, not the
    effective PSF's 3721 coefficients); every value from a JSON form is checked."""
    held = HeldPsf("gaussian", SMEAR, 0.3, 0.3, 0.1)
    config = PipelineConfig(psf=PsfFitConfig(psf_mode="fixed", epsf=held))
    text = config.to_json()
    assert len(text) < 2 * len(PipelineConfig().to_json())
    again = PipelineConfig.from_dict(json.loads(text))
    assert again == config and hash(again.psf) == hash(config.psf)
    assert held.effective() is HeldPsf("gaussian", SMEAR, 0.3, 0.3, 0.1).effective()  # kept
    radial = HeldPsf.from_dict({"model": "radial", "smear_px": SMEAR, "widths": [0.2, 0.4],
                                "weights": [1.2, -0.2]})
    assert radial.effective().integral() == pytest.approx(1.0, abs=1e-6)
    with pytest.raises(ValueError, match="psf_mode must be 'fixed'"):
        PsfFitConfig(psf_mode="estimate", epsf=held)
    doc = dataclasses.asdict(held)
    for change, match in (({"correlation": 1.5}, "correlation"), ({"sigma_x": -1}, "sigma_x"),
                          ({"model": "table"}, "model"), ({"code": "import os"}, "unknown"),
                          ({"smear_px": float("nan")}, "smear_px")):
        with pytest.raises(ValueError, match=match):
            PsfFitConfig(psf_mode="fixed", epsf=doc | change)
    with pytest.raises(ValueError, match="summing to 1"):
        HeldPsf("radial", SMEAR, widths=(0.2, 0.4), weights=(0.5, 0.4))


def test_a_tilted_ellipse_is_calibrated_without_truth_and_its_y_error_goes(tmp_path):
    seqs, truth = pasted_sequences(10, tilted, float(instrument.star_energy(4.5)), sigma_n=2.0,
                                   seed=5, prefix="tilt")
    cal = build_calibration(seqs)
    assert cal.model == "gaussian"
    assert cal.correlation == pytest.approx(RHO, abs=0.01)
    assert (cal.sigma_x, cal.sigma_y) == pytest.approx((SX, SY), abs=3e-3)
    assert cal.smear_px == pytest.approx(SMEAR, rel=0.01)
    untilted = dataclasses.replace(cal, correlation=0.0)
    rms, stars = target_y_errors(seqs, truth, {"tilted": cal.apply(),
                                               "axis-aligned": untilted.apply()})
    for star in stars["tilted"]:
        assert star.extra["psf"]["model"] == "epsf"
        assert star.extra["misfit"]["flagged"] is False
    # (seen: 0.0009 against 0.0024 px)
    assert rms["tilted"] < 0.5 * rms["axis-aligned"] and rms["tilted"] < 2e-3, rms
    # the file keeps the tilt and checks it
    loaded = PsfCalibration.load(cal.save(tmp_path / "psf.json"))
    assert loaded.correlation == cal.correlation and loaded.smear_px == cal.smear_px
    doc = json.loads((tmp_path / "psf.json").read_text())
    doc["parameters"]["correlation"] = 1.5
    with pytest.raises(PsfCalibrationError, match="correlation"):
        PsfCalibration.from_dict(doc, "psf.json")
