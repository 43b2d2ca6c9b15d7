"""The radial-profile calibration (giirs.radial_profile): a circular PSF as a sum of Gaussians.

Truths: the closed-form Gaussian for the ladder's reach; the effective PSF rendered from the
profile's own intensity (a second code path) for the linear mixture; and obstructed Airy
tracks rendered by brute force (tests/psf_render.py, which does not call giirs) for the
calibration, whose stars' true positions are known.
"""

import json

import numpy as np
import pytest
from psf_render import airy, pasted_sequences, target_y_errors

from giirs import instrument
from giirs.epsf import EffectivePsf, mixture_epsf
from giirs.pipeline import PipelineConfig
from giirs.psf_calibration import PsfCalibration, PsfCalibrationError, build_calibration
from giirs.radial_profile import RADIAL_WIDTHS_PX, start_weights


def _gauss(r, s):
    return np.exp(-0.5 * (r / s) ** 2) / (2 * np.pi * s * s)


def test_a_gaussian_between_two_rungs_is_a_sum_of_the_ladder():
    r = np.linspace(0.0, 4.0, 401)
    for sigma in (0.2, 0.3, 0.45):
        w = start_weights(lambda x, s=sigma: _gauss(x, s))
        assert w.sum() == pytest.approx(1.0, abs=1e-12)
        fitted = sum(wj * _gauss(r, s) for wj, s in zip(w, RADIAL_WIDTHS_PX, strict=True))
        assert np.abs(fitted - _gauss(r, sigma)).max() < 1e-3 * _gauss(0.0, sigma)


def test_the_mixtures_effective_psf_is_that_of_its_intensity():
    w = np.array([0.0, 0.2, 0.5, 0.6, -0.4, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    w[-1] = 1.0 - w[:-1].sum()
    smear = 0.43
    mixed = mixture_epsf(w, smear, RADIAL_WIDTHS_PX)
    direct = EffectivePsf.from_intensity(
        lambda u, v: sum(wj * _gauss(np.hypot(u, v), s)
                         for wj, s in zip(w, RADIAL_WIDTHS_PX, strict=True)), smear)
    assert mixed.integral() == pytest.approx(1.0, abs=1e-6)
    assert mixed.coefficients == pytest.approx(direct.coefficients, abs=1e-9)
    with pytest.raises(ValueError, match="weights"):
        mixture_epsf(w[:-1], smear, RADIAL_WIDTHS_PX)


def _airy_sequences(n, seed):
    return pasted_sequences(n, airy(0.87, 0.35), float(instrument.star_energy(4.5)),
                            sigma_n=2.0, seed=seed, prefix="airy")


def test_an_airy_pattern_is_calibrated_as_a_radial_profile_and_its_y_error_goes(tmp_path):
    """12 brute-force obstructed Airy sequences: the criterion takes the radial profile over
    the core + halo, its ring appears as a negative weight, and on 8 other sequences the
    calibrated y errors fall well below the per-sequence estimate's."""
    cal = build_calibration(_airy_sequences(12, seed=7)[0])
    assert cal.model == "radial", cal.describe()
    assert min(cal.radial_weights) < 0 and sum(cal.radial_weights) == pytest.approx(1.0)
    assert cal.smear_px == pytest.approx(float(instrument.drift_velocity(0.0)) / 3.0, rel=0.01)
    seqs, truth = _airy_sequences(8, seed=8)
    rms, stars = target_y_errors(seqs, truth, {"estimate": PipelineConfig(),
                                               "radial": cal.apply()})
    for star in stars["radial"]:
        assert star.extra["psf"]["model"] == "epsf"
        assert star.extra["misfit"]["flagged"] is False
    # (seen: 0.0018 against 0.0085 px)
    assert rms["radial"] < 0.4 * rms["estimate"] and rms["radial"] < 3e-3, rms
    # the file keeps the profile; a profile that does not sum to one is refused
    path = cal.save(tmp_path / "psf.json")
    loaded = PsfCalibration.load(path)
    assert loaded.radial_weights == cal.radial_weights and loaded.smear_px == cal.smear_px
    assert loaded.apply() == cal.apply()
    doc = json.loads(path.read_text())
    doc["parameters"]["radial_weights"][0] += 0.1
    with pytest.raises(PsfCalibrationError, match="sum to 1"):
        PsfCalibration.from_dict(doc, "psf.json")
    doc["parameters"]["radial_weights"] = doc["parameters"]["radial_weights"][:-1]
    with pytest.raises(PsfCalibrationError, match="one entry each"):
        PsfCalibration.from_dict(doc, "psf.json")
