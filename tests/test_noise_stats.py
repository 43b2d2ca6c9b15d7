"""The noise statistics: per-pixel noise and the two changing-sky tests, on known skies."""

import numpy as np
import pytest

from giirs.noise_stats import (
    MEDIAN_STANDARD_ERROR,
    REGION_CHANGE_STANDARD_ERRORS,
    SKY_CHANGE_STANDARD_ERRORS,
    estimate_pixel_noise,
    region_level_varies,
    sky_level_varies,
    temporal_noise_sigma,
)


def _sky(sigma_n, seed, shape=(24, 256, 330), ramp=0.0):
    """Integer frames: a fixed pattern, white noise, and a level rising by ``ramp`` counts."""
    rng = np.random.default_rng(seed)
    pattern = 200.0 + 5.0 * np.random.default_rng(99).standard_normal(shape[1:])
    level = np.linspace(0.0, ramp, shape[0])[:, None, None]
    return np.rint(pattern + level + sigma_n * rng.standard_normal(shape)).astype(np.uint16)


def test_pixel_noise_is_the_white_noise_to_one_step_of_the_integer_mad():
    # The fixed pattern cancels in the frame difference. For integer frames the differences
    # are integers, so their median absolute deviation is a whole (or half) count and the
    # estimate 1.4826 MAD / sqrt(2) moves in steps of 1.048 counts: it is within one step of
    # the truth (sigma_n with the 1/12 count^2 of rounding), not within its ~1 % sampling
    # error. Float frames have no such steps.
    step = 1.4826 / np.sqrt(2.0)
    for sigma_n in np.arange(1.0, 10.5, 0.5):
        truth = np.sqrt(sigma_n**2 + 1.0 / 12.0)
        est = estimate_pixel_noise(_sky(sigma_n, 0))
        assert abs(est - truth) < step, (sigma_n, est, truth)
        assert est / step == pytest.approx(round(est / step), abs=1e-9)  # on the grid
    rng = np.random.default_rng(0)
    floats = 200.0 + 5.0 * rng.standard_normal((330,)) + 2.5 * rng.standard_normal((24, 256, 330))
    assert estimate_pixel_noise(floats) == pytest.approx(2.5, rel=0.04)  # ~3 x its 1.2 %


def test_temporal_noise_is_the_white_noise_to_its_sampling_error_with_stars_and_hits():
    # One pair of middle frames, 84 480 differences: sigma to 1 / sqrt(2 N) = 0.24 %, rounding
    # included (sqrt(sigma_n^2 + 1/12)), not moved by bright stars (their moving spots leave
    # large differences) or impulse hits, which the clip leaves out; a sky brightening during
    # the sequence is taken off with each difference's median.
    for k, sigma_n in enumerate((1.5, 2.5, 6.0, 10.0)):
        frames = _sky(sigma_n, 10 + k, ramp=30.0).astype(np.float64)
        frames[:, 100:104, 50:54] += np.linspace(0, 4000, 24)[:, None, None]  # a changing blob
        frames[12, 7, 7] += 3000.0  # an impulse in one frame of the pair
        frames = np.rint(frames).astype(np.uint16)
        truth = np.sqrt(sigma_n**2 + 1.0 / 12.0)
        est = temporal_noise_sigma(frames)
        assert est == pytest.approx(truth, rel=3 * 0.0025), (sigma_n, est, truth)
    assert temporal_noise_sigma(np.full((4, 20, 20), 300, np.uint16)) == 0.0


def test_sky_level_test_ignores_a_steady_sky_and_sees_a_brightening_one():
    sigma_n = 4.0
    sigma = np.sqrt(sigma_n**2 + 1.0 / 12.0)
    threshold = SKY_CHANGE_STANDARD_ERRORS * sigma / np.sqrt(32 * 42)  # every 8th row, column
    assert not any(sky_level_varies(_sky(sigma_n, seed), sigma_n) for seed in range(10))
    assert sky_level_varies(_sky(sigma_n, 0, ramp=3 * threshold), sigma_n)
    assert not sky_level_varies(_sky(sigma_n, 0, ramp=threshold / 3), sigma_n)


def test_region_level_test_follows_its_own_pixels_only():
    sigma_n, shape = 2.0, (24, 17, 5)
    pixels = np.ones(shape[1:], bool)
    frames = np.ones(24, bool)
    # the medians' MAD spread of a linear ramp of amplitude A is 1.4826 A / 4
    threshold = (REGION_CHANGE_STANDARD_ERRORS * MEDIAN_STANDARD_ERROR * sigma_n
                 / np.sqrt(pixels.sum()))
    ramp = 3 * threshold * 4 / 1.4826
    steady = [region_level_varies(_sky(sigma_n, s, shape).astype(float), pixels, frames, sigma_n)
              for s in range(10)]
    assert sum(steady) <= 1  # a false alarm in ten at most
    rising = _sky(sigma_n, 0, shape, ramp=ramp).astype(float)
    assert region_level_varies(rising, pixels, frames, sigma_n)
    # the frames left out and the pixels left out do not count
    assert not region_level_varies(rising, pixels, np.arange(24) < 3, sigma_n)
    rising[:, 0, 0] = np.linspace(0, 4095, 24)  # a pixel saturating in time, if it were used
    assert region_level_varies(rising, pixels, frames, sigma_n)
    steady_sky = _sky(sigma_n, 1, shape).astype(float)
    steady_sky[:, :9, :] += np.linspace(0.0, 50.0, 24)[:, None, None]  # half the pixels rise
    keep = np.zeros(shape[1:], bool)
    keep[9:] = True
    assert not region_level_varies(steady_sky, keep, frames, sigma_n)
