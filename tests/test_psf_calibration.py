"""PSF calibration from many sequences without truth (giirs.psf_calibration, giirs calibrate).

The sequences carry an elliptical Gaussian (sigma_x 0.27, sigma_y 0.36 px) rendered by brute
force (tests/psf_render.py, not giirs.psf) at random y phases: one sequence ties the y width to
the y position, the pool of them does not. The calibration must recover both widths, say what
it was built from, refuse bad files clearly, and take the calibrated fit's y error well below
that of the per-sequence estimate.
"""

import dataclasses
import json

import numpy as np
import pytest
from psf_render import TIMES, V, gaussian, pasted_sequences, target_y_errors

from giirs import instrument
from giirs.cli import main
from giirs.pipeline import PipelineConfig, process
from giirs.psf_calibration import (
    CIRCULAR_TEST_CHI2,
    FORMAT_VERSION,
    PsfCalibration,
    PsfCalibrationError,
    build_calibration,
    circular_width,
    pool_widths,
)
from giirs.sequence import write_sequence
from giirs.width_profile import profile_y_width, star_region, summed_chi2

SIGMA_X, SIGMA_Y = 0.27, 0.36
ENERGY = float(instrument.star_energy(5.0))
X_AT_REF = 120.0


def _sequences(n, sigma_n=3.0, seed=0, density=None):
    """Full-size sequences with the star's rendered stamp pasted in (tests/psf_render.py)."""
    density = gaussian(SIGMA_X, SIGMA_Y) if density is None else density
    return pasted_sequences(n, density, ENERGY, sigma_n=sigma_n, seed=seed, prefix="ell")


@pytest.fixture(scope="module")
def sequences():
    return _sequences(14)


@pytest.fixture(scope="module")
def calibration(sequences):
    return build_calibration(sequences[0])


def test_pooled_widths_recover_an_elliptical_psf_without_truth(calibration):
    assert calibration.model == "gaussian"  # the core + halo does not pay for itself here
    assert calibration.n_sequences == 14
    assert calibration.sigma_x == pytest.approx(SIGMA_X, abs=4 * calibration.sigma_x_err + 2e-3)
    assert calibration.sigma_y == pytest.approx(SIGMA_Y, abs=4 * calibration.sigma_y_err + 2e-3)
    assert calibration.sigma_y_err < 0.01
    assert calibration.inputs == tuple(f"ell_{k:02d}" for k in range(14))


def test_a_circular_psf_is_calibrated_with_one_width_from_both_axes():
    """Pooled x and y widths that agree within CIRCULAR_TEST_CHI2 become one width with the
    information of both axes (the y width alone is known several times worse); the
    elliptical fixture above keeps its two widths (its z2 is in the thousands)."""
    seqs, _ = _sequences(6, seed=2, density=gaussian(SIGMA_X, SIGMA_X))
    cal = build_calibration(seqs)
    assert cal.model == "gaussian" and cal.sigma_x == cal.sigma_y
    assert cal.sigma_x == pytest.approx(SIGMA_X, abs=4 * cal.sigma_x_err + 2e-3)
    mean = np.array([0.2701, 0.2720])
    cov = np.array([[1e-8, 0.0], [0.0, 4e-6]])  # y known 20x worse than x
    sigma, error, z2 = circular_width(mean, cov)
    assert sigma == pytest.approx((0.2701 / 1e-8 + 0.2720 / 4e-6) / (1 / 1e-8 + 1 / 4e-6))
    assert error == pytest.approx((1 / 1e-8 + 1 / 4e-6) ** -0.5)
    assert z2 == pytest.approx(0.0019**2 / (1e-8 + 4e-6))
    assert z2 < CIRCULAR_TEST_CHI2 and circular_width(mean, cov / 100)[2] > CIRCULAR_TEST_CHI2


def test_the_y_width_is_the_minimum_of_the_held_fits_summed_chi_square():
    """profile_y_width lands where a scan of summed_chi2 has its minimum, the chi-square grows
    by one at its error, and for a narrow PSF (0.20 px, where the pooled per-sequence
    estimates are biased: docs/psf_mismatch.md) it is the true width within its errors."""
    seqs, _ = _sequences(6, sigma_n=2.0, seed=3, density=gaussian(0.2, 0.2))
    base = PipelineConfig()
    config = dataclasses.replace(base, psf=dataclasses.replace(
        base.psf, psf_mode="estimate_xy", width_test_chi2=None, halo_test_chi2=None))
    regions = [star_region(s, process(s, config).stars[0].fit) for s in seqs]
    psf = dataclasses.replace(config.psf, sigma_psf=0.2)
    got = profile_y_width(regions, psf, 0.206, 0.002)  # started 3 steps off
    assert got is not None
    y, err = got
    scan = y + err * np.linspace(-2.0, 2.0, 9)
    chi2 = np.array([summed_chi2(regions, dataclasses.replace(psf, sigma_y_psf=v))
                     for v in scan])
    assert int(np.argmin(chi2)) == 4
    # +- err: +1 (the profile is not quite a parabola: 0.97 and 1.30 here)
    assert chi2[[2, 6]] - chi2[4] == pytest.approx([1.0, 1.0], abs=0.4)
    assert y == pytest.approx(0.2, abs=3 * err + 1e-3)


