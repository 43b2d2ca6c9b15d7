"""Centroiding methods (chapter 2.28-2.37) against analytic truth and independent renderings."""

import numpy as np
import pytest

from giirs.centroid import com_phase_bias, track_com
from giirs.starsensor.centroiding import (
    CENTROID_METHODS,
    CentroidConfig,
    centroid,
    e_p_sigma_p,
    track_centroids,
)
from giirs.starsensor.image import ImageConfig, digitize, render_batch

RNG = np.random.default_rng(21)


def _images(n, sigma=1.0, energy=3000.0, size=21, background=20.0, noise=0.0, rng=RNG):
    pos = 10 + rng.uniform(-0.5, 0.5, size=(n, 2))
    cfg = ImageConfig(background=background, noise_sigma=noise, saturation=None,
                      quantize=noise > 0)
    img = digitize(render_batch((size, size), pos[:, 0], pos[:, 1], np.full(n, energy), sigma),
                   cfg, rng)
    return img, pos


def _supersampled(pos, sigma, energy, size, sub=30):
    """Independent rendering: the continuous Gaussian point-sampled sub x sub per pixel."""
    g = (np.arange(size)[:, None] + (np.arange(sub) + 0.5)[None, :] / sub - 0.5).ravel()
    out = []
    for x, y in pos:
        d = np.exp(-((g[:, None] - x) ** 2 + (g[None, :] - y) ** 2) / (2 * sigma**2))
        d *= energy / (2 * np.pi * sigma**2) / sub**2
        out.append(d.reshape(size, sub, size, sub).sum(axis=(1, 3)))
    return np.stack(out)


def test_moments_are_the_chapters_formulas():
    f = RNG.uniform(0, 100, size=(7, 9))
    t = 40.0
    u, v = np.meshgrid(np.arange(7), np.arange(9), indexing="ij")
    F = np.where(f > t, f, 0.0)
    want = {"com": F, "square": F**2, "threshold": np.where(f >= t + 20, f - t, 0.0)}
    for m, w in want.items():
        got = centroid(f, t, config=CentroidConfig(method=m))
        assert got == pytest.approx([(w * u).sum() / w.sum(), (w * v).sum() / w.sum()],
                                    rel=1e-12)


def test_noise_free_spots_exact_where_theory_says():
    img, pos = _images(30)
    # no threshold, background removed: the moment of a pixel-integrated Gaussian of
    # sigma 1 px is unbiased to exp(-2 pi^2 sigma^2) ~ 3e-9 (Poisson summation)
    est = centroid(img - 20.0, -1.0, config=CentroidConfig(method="com"))
    assert np.abs(est - pos).max() < 1e-7
    est = centroid(img, 20.0, background=20.0, config=CentroidConfig(method="psf2d"))
    assert np.abs(est - pos).max() < 1e-6
    # on the pixel centre every symmetric method is exact
    centred = np.full((1, 2), 10.0)
    one = digitize(render_batch((21, 21), centred[:, 0], centred[:, 1], [3000.0], 1.0),
                   ImageConfig(quantize=False, saturation=None), None)
    for m in CENTROID_METHODS:
        assert centroid(one, 20.5, background=20.0,
                        config=CentroidConfig(method=m))[0] == pytest.approx([10, 10], abs=1e-7)


def test_psf2d_on_an_independent_supersampled_rendering():
    pos = 10 + RNG.uniform(-0.5, 0.5, size=(10, 2))
    for sigma in (0.8, 1.3):
        img = _supersampled(pos, sigma, 4000.0, 21) + 20.0
        est = centroid(img, 21.0, background=20.0,
                       config=CentroidConfig(method="psf2d", psf_sigma=1.0))
        assert np.abs(est - pos).max() < 2e-3  # the supersampling's own error is ~1e-3


def test_gauss1d_is_exact_on_point_sampled_gaussians():
    """(2.34)-(2.36): ln of a sampled Gaussian is a parabola, whose vertex is the centre."""
    u = np.arange(15)
    for x0, y0 in RNG.uniform(6, 8, size=(5, 2)):
        f = 5.0 + 200 * np.exp(-((u[:, None] - x0) ** 2 + (u[None, :] - y0) ** 2) / (2 * 1.2**2))
        est = centroid(f, 6.0, background=5.0, config=CentroidConfig(method="gauss1d"))
        assert est == pytest.approx([x0, y0], abs=1e-9)


def test_com_s_curve_for_giirs_psf_matches_centroid_module():
    """3 x 3 window, sigma 0.3 px: the S-curve equals giirs.centroid.com_phase_bias."""
    phase, measured = com_phase_bias(0.3)
    pick = np.linspace(100, 1900, 7).astype(int)
    d = phase[pick]
    img = render_batch((3, 3), 1 + d, np.ones_like(d), np.full(d.size, 100.0), 0.3)
    est = centroid(img, -1.0, config=CentroidConfig(method="com"))
    assert est[:, 0] - 1 == pytest.approx(measured[pick], abs=1e-12)


def test_ranking_at_chapter_noise_psf_fit_near_crlb():
    """sigma_N = 8, M 5, T' = T + 20: the 2-D fit is best and within 25 % of the CRLB."""
    from giirs.reproduce.chapter_centroids import chapter_crlb, chapter_point

    res = chapter_point(trials=300, magnitude=5.0, noise=8.0, random_position=True, seed=4)
    e = {m: v[0] for m, v in res.items()}
    assert min(e, key=e.get) == "psf2d"
    assert e["com"] > e["threshold"]
    bound = chapter_crlb(10 + np.random.default_rng(1).uniform(-.5, .5, (20, 2)), 5.0, 8.0)
    assert bound < e["psf2d"] < 1.25 * bound


def test_e_p_sigma_p_is_2_37():
    est = np.array([[3.0, 4.0], [0.0, 1.0], [np.nan, 0.0]])
    e, s, failed = e_p_sigma_p(est, np.zeros((3, 2)))
    assert (e, s, failed) == (pytest.approx(3.0), pytest.approx(np.sqrt(8.0)), 1)


def test_failures_are_nan_not_guesses():
    flat = np.full((1, 9, 9), 20.0)
    for m in CENTROID_METHODS:
        assert np.isnan(centroid(flat, 25.0, background=20.0,
                                 config=CentroidConfig(method=m))).all()
    with pytest.raises(ValueError):
        CentroidConfig(method="median")


def test_track_centroids_com_is_eq_12_and_psf2d_is_accurate():
    from giirs.pipeline import PipelineConfig
    from giirs.psf import render_spot

    frames = np.zeros((6, 40, 40))
    xs, ys = 15 + 0.43 * np.arange(6), np.full(6, 20.37)
    for k in range(6):
        render_spot(frames[k], xs[k], ys[k], 600.0, 0.3, smear_x=0.43)
    cfg = PipelineConfig()
    cfg = cfg.__class__(psf=cfg.psf.__class__(exposure=1 / 3))
    got = track_centroids(frames, xs + 0.2, ys - 0.3, method="com", noise_sigma=1.0,
                          pipeline=cfg, velocity=1.3)
    want = track_com(frames, xs + 0.2, ys - 0.3)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(a, b)
    x, y, flux = track_centroids(frames, xs + 0.2, ys - 0.3, method="psf2d", noise_sigma=1.0,
                                 pipeline=cfg, velocity=0.43 * 3)
    assert np.abs(x - xs).max() < 1e-4 and np.abs(y - ys).max() < 1e-4
    np.testing.assert_array_equal(flux, want[2])
