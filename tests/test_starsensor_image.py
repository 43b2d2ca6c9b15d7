"""The digital star image (2.21-2.27), preprocessing (2.4.1) and the simulated star field."""

import json

import numpy as np
import pytest
from astropy.io import fits

from giirs.starsensor.image import (
    CHAPTER_ZERO_POINT,
    ImageConfig,
    digitize,
    pixel_profiles,
    render_batch,
    render_stars,
    star_energy,
)
from giirs.starsensor.preprocess import (
    cut_windows,
    estimate_background,
    gaussian_filter,
    mean_filter,
    segment_spots,
)
from giirs.starsensor.projection import FIG_2_11_ATTITUDE, TABLE_2_3
from giirs.truth import read_truth

SUPER = 40  # sub-samples per pixel side of the independent rendering


def _supersampled(x, y, energy, sigma, shape, sensitive=(0.0, 1.0)):
    """Point samples of the continuous Gaussian on a fine grid, summed per pixel."""
    lo, hi = sensitive
    sub = lo + (np.arange(SUPER) + 0.5) / SUPER * (hi - lo) - 0.5
    gx = (np.arange(shape[0])[:, None] + sub[None, :]).ravel()
    gy = (np.arange(shape[1])[:, None] + sub[None, :]).ravel()
    dens = np.exp(-((gx[:, None] - x) ** 2 + (gy[None, :] - y) ** 2) / (2 * sigma**2))
    dens *= energy / (2 * np.pi * sigma**2) * ((hi - lo) / SUPER) ** 2
    return dens.reshape(shape[0], SUPER, shape[1], SUPER).sum(axis=(1, 3))


@pytest.mark.parametrize("sigma", [0.6, 1.0, 1.7])
def test_pixel_integral_matches_supersampled_rendering(sigma):
    img = render_batch((32, 32), np.array([15.3]), np.array([16.81]), np.array([1000.0]),
                       sigma)[0]
    ref = _supersampled(15.3, 16.81, 1000.0, sigma, (32, 32))
    assert np.abs(img - ref).max() < 2e-3 * img.max()
    assert img.sum() == pytest.approx(1000.0, rel=1e-6)


def test_fill_factor_integrates_the_sensitive_part_only():
    cfg = ImageConfig(sensitive_x=(0.25, 0.75))
    assert cfg.fill_factor == pytest.approx(0.5)
    img = render_batch((16, 16), np.array([7.1]), np.array([8.4]), np.array([500.0]), 1.0,
                       cfg)[0]
    ref = _supersampled(7.1, 8.4, 500.0, 1.0, (16, 16))  # whole pixels
    ref_half = np.zeros_like(ref)
    # the same with x sub-samples only in the sensitive half
    lo, hi = cfg.sensitive_x
    sub = lo + (np.arange(SUPER) + 0.5) / SUPER * (hi - lo) - 0.5
    gx = (np.arange(16)[:, None] + sub[None, :]).ravel()
    gy = (np.arange(16)[:, None] + (np.arange(SUPER) + 0.5)[None, :] / SUPER - 0.5).ravel()
    dens = np.exp(-((gx[:, None] - 7.1) ** 2 + (gy[None, :] - 8.4) ** 2) / 2) * 500 / (2 * np.pi)
    ref_half = (dens * (hi - lo) / SUPER / SUPER).reshape(16, SUPER, 16, SUPER).sum(axis=(1, 3))
    assert np.abs(img - ref_half).max() < 2e-3 * img.max()
    assert img.sum() == pytest.approx(0.5 * ref.sum(), rel=0.02)  # a wide spot: ~ fill factor


def test_profiles_sum_to_one_and_peak_for_the_chapter_scale():
    p = pixel_profiles(np.array([50.2]), 0, 100, 1.0)
    assert p.sum() == pytest.approx(1.0, abs=1e-12)
    # a centred 5.5 Mv star just reaches 255 over the background of 20 (Section 2.4.3)
    img = render_batch((21, 21), np.array([10.0]), np.array([10.0]),
                       np.array([star_energy(5.5, CHAPTER_ZERO_POINT)]), 1.0)[0]
    assert img.max() + 20 == pytest.approx(255.0, abs=1e-9)


