"""The pixel rule of DESIGN.md section 1 and the one straight-track evaluation."""

import numpy as np
import pytest

from giirs import psf
from giirs.fit import LineFit, PsfTrackFit
from giirs.geometry import on_axis, on_detector, pixel_edges, pixel_index
from giirs.result import TrajectoryFit, track_positions
from giirs.tracks import TrackCandidate


def test_pixel_index_rounds_halves_up_as_pixel_edges_belong_to_the_pixel_above():
    # pixel i covers [i - 0.5, i + 0.5): a lower edge is the pixel's own, whatever its parity
    x = np.array([-0.5, -0.5000001, 0.4999999, 0.5, 1.5, 2.5, 3.49, 255.5])
    expected = [0, -1, 0, 1, 2, 3, 3, 256]
    assert pixel_index(x).tolist() == expected
    assert [pixel_index(float(v)) for v in x] == expected  # scalars alike, as Python ints
    assert isinstance(pixel_index(2.5), int)
    assert round(2.5) == 2  # the half-to-even rounding the rule replaces


def test_on_detector_is_the_half_open_range_of_pixel_centres_minus_a_half():
    n = 256
    x = np.array([-0.5, -0.5000001, n - 0.5 - 1e-9, n - 0.5, np.nan, 100.0])
    assert on_axis(x, n).tolist() == [True, False, True, False, False, True]
    rng = np.random.default_rng(0)
    xs = rng.uniform(-3, n + 3, 10_000)
    idx = pixel_index(xs)
    np.testing.assert_array_equal(on_axis(xs, n), (idx >= 0) & (idx < n))  # the same rule
    assert on_detector(-0.5, 329.4) and not on_detector(-0.5, 329.5)
    assert not on_detector(1.0, 1.0, margin=1.6) and on_detector(1.1, 1.1, margin=1.6)
    assert on_detector(-2.0, 5.0, margin=-2.0)  # a negative margin is a border outside


def test_pixel_edges_bound_the_pixels_the_rule_assigns():
    edges = pixel_edges(7, 4)
    np.testing.assert_array_equal(edges, [6.5, 7.5, 8.5, 9.5, 10.5])
    assert pixel_edges(np.array([0, 3]), 2).shape == (2, 3)
    # a (nearly) point-like spot puts all its energy in the pixel pixel_index says
    for x in (7.0, 7.49, 7.51, 8.5005, 9.999):
        frac = psf.pixel_fractions(np.array([x]), pixel_edges(7, 4)[:-1], 1e-4)
        assert 7 + int(np.argmax(frac)) == pixel_index(x)
        assert frac.max() == pytest.approx(1.0)


def test_every_straight_track_evaluates_the_same():
    t = np.arange(24) / 3.0
    args = (101.2, 1.302, 55.6, -0.01, 3.8)
    x, y = track_positions(*args, t)
    np.testing.assert_allclose(x, 101.2 + 1.302 * (t - 3.8), rtol=0, atol=1e-12)
    np.testing.assert_allclose(y, 55.6 - 0.01 * (t - 3.8), rtol=0, atol=1e-12)
    nan = np.full(24, np.nan)
    fits = [TrajectoryFit(*args), LineFit(*args, np.ones(24, bool), nan, nan, 0.0),
            PsfTrackFit(*args, np.eye(4), nan, nan, np.ones(24, bool), nan, True, 1)]
    for fit in fits:
        fx, fy = fit.at(t)
        np.testing.assert_array_equal(fx, x)
        np.testing.assert_array_equal(fy, y)
        assert fit.trajectory() == TrajectoryFit(*args)
    cand = TrackCandidate(0, 0, 0, 0, x_ref=101.2, y_ref=55.6, t_ref=3.8, velocity=1.302,
                          score=9.0, support=24, n_visible=24)
    cx, cy = cand.positions(t)
    np.testing.assert_array_equal(cx, track_positions(101.2, 1.302, 55.6, 0.0, 3.8, t)[0])
    np.testing.assert_array_equal(cy, np.full(24, 55.6))
    assert cand.trajectory().at(3.8) == (101.2, 55.6)
