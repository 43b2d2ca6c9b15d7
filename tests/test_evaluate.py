"""Tests of the evaluation protocol (DESIGN.md section 4) and the Cramer-Rao bound."""

from __future__ import annotations

import numpy as np
import pytest

from giirs import instrument
from giirs.evaluate import (
    centroid_errors,
    count_detections,
    crlb_errors,
    expected_norm,
    match_frame,
    trajectory_crlb,
)
from giirs.psf import profile_and_derivative

TRUE = np.array([[100.0, 165.0], [50.0, 40.0]])


def test_perfect_detector() -> None:
    c = count_detections([TRUE, TRUE[:1]], [TRUE, TRUE[:1]])
    assert (c.tp, c.fp, c.fn) == (3, 0, 0)
    assert c.precision == 1.0 and c.recall == 1.0


def test_one_false_positive() -> None:
    det = np.vstack([TRUE, [[10.0, 10.0]]])
    c = match_frame(det, TRUE)
    assert (c.tp, c.fp, c.fn) == (2, 1, 0)
    assert c.precision == pytest.approx(2 / 3) and c.recall == 1.0


def test_one_miss_and_the_match_radius() -> None:
    det = np.array([[100.0 + 1.4, 165.0], [50.0 + 1.6, 40.0]])  # 1.4 px in, 1.6 px out
    c = match_frame(det, TRUE)
    assert (c.tp, c.fp, c.fn) == (1, 1, 1)
    assert c.precision == 0.5 and c.recall == 0.5


def test_empty_cases() -> None:
    assert (match_frame(np.zeros((0, 2)), TRUE).fn, match_frame(TRUE, np.zeros((0, 2))).fp) == (
        2, 2)
    c = count_detections([np.zeros((0, 2))], [np.zeros((0, 2))])
    assert (c.precision, c.recall) == (1.0, 1.0)


def test_two_close_stars_are_matched_one_to_one() -> None:
    # d1 lies within 1.5 px of both stars, d2 of star A only: a greedy nearest match of d1 to A
    # would leave d2 unmatched; the one-to-one assignment gives two true positives.
    true = np.array([[0.0, 0.0], [0.0, 1.4]])
    det = np.array([[0.0, 0.65], [0.0, -0.8]])
    c = match_frame(det, true)
    assert (c.tp, c.fp, c.fn) == (2, 0, 0)
    # One detection between two stars counts once.
    c = match_frame(det[:1], true)
    assert (c.tp, c.fp, c.fn) == (1, 0, 1)


def test_centroid_errors_on_known_offsets() -> None:
    true = np.array([[10.0, 20.0], [11.0, 20.0], [12.0, 20.0], [13.0, 20.0]])
    est = true + np.array([[0.3, -0.4], [-0.3, 0.4], [0.3, 0.4], [np.nan, 0.0]])
    e = centroid_errors(est, true)
    assert e.n == 3  # the NaN frame is not an estimate
    assert (e.eps_x, e.eps_y, e.eps_o) == pytest.approx((0.3, 0.4, 0.5))


def test_expected_norm_closed_forms() -> None:
    a = 0.37
    assert expected_norm(a, a) == pytest.approx(a * np.sqrt(np.pi / 2), rel=1e-12)
    assert expected_norm(a, 0.0) == pytest.approx(a * np.sqrt(2 / np.pi), rel=1e-12)
    assert expected_norm(0.0, a) == pytest.approx(a * np.sqrt(2 / np.pi), rel=1e-12)
    assert expected_norm(0.0, 0.0) == 0.0


@pytest.mark.parametrize(("sx", "sy"), [(0.3, 0.1), (0.05, 0.2), (1.0, 1.0)])
def test_expected_norm_against_monte_carlo(sx: float, sy: float) -> None:
    rng = np.random.default_rng(5)
    n = 400_000
    mc = np.mean(np.hypot(rng.normal(0, sx, n), rng.normal(0, sy, n)))
    # Monte Carlo standard error ~ 0.5 max(sx, sy) / sqrt(n) ~ 1e-3 relative: 0.5 % tolerance.
    assert expected_norm(sx, sy) == pytest.approx(mc, rel=5e-3)