def test_digitize_noise_saturation_and_quantisation():
    rng = np.random.default_rng(3)
    cfg = ImageConfig(background=20.0, noise_sigma=8.0, saturation=255.0)
    flat = digitize(np.zeros((200, 200)), cfg, rng)
    assert flat.mean() == pytest.approx(20.0, abs=0.1)
    assert flat.std() == pytest.approx(np.hypot(8.0, 1 / np.sqrt(12)), rel=0.02)
    assert np.all(flat == np.round(flat))
    bright = digitize(np.full((10, 10), 1e4), cfg, rng)
    assert np.all(bright == 255.0)  # the wells saturate per pixel (2.38)
    with pytest.raises(ValueError):
        digitize(np.zeros(3), cfg, None)


def test_render_stars_records_the_energy_on_the_detector():
    img, rec = render_stars((64, 64), [10.2, 63.6, -20.0], [30.0, 30.0, 30.0], [1000.0] * 3, 1.0)
    assert rec[0] == pytest.approx(1000.0, rel=1e-9)
    assert 0.2 < rec[1] / 1000.0 < 0.8  # half of it off the edge
    assert rec[2] == 0.0
    assert img.sum() == pytest.approx(rec.sum(), rel=1e-9)


def test_low_pass_templates_reduce_white_noise():
    rng = np.random.default_rng(5)
    noise = rng.normal(0, 1, (300, 300))
    assert mean_filter(noise)[5:-5, 5:-5].std() == pytest.approx(1 / 3, rel=0.03)
    # binomial 3 x 3: sqrt(sum w^2) = 6/16
    assert gaussian_filter(noise)[5:-5, 5:-5].std() == pytest.approx(6 / 16, rel=0.03)
    const = np.full((20, 20), 7.0)
    np.testing.assert_allclose(gaussian_filter(const), 7.0)


def test_multi_window_threshold_ignores_windows_on_stars():
    rng = np.random.default_rng(8)
    cfg = ImageConfig(background=30.0, noise_sigma=4.0, quantize=False, saturation=None)
    pos = rng.uniform(10, 246, size=(40, 2))
    signal, _ = render_stars((256, 256), pos[:, 0], pos[:, 1], [5e4] * 40, 1.5)
    image = digitize(signal, cfg, rng)
    est = estimate_background(image, windows=25, size=16, rng=1)
    assert est.mean == pytest.approx(30.0, abs=0.5)
    assert est.sigma == pytest.approx(4.0, rel=0.1)
    assert est.threshold == pytest.approx(est.mean + 5 * est.sigma)


def test_segmentation_is_4_connected_and_drops_small_spots():
    # three spots in the spirit of Fig. 2.12 and a one-pixel spot 4
    img = np.zeros((12, 12))
    img[1:4, 1:4] = [[0, 9, 0], [9, 9, 9], [0, 9, 0]]  # plus shape, 5 px
    img[1:3, 7:10] = 5  # 6 px
    img[6:10, 2:5] = 7  # 12 px
    img[9, 9] = 50  # spot 4: one pixel
    img[5, 5] = img[4, 4] = 8  # diagonal neighbours: not joined under 4-connectivity
    spots = segment_spots(img, threshold=1.0, min_pixels=2)
    assert len(spots) == 3
    assert sorted(spots.n_pixels.tolist()) == [5, 6, 12]
    assert spots.labels[9, 9] == 0 and spots.labels[5, 5] == 0
    k = int(np.argmax(spots.n_pixels == 5))
    assert tuple(spots.peak[k]) in {(1, 2), (2, 1), (2, 2), (2, 3), (3, 2)}
    assert spots.flux[k] == pytest.approx(45.0)


