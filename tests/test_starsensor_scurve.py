"""Pixel-frequency (S-curve) error: the sine model (2.41), its fit (2.42), calibration tables,
the correction, and the GIIRS calibration."""

import json

import numpy as np
import pytest

from giirs.starsensor.scurve import (
    CalibrationError,
    ScurveCalibration,
    fit_sine,
    pixel_phase,
    sine_error,
)

RNG = np.random.default_rng(31)


def _linear_lstsq(p, e):
    """Closed-form least squares of (2.41) in its linear form, an independent path."""
    basis = np.stack([np.sin(2 * np.pi * p), np.cos(2 * np.pi * p) - 1], -1)
    c, *_ = np.linalg.lstsq(basis, e, rcond=None)
    return np.hypot(*c), np.arctan2(c[1], c[0]) / (2 * np.pi)


@pytest.mark.parametrize("a,b", [(0.06, 0.0002), (-0.03, 0.1), (0.1, -0.2)])
def test_fit_recovers_the_model(a, b):
    p = np.linspace(0, 1, 21)
    f = fit_sine(p, sine_error(p, a, b))
    assert (f.amplitude, f.phase) == pytest.approx((a, b), abs=1e-9)
    assert f.rms_residual < 1e-10 and f.improvement == pytest.approx(1.0)
    assert sine_error(0.0, a, b) == 0.0  # (2.41) vanishes at the pixel centre


def test_fit_is_the_least_squares_optimum_with_noise():
    p = RNG.uniform(0, 1, 300)
    e = sine_error(p, 0.05, 0.03) + RNG.normal(0, 0.02, p.size)
    f = fit_sine(p, e)
    a, b = _linear_lstsq(p, e)
    # the linear form's (A, B) up to the sign convention (A, B) ~ (-A, B + 1/2)
    assert np.allclose(sine_error(p, f.amplitude, f.phase), sine_error(p, a, b), atol=1e-9)
    assert f.rms_residual == pytest.approx(np.sqrt(np.mean((e - sine_error(p, a, b)) ** 2)))


def _table(reference="true"):
    fits = {"x": [[fit_sine(np.linspace(0, 1, 9), sine_error(np.linspace(0, 1, 9), a, 0.01))]
                  for a in (0.02, 0.06)]}
    return ScurveCalibration.from_fits((1.0, 3.0), (0.0,), fits, reference=reference)


def test_correction_inverts_the_model_and_interpolates():
    cal = _table()
    x_true = 100 + RNG.uniform(-3, 3, 50)
    for m, a in ((1.0, 0.02), (3.0, 0.06), (2.0, 0.04)):  # 2.0: half way, the curve's mean
        x_meas = x_true + sine_error(pixel_phase(x_true), a, 0.01)
        assert cal.correct(x_meas, "x", m) == pytest.approx(x_true, abs=1e-10)
    assert np.isnan(cal.correct(np.array([np.nan, 1.0]), "x", 1.0)[0])
    # clamped outside the grid
    assert cal.parameters("x", 9.0)[0] == pytest.approx(0.06)
    meas = _table("measured")
    x = np.array([10.3, 11.7])
    assert meas.correct(x, "x", 1.0) == pytest.approx(x - sine_error(pixel_phase(x), 0.02, 0.01))


def test_calibration_file_round_trip_and_validation(tmp_path):
    cal = _table()
    path = cal.write(tmp_path / "cal.json")
    back = ScurveCalibration.read(path)
    assert back.magnitudes == cal.magnitudes and back.reference == "true"
    np.testing.assert_array_equal(back.amplitude["x"], cal.amplitude["x"])
    data = json.loads(path.read_text())
    assert data["format"] == "giirs-scurve" and data["version"] == 1
    for bad in ({**data, "format": "x"}, {**data, "version": 99},
                {**data, "axes": {"z": data["axes"]["x"]}}, {**data, "magnitudes": [3, 1]}):
        with pytest.raises(CalibrationError):
            ScurveCalibration.from_dict(bad)
    steep = {**data, "axes": {"x": {"amplitude_px": [[0.2], [0.2]],
                                    "phase_cycles": [[0.0], [0.0]]}}}
    with pytest.raises(CalibrationError, match="non-monotonic"):
        ScurveCalibration.from_dict(steep)  # x + E(x) cannot be inverted
    ScurveCalibration.from_dict({**steep, "reference": "measured"})  # fine: no inversion
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(CalibrationError, match="junk.json"):
        ScurveCalibration.read(tmp_path / "junk.json")


def test_chapter_experiment_saturated_star_is_a_sine():
    """2.5.3's 0 Mv star without noise: a sine fits its error curve to < 0.01 px."""
    from giirs.reproduce.chapter_scurve import pixel_sweep

    p, e = pixel_sweep(0.0, noisy=False)
    f = fit_sine(p, e)
    assert 0.02 < abs(f.amplitude) < 0.08
    assert abs(f.phase_rad) < 1e-6  # a symmetric spot on a symmetric pixel: B = 0
    assert f.rms_residual < 0.25 * f.rms_error


def test_giirs_calibration_matches_the_analytic_s_curve_and_corrects():
    """Without noise the y S-curve of the pipeline's line fit is Eq. 12's analytic one (sigma
    0.3 px: amplitude 0.054 px), and the correction removes most of the paper's y error on
    sequences the calibration did not see."""
    from giirs.centroid import com_phase_bias
    from giirs.simulate import SingleStarCase
    from giirs.starsensor.giirs_scurve import calibrate_giirs, correct_paper_track, target_errors

    cal = calibrate_giirs((5.0,), (0.0,), phases=6)
    d, m = com_phase_bias(0.3)
    analytic = fit_sine(pixel_phase(d), m - d)
    assert abs(cal.amplitude["y"][0, 0]) == pytest.approx(abs(analytic.amplitude), abs=0.003)
    before, after = [], []
    for k, frac in enumerate((0.13, 0.31, 0.77)):
        case = SingleStarCase(900 + k, 5.0, 0.0, frac, seed=3)
        errors = target_errors(case)
        rows = errors.frames
        before.append(abs(errors.line_y - errors.true_y))
        t = np.arange(len(rows)) / 3.0
        line = correct_paper_track(t, rows[:, 0], rows[:, 1], magnitude=5.0, sigma_n=0.3,
                                   calibration=cal, axes=("y",))
        after.append(abs(line.y0 - errors.true_y))
    assert np.mean(after) < 0.25 * np.mean(before)