def _times(n: int = instrument.N_FRAMES) -> np.ndarray:
    return np.arange(n) / instrument.FRAME_RATE_HZ


def test_crlb_scales_with_sigma_over_energy() -> None:
    t = _times()
    base = trajectory_crlb(120.3, 165.2, t, 400.0, 4.0, quantized=False)
    noisier = trajectory_crlb(120.3, 165.2, t, 400.0, 8.0, quantized=False)
    brighter = trajectory_crlb(120.3, 165.2, t, 800.0, 4.0, quantized=False)
    # Known background and white Gaussian noise: the Fisher matrix is E^2 / sigma^2 times a
    # fixed matrix, so the bound is exactly proportional to sigma_n / E.
    for k in (0, 1):
        np.testing.assert_allclose(noisier[k], 2 * base[k], rtol=1e-10)
        np.testing.assert_allclose(brighter[k], base[k] / 2, rtol=1e-10)
    # Rounding to whole counts adds 1/12 count^2 of white noise to sigma_n^2.
    q = trajectory_crlb(120.3, 165.2, t, 400.0, 8.0, quantized=True)
    np.testing.assert_allclose(q[0], noisier[0] * np.sqrt(1 + 1 / (12 * 8.0**2)), rtol=1e-10)


def test_crlb_of_24_frames_is_one_frame_over_sqrt_24_for_a_static_star() -> None:
    x0, y0, energy, sigma_n, s_psf = 120.3, 165.2, 300.0, 5.0, instrument.PSF_SIGMA_PX
    # Known background: with the fixed noise unknown a static star is indistinguishable from
    # it (see test_crlb_unknown_fixed_noise).
    sx, sy, cov = trajectory_crlb(x0, y0, _times(), energy, sigma_n, vx=0.0, vy=0.0,
                                  exposure=0.0, quantized=False, fixed_noise="known")
    # One frame: the 2 x 2 Fisher matrix of (x, y) from the same pixel model.
    offs = np.arange(-4, 6) - 0.5
    px, dpx = profile_and_derivative(np.array([[x0]]), 0.0, np.floor(x0 + 0.5) + offs, s_psf)
    py, dpy = profile_and_derivative(np.array([[y0]]), 0.0, np.floor(y0 + 0.5) + offs, s_psf)
    gx = (energy * dpx[0][:, None] * py[0][None, :]).ravel()
    gy = (energy * px[0][:, None] * dpy[0][None, :]).ravel()
    one = np.linalg.inv(np.array([[gx @ gx, gx @ gy], [gy @ gx, gy @ gy]]) / sigma_n**2)
    assert np.sqrt(cov[0, 0]) == pytest.approx(np.sqrt(one[0, 0] / 24), rel=1e-9)
    assert np.sqrt(cov[2, 2]) == pytest.approx(np.sqrt(one[1, 1] / 24), rel=1e-9)
    # Per-frame bounds grow away from t_ref (the velocity's uncertainty).
    assert sx.min() >= np.sqrt(cov[0, 0]) and sx[0] > sx.min()
    e = crlb_errors(sx, sy)
    assert e.eps_x == pytest.approx(np.mean(np.sqrt(2 / np.pi) * sx))
    assert e.eps_o == pytest.approx(np.mean(expected_norm(sx, sy)))


def test_crlb_unknown_fixed_noise() -> None:
    t = _times()
    known = trajectory_crlb(120.3, 165.2, t, 300.0, 5.0, fixed_noise="known")
    unknown = trajectory_crlb(120.3, 165.2, t, 300.0, 5.0)
    free = trajectory_crlb(120.3, 165.2, t, 300.0, 5.0, flux="free")
    # Each nuisance parameter can only raise the bound.
    assert np.all(unknown[0] >= known[0] * (1 - 1e-9))
    assert np.all(free[0] >= unknown[0] * (1 - 1e-9))
    # A drifting star is still well measured: its spot (~2 px) lights a pixel for about
    # 2 / 0.43 ~ 5 of the 24 frames, and the pixel's fixed value is learnt from the other ~19,
    # which raises the variance by about 24 / 19 at most.
    for k in (0, 1):
        assert np.mean(unknown[k]) <= np.sqrt(24 / 19) * np.mean(known[k])