def test_cut_windows_pads_outside_with_nan():
    img = np.arange(25.0).reshape(5, 5)
    w = cut_windows(img, np.array([[0, 0], [2, 2]]), 1)
    assert np.isnan(w[0, 0]).all() and w[0, 1, 1] == 0.0
    np.testing.assert_array_equal(w[1], img[1:4, 1:4])


def test_star_image_for_fig_2_11_attitude(tmp_path):
    from giirs.starsensor.centroiding import CentroidConfig, centroid
    from giirs.starsensor.scene import simulate_star_image, write_star_image

    cfg = ImageConfig(noise_sigma=0.0, quantize=False, saturation=None)
    si = simulate_star_image(FIG_2_11_ATTITUDE, TABLE_2_3, cfg, seed=1)
    stars = si.truth.stars
    assert len(stars) >= 5
    assert all(s.magnitude <= TABLE_2_3.limiting_magnitude for s in stars)
    assert stars[0].catalog_id == "HIP 81377"  # zeta Oph, V 2.56, the field's brightest
    # every star's spot, segmented and centroided, comes back at its projected position
    spots = segment_spots(si.image, threshold=cfg.background + 0.5, min_pixels=2)
    truth = np.array([(s.x[0], s.y[0]) for s in stars])
    inside = (truth >= 6).all(1) & (truth <= 1017).all(1)
    win = cut_windows(si.image, spots.peak, 6)
    for method in ("com", "psf2d"):
        est = centroid(win, cfg.background, background=cfg.background,
                       config=CentroidConfig(method=method))
        if method == "com":  # the pedestal of (2.29): subtract it for the unbiased moment
            est = centroid(win - cfg.background, -1e-9, config=CentroidConfig(method=method))
        est = est + spots.peak - 6
        d = np.hypot(*(est[:, None, :] - truth[None, inside, :]).transpose(2, 0, 1))
        assert d.min(axis=0).max() < 1e-3
    path, tpath = write_star_image(si, tmp_path)
    with fits.open(path) as hdul:
        data = hdul[0].data
        assert data.shape == TABLE_2_3.shape
        assert hdul[0].header["ATT_RA"] == FIG_2_11_ATTITUDE.ra
    np.testing.assert_allclose(data, si.image.astype(np.float32))
    back = read_truth(tpath)
    assert back.stars[0].x == stars[0].x and back.stars[0].catalog_id == "HIP 81377"
    assert json.loads(tpath.read_text())["params"]["attitude_deg"]["roll"] == 13.3845


def test_positional_noise_and_apparent_places():
    from giirs.starsensor.scene import simulate_star_image

    cfg = ImageConfig(noise_sigma=0.0, quantize=False, saturation=None)
    coarse = TABLE_2_3.replace(shape=(512, 512), pixel_size_mm=0.024,
                               principal_point=(255.5, 255.5))  # the same 12 deg field
    si = simulate_star_image(FIG_2_11_ATTITUDE, coarse, cfg, positional_sigma=(0.5, 0.2),
                             magnitude_limit=8.0, seed=2)
    dx = np.array([s.x[0] for s in si.truth.stars]) - si.truth.params["projected_x"]
    dy = np.array([s.y[0] for s in si.truth.stars]) - si.truth.params["projected_y"]
    assert len(dx) > 60
    assert dx.std() == pytest.approx(0.5, rel=0.25) and dy.std() == pytest.approx(0.2, rel=0.25)
    # apparent places (aberration ~20 arcsec, 26 years of proper motion; a pixel is 42 arcsec)
    # move stars by a fraction of a pixel (of 84 arcsec here)
    at = simulate_star_image(FIG_2_11_ATTITUDE, coarse, cfg, date_obs="2017-04-12T00:00:00")
    cat = simulate_star_image(FIG_2_11_ATTITUDE, coarse, cfg)
    shift = np.array([(a.x[0] - c.x[0], a.y[0] - c.y[0])
                      for a, c in zip(at.truth.stars, cat.truth.stars, strict=True)])
    size = np.hypot(*shift.T)
    assert 0.02 < size.min() and size.max() < 0.5