def test_the_calibrated_fit_beats_the_per_sequence_estimate_on_y(sequences, calibration):
    seqs, truth = sequences
    rms, stars = target_y_errors(seqs, truth, {
        "estimate": PipelineConfig(), "calibrated": calibration.apply(PipelineConfig())})
    for star, (x_ref, _) in zip(stars["calibrated"], truth, strict=True):
        # the calibrated widths held: these stars' data do not ask for another scale
        assert star.extra["psf"]["mode"] == "fixed"
        assert star.extra["psf"]["sigma_y"] == pytest.approx(calibration.sigma_y)
        assert star.extra["misfit"]["flagged"] is False
        # the x0 at t_ref is the true x there (t_ref the mean frame time)
        assert star.fit.x0 == pytest.approx(x_ref + V * (star.fit.t_ref - TIMES.mean()),
                                            abs=0.02)
    # a circular width cannot fit both axes: its y bias is several times the calibrated error
    assert rms["calibrated"] < 0.5 * rms["estimate"], rms
    assert rms["calibrated"] < 0.01, rms


def test_file_round_trip_and_validation(tmp_path, calibration):
    path = calibration.save(tmp_path / "psf.json")
    doc = json.loads(path.read_text())
    assert doc["format_version"] == FORMAT_VERSION and doc["model"] == "gaussian"
    assert doc["built_from"]["n_sequences"] == 14 and doc["built_from"]["giirs_version"]
    assert doc["built_from"]["config"]["psf"]["sigma_psf"] == 0.3
    back = PsfCalibration.load(path)
    assert back.sigma_y == calibration.sigma_y and back.inputs == calibration.inputs
    applied = back.apply()
    assert applied.psf.psf_mode == "estimate" and applied.psf.sigma_y_psf == back.sigma_y
    relative = max(back.sigma_x_err / back.sigma_x, back.sigma_y_err / back.sigma_y)
    assert applied.psf.sigma_prior_px == pytest.approx(back.sigma_x * relative)
    assert applied.psf.halo_test_chi2 is None
    for change, message in (
        ({"format_version": 99}, "format_version must be 1"),
        ({"model": "airy"}, "model must be one of"),
        ({"parameters": {**doc["parameters"], "sigma_y": -0.3}}, "parameters.sigma_y"),
        ({"parameters": {**doc["parameters"], "sigma_x": "wide"}}, "finite number"),
        ({"built_from": {**doc["built_from"], "n_sequences": 0}}, "n_sequences"),
    ):
        bad = tmp_path / "bad.json"
        bad.write_text(json.dumps({**doc, **change}))
        with pytest.raises(PsfCalibrationError, match=message) as info:
            PsfCalibration.load(bad)
        assert str(bad) in str(info.value)
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(PsfCalibrationError, match="cannot read"):
        PsfCalibration.load(tmp_path / "broken.json")


def test_pool_widths_is_the_information_weighted_mean():
    widths = np.array([[0.3, 0.5], [0.32, 0.3]])
    covs = np.array([np.diag([1e-4, 1e-2]), np.diag([1e-4, 1e-4])])
    mean, cov = pool_widths(widths, covs)
    assert mean[0] == pytest.approx(0.31)
    assert mean[1] == pytest.approx((0.5 / 1e-2 + 0.3 / 1e-4) / (1 / 1e-2 + 1 / 1e-4))
    assert cov[1, 1] == pytest.approx(1 / (1 / 1e-2 + 1 / 1e-4))