def _numerical_fisher_cov(x0, y0, times, energy, sigma_n, sigma_psf, psf_free):
    """Covariance bound from a Fisher matrix by central differences of rendered means
    (giirs.psf.render_spot, not the bound's own profile derivatives), each pixel's fixed noise
    unknown (the gradients centred in time), the per-frame energy known."""
    from giirs.psf import render_spot

    v = float(instrument.drift_velocity(0.0))
    t_ref = float(np.mean(times))

    def mean_counts(p):
        x, vx, y, vy, s = p
        cube = np.zeros((len(times), 40, 16))
        for i, t in enumerate(times):
            render_spot(cube[i], x + vx * (t - t_ref), y + vy * (t - t_ref), energy, s,
                        smear_x=vx / 3.0, half_width=5)
        return cube.reshape(len(times), -1)

    p0 = np.array([x0, v, y0, 0.0, sigma_psf])
    steps = np.array([1e-4, 1e-5, 1e-4, 1e-5, 1e-5])
    n_par = 5 if psf_free else 4
    grads = []
    for k in range(n_par):
        dp = np.zeros(5)
        dp[k] = steps[k]
        g = (mean_counts(p0 + dp) - mean_counts(p0 - dp)) / (2 * steps[k])
        grads.append((g - g.mean(axis=0)).ravel())
    g = np.array(grads)
    return np.linalg.inv(g @ g.T / sigma_n**2)[:4, :4]


@pytest.mark.parametrize("y_phase", [0.1, 0.3])
def test_crlb_with_the_psf_width_as_nuisance_against_numerical_fisher(y_phase) -> None:
    times = np.arange(24) / 3.0
    x0, y0, energy, sigma_n = 20.3, 8.0 + y_phase, 400.0, 3.0
    for sigma_psf in (0.25, 0.4):
        known = trajectory_crlb(x0, y0, times, energy, sigma_n, sigma_psf=sigma_psf,
                                quantized=False)[2]
        free = trajectory_crlb(x0, y0, times, energy, sigma_n, sigma_psf=sigma_psf,
                               quantized=False, psf="free")[2]
        for cov, psf_free in ((known, False), (free, True)):
            ref = _numerical_fisher_cov(x0, y0, times, energy, sigma_n, sigma_psf, psf_free)
            np.testing.assert_allclose(np.diag(cov), np.diag(ref), rtol=2e-3)
        # a nuisance parameter can only raise the bound; at this phase y0 and the width share
        # information (the pixel edges are not symmetric about the spot), so it does
        assert np.all(np.diag(free) >= np.diag(known) * (1 - 1e-12))
        assert free[2, 2] > 1.02 * known[2, 2]


def test_crlb_nuisance_width_costs_nothing_where_the_cross_information_vanishes() -> None:
    # y phase 0 or 0.5: the spot is symmetric about its pixel's centre or edge along y, the
    # derivative of the means along y is odd there and the one along the width even, so their
    # cross-information is zero and y0's bound is the known-PSF one.
    times = np.arange(24) / 3.0
    for y0 in (8.0, 8.5):
        _, sy_k, _ = trajectory_crlb(20.3, y0, times, 300.0, 4.0)
        _, sy_f, _ = trajectory_crlb(20.3, y0, times, 300.0, 4.0, psf="free")
        np.testing.assert_allclose(sy_f, sy_k, rtol=1e-9)
        # two widths: y's own width is then also free, and still orthogonal to y0 there
        _, sy_xy, _ = trajectory_crlb(20.3, y0, times, 300.0, 4.0, psf="free_xy")
        np.testing.assert_allclose(sy_xy, sy_k, rtol=1e-9)
    with pytest.raises(ValueError):
        trajectory_crlb(20.3, 8.0, times, 300.0, 4.0, psf="unknown")
