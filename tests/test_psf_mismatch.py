"""``giirs reproduce psf-mismatch`` and the bound of any PSF family (giirs.reproduce.psf_bound)."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from giirs.evaluate import trajectory_crlb
from giirs.reproduce import REGISTRY, load
from giirs.reproduce import psf_mismatch as pm
from giirs.reproduce import psf_mismatch_table as pmt
from giirs.reproduce.psf_bound import position_bounds, unit_information
from giirs.simulate.psf_families import AiryPsf, EllipticalPsf, GaussianPsf, MoffatPsf

TIMES = np.arange(24) / 3.0


@pytest.mark.parametrize("sigma", [0.2, 0.3, 0.45])
def test_known_psf_bound_of_a_gaussian_is_trajectory_crlb(sigma):
    info = unit_information(GaussianPsf(sigma), 128.0, 165.37, TIMES, 630.0)
    sx, sy = position_bounds(info, TIMES, 6.0)
    ax, ay, _ = trajectory_crlb(128.0, 165.37, TIMES, 630.0, 6.0, sigma_psf=sigma, half_width=8)
    np.testing.assert_allclose(sx, ax, rtol=1e-4)
    np.testing.assert_allclose(sy, ay, rtol=1e-4)


@pytest.mark.parametrize("family", [GaussianPsf(0.2), EllipticalPsf(0.35, 0.25, 30.0),
                                    AiryPsf(0.87, 0.35)], ids=lambda f: f.spec)
def test_unknown_width_costs_and_the_bound_scales_with_the_noise(family):
    info = unit_information(family, 128.0, 165.37, TIMES, 630.0)
    known = np.hypot(*position_bounds(info, TIMES, 6.0))
    free = np.hypot(*position_bounds(info, TIMES, 6.0, width="free"))
    assert np.all(free >= known * (1 - 1e-9)) and free.mean() > 1.01 * known.mean()
    double = np.hypot(*position_bounds(info, TIMES, 12.0, quantized=False))
    single = np.hypot(*position_bounds(info, TIMES, 6.0, quantized=False))
    np.testing.assert_allclose(double, 2 * single, rtol=1e-12)


def test_nuisance_bound_agrees_with_the_fit_branch_bound():
    if "psf" not in inspect.signature(trajectory_crlb).parameters:
        pytest.skip("giirs.evaluate.trajectory_crlb has no psf='free' (i11-fit not merged)")
    info = unit_information(GaussianPsf(0.3), 128.0, 165.37, TIMES, 630.0)
    sx, sy = position_bounds(info, TIMES, 6.0, width="free")
    ax, ay, _ = trajectory_crlb(128.0, 165.37, TIMES, 630.0, 6.0, psf="free", half_width=8)
    np.testing.assert_allclose(sx, ax, rtol=1e-3)
    np.testing.assert_allclose(sy, ay, rtol=1e-3)


def test_grid_and_registration():
    assert REGISTRY["psf-mismatch"] == "giirs.reproduce.psf_mismatch"
    assert load("psf-mismatch") is pm.run
    full = pm.cases(full=True)
    extra = 3 * 4 * (pm.EXACT_PHASES_FULL - pm.FULL_PHASES)  # the exact PSF's further phases
    assert len(full) == len(pm.TRUE_PSFS) * 3 * 4 * pm.FULL_PHASES + extra
    assert {c.psf for c in full} == {p.spec for p in pm.TRUE_PSFS}
    assert len({(c.psf, c.magnitude, c.sigma_n, c.y_frac) for c in full}) == len(full)
    others = [c for c in full if c.psf != pm.EXACT_PSF]
    exact = [c for c in full if c.psf == pm.EXACT_PSF]
    assert len(exact) == 3 * 4 * pm.EXACT_PHASES_FULL
    # every other PSF shares its cases' draws (index: the noise; y phase) with the others,
    # and the exact PSF has them all among its own
    shared = {(c.index, c.y_frac) for c in others}
    assert len(shared) == len(others) // (len(pm.TRUE_PSFS) - 1)
    assert shared < {(c.index, c.y_frac) for c in exact}
    assert set(pm.CIRCULAR) == {p.spec for p in pm.TRUE_PSFS} - {EllipticalPsf().spec}
    assert MoffatPsf(0.69, 3.0).spec in pm.CIRCULAR


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """Gaussians 0.2, 0.3, 0.45 px at M = 5.5, sigma_n = 2, 3 y phases, fixed fit and COM+LSF."""
    out = tmp_path_factory.mktemp("psf_mismatch")
    psfs = (GaussianPsf(0.2), GaussianPsf(0.3), GaussianPsf(0.45))
    result = pm.run(out_dir=out, progress=False, psfs=psfs, magnitudes=(5.5,), sigmas=(2.0,),
                    phases=3, methods=("fixed", "paper"))
    result.write(out)
    records = pm.run_cases(pm.cases(psfs=psfs, magnitudes=(5.5,), sigmas=(2.0,), phases=3),
                           ("fixed", "paper"), full=False, seed=0, cache_dir=out / ".cache")
    return result, pmt.cell_table(records, ("fixed", "paper")), out


def test_table_shape_bounds_and_outputs(small):
    result, table, out = small
    assert list(table["psf"]) == ["gaussian:0.2", "gaussian:0.3", "gaussian:0.45"]
    assert (table["sequences"] == 3).all()
    for col in ("CRLB", "CRLB PSF free", "fixed 0.3 px", "COM + LSF", "fixed 0.3 px / CRLB"):
        assert col in result.table.columns and np.isfinite(table[col]).all()
    assert (table["CRLB PSF free"] >= table["CRLB"]).all()
    # a wider PSF spreads the light over more noisy pixels: a larger bound (narrower than
    # ~0.25 px the undersampled spot loses position information at the pixel centres instead)
    assert table["CRLB"].iloc[2] > 1.1 * table["CRLB"].iloc[1]
    for name in ("psf-mismatch.md", "psf-mismatch.csv", "psf_mismatch.png"):
        assert (out / name).stat().st_size > 0
    assert "exact 0.3 px Gaussian" in result.notes


def test_fixed_model_degrades_with_the_width_mismatch(small):
    _, table, _ = small
    ratio = table["fixed 0.3 px / CRLB"].to_numpy()
    # right model: near the bound (3 sequences: a wide sampling tolerance); 0.45 px: the
    # issue's failure, many times the bound (measured 20-70x)
    assert ratio[1] < 2.0
    assert ratio[2] > 5 * ratio[1] and ratio[0] > 3 * ratio[1]


def test_com_lsf_error_follows_the_pixel_phase_bias_not_a_model(small):
    _, table, _ = small
    eps = table["COM + LSF"].to_numpy()
    fixed = table["fixed 0.3 px"].to_numpy()
    # the paper's method assumes no width: its error is the COM's pixel-phase (S-curve) bias,
    # whose amplitude falls as exp(-2 pi^2 sigma^2) (chapter Section 2.5), so it shrinks
    # steadily with the width, with no minimum at the 0.3 px that the fit assumes ...
    assert eps[0] > eps[1] > eps[2]
    # ... and at 0.45 px it beats the mismatched fixed model (the observation)
    assert eps[2] < fixed[2]


def test_goal_lines_report_measured_ratios(small):
    result, table, _ = small
    lines = [ln.strip() for ln in result.notes.splitlines()
             if ln.strip().startswith(("PASS", "FAIL", "n/a"))]
    assert len(lines) == 7  # the calibrated false-alarm line only when it was run
    exact = next(ln for ln in lines if ln.split()[1:3] == ["fixed", "0.3"])
    measured = float(table.loc[table["psf"] == "gaussian:0.3", "fixed 0.3 px / CRLB"].iloc[0])
    assert f"{measured:.3f}x" in exact
    assert exact.startswith("PASS" if measured <= pmt.EXACT_RATIO else "FAIL")


def test_records_are_cached(small):
    _, table, out = small
    files = list((out / ".cache").glob("psf_mismatch_*.json"))
    assert len(files) == 1
    again = pm.run(out_dir=out, progress=False, psfs=(GaussianPsf(0.3),), magnitudes=(5.5,),
                   sigmas=(2.0,), phases=3, methods=("fixed", "paper"))
    row = again.table.iloc[0]
    assert row["fixed 0.3 px"] == table["fixed 0.3 px"].iloc[1]