def test_calibrate_and_process_commands(tmp_path, sequences, capsys):
    folder = tmp_path / "in"
    folder.mkdir()
    for seq in sequences[0][:5]:
        write_sequence(seq, folder / f"{seq.seq_id}.npz")
    (folder / "junk.npz").write_bytes(b"not a sequence")
    out = tmp_path / "psf.json"
    assert main(["calibrate", str(folder), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "junk.npz" in err
    cal = PsfCalibration.load(out)
    assert cal.inputs == tuple(f"ell_{k:02d}.npz" for k in range(5))
    assert cal.sigma_y == pytest.approx(SIGMA_Y, abs=0.03)
    assert main(["process", str(folder / "ell_00.npz"), "--out", str(tmp_path / "res"),
                 "--psf", str(out), "--workers", "1", "--no-progress"]) == 0
    record = json.loads(next((tmp_path / "res").glob("*.result.json")).read_text())
    assert record["stars"][0]["psf"]["sigma_y"] == pytest.approx(cal.sigma_y)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format_version": 0}))
    assert main(["process", str(folder / "ell_00.npz"), "--out", str(tmp_path / "res2"),
                 "--psf", str(bad)]) == 2
    assert "format_version" in capsys.readouterr().err
    assert main(["calibrate", "--out", str(out)]) == 2


def test_calibrating_files_over_two_worker_processes_gives_the_calibration_in_memory(
        tmp_path, sequences, calibration):
    """The first pass over a real process pool, a bad file among the good ones, the regions
    of the profiles cut again from the files: the calibration of the same sequences in
    memory, to the last digit."""
    from giirs.psf_calibration import calibrate_files

    paths = []
    for seq in sequences[0]:
        paths.append(write_sequence(seq, tmp_path / f"{seq.seq_id}.npz"))
    (tmp_path / "junk.npz").write_bytes(b"not a sequence")
    paths.insert(3, tmp_path / "junk.npz")
    skipped = []
    found = calibrate_files(paths, workers=2, on_skip=skipped.append)
    assert len(skipped) == 1 and "junk.npz" in skipped[0]

    def fields(cal):
        doc = cal.to_dict()
        doc["built_from"] = {k: v for k, v in doc["built_from"].items()
                             if k not in ("created", "inputs")}
        return doc

    assert fields(found) == fields(calibration)
    assert found.inputs == tuple(f"ell_{k:02d}.npz" for k in range(14))


def test_a_moffat_is_calibrated_as_core_and_halo_and_its_y_bias_goes():
    from psf_render import moffat

    # sigma_n 6: too noisy for one sequence to afford a core + halo of its own, so the
    # per-sequence estimate keeps one width and its y bias (a sine of the phase, ~0.025 px)
    seqs, truth = _sequences(10, sigma_n=6.0, density=moffat(0.7, 2.5), seed=3)
    cal = build_calibration(seqs)
    assert cal.model == "core_halo"
    assert cal.sigma_x < cal.halo_sigma and 0.1 < cal.halo_weight < 0.6
    rms, _ = target_y_errors(seqs, truth, {"estimate": PipelineConfig(),
                                           "calibrated": cal.apply(PipelineConfig())})
    assert rms["calibrated"] < 0.4 * rms["estimate"], rms
    doc = cal.to_dict()
    assert doc["model"] == "core_halo" and "halo_weight" in doc["parameters"]


def test_a_calibration_error_does_not_flag_a_star_whose_data_pin_its_width():
    # A bright star with little noise pins its width far tighter than a calibration from
    # noisy sequences does. A calibration 1.5 of its standard errors off the true width
    # (0.5 %) must not make that star a misfit: its data move the width within the prior.
    # Held at the same wrong width the fit is flagged, which shows the test can fail.
    density = gaussian(SIGMA_X, SIGMA_X)
    seqs, truth = _sequences(3, sigma_n=0.5, seed=5, density=density)
    err = SIGMA_X * 0.0033
    cal = PsfCalibration(SIGMA_X + 1.5 * err, SIGMA_X + 1.5 * err, err, err, 20)
    held = dataclasses.replace(PipelineConfig().psf, psf_mode="fixed",
                               sigma_psf=cal.sigma_x, sigma_y_psf=cal.sigma_y)
    flagged = {"calibrated": [], "held": []}
    for seq, (_, y_true) in zip(seqs, truth, strict=True):
        for name, config in (("calibrated", cal.apply()),
                             ("held", dataclasses.replace(PipelineConfig(), psf=held))):
            star = process(seq, config).stars[0]
            flagged[name].append(star.extra["misfit"]["flagged"])
            if name == "calibrated":
                assert star.fit.y0 == pytest.approx(y_true, abs=0.003)
    assert not any(flagged["calibrated"]), flagged
    assert all(flagged["held"]), flagged


def test_the_profiles_refit_a_uniform_sample_of_at_most_max_profile_stars(monkeypatch):
    """A month of stars must not all be held and refitted: the reservoir keeps a uniform,
    seeded sample of a stream of unknown length, and makes only the items it keeps."""
    from giirs import psf_calibration

    made = []
    sample = psf_calibration.StarSample(50)
    for k in range(10_000):
        sample.offer(lambda k=k: made.append(k) or k)
    assert len(sample.items) == 50 and sample.seen == 10_000
    assert len(made) < 50 + 50 * np.log(10_000 / 50) * 1.5  # ~ size (1 + ln(n / size)) made
    # uniform: the kept indices' mean is the stream's within a few standard errors
    assert np.mean(sample.items) == pytest.approx(4999.5, abs=4 * 2887 / np.sqrt(50))
    again = psf_calibration.StarSample(50)
    for k in range(10_000):
        again.offer(lambda k=k: k)
    assert again.items == sample.items  # seeded: a calibration is reproducible
    # a calibration with the cap below its star count still profiles (on the sample)
    monkeypatch.setattr(psf_calibration, "MAX_PROFILE_STARS", 4)
    seqs, _ = _sequences(6, seed=2, density=gaussian(SIGMA_X, SIGMA_X))
    cal = build_calibration(seqs)
    assert cal.n_sequences == 6 and cal.sigma_x == pytest.approx(SIGMA_X, abs=0.01)
