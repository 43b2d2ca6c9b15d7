"""Segmentation (Eq. 6-7), fusion (Eq. 8) and the co-moving stack."""

import numpy as np
import pytest

from giirs.fusion import comoving_stack, frame_shifts, fuse
from giirs.segment import segment, segmentation_thresholds


def test_threshold_uses_nonzero_pixels_only():
    frame = np.zeros((1, 4, 4))
    frame[0, 0, :4] = [1.0, 2.0, 3.0, 6.0]
    t = segmentation_thresholds(frame, alpha=3.0)
    values = np.array([1.0, 2.0, 3.0, 6.0])
    assert t[0] == pytest.approx(values.mean() + 3 * values.std())


def test_threshold_falls_back_to_all_pixels_without_noise():
    # Only a star is non-zero: its own statistics would hide it; the whole frame is used.
    frame = np.zeros((1, 20, 20))
    frame[0, 5, 5:7] = [100.0, 60.0]
    t = segmentation_thresholds(frame)
    flat = frame.ravel()
    assert t[0] == pytest.approx(flat.mean() + 3 * flat.std())
    assert (segment(frame, t) > 0).sum() == 2


def test_segment_keeps_values_at_or_above_threshold():
    d = np.array([[[1.0, 5.0], [4.0, 0.0]]])
    out = segment(d, np.array([4.0]))
    np.testing.assert_array_equal(out, [[[0.0, 5.0], [4.0, 0.0]]])


def test_fuse_is_the_sum():
    seg = np.random.default_rng(0).random((24, 5, 6)).astype(np.float32)
    np.testing.assert_allclose(fuse(seg), seg.sum(axis=0), rtol=1e-6)


def test_comoving_stack_gathers_a_moving_point():
    times = np.arange(24) / 3.0
    v = 1.5  # px/s: 0.5 px per frame
    t_ref = float(times.mean())
    frames = np.zeros((24, 40, 5), np.float32)
    shifts = frame_shifts(times, v, t_ref)
    for i, s in enumerate(shifts):
        frames[i, 20 + s, 2] = 10.0  # the point at row 20 at t_ref, moving with v
    stack, coverage = comoving_stack(frames, times, v, t_ref)
    assert stack[20, 2] == pytest.approx(240.0)
    assert stack.sum() == pytest.approx(240.0)
    assert coverage[20] == 24 and coverage[0] < 24
    # Subtracting a constant background removes it from every covered row.
    bg = np.full((40, 5), 3.0, np.float32)
    stack2, _ = comoving_stack(frames + bg, times, v, t_ref, background=bg)
    np.testing.assert_allclose(stack2, stack, atol=1e-4)
    # The mean frame accumulated in the same pass gives the same as passing it in.
    rng = np.random.default_rng(2)
    cube = rng.integers(100, 200, size=(24, 40, 5)).astype(np.uint16)
    a, _ = comoving_stack(cube, times, v, t_ref, background=cube.mean(axis=0, dtype=np.float32),
                          pad=3)
    b, cov = comoving_stack(cube, times, v, t_ref, subtract_mean=True, pad=3)
    np.testing.assert_allclose(a, b, atol=2e-3)
    assert cov.shape == (46,) and cov.max() == 24


def test_comoving_stack_of_integer_frames_equals_the_float_sum():
    # Integer frames are accumulated exactly in int32; the float path must agree.
    times = np.arange(24) / 3.0
    rng = np.random.default_rng(5)
    cube = rng.integers(0, 4096, size=(24, 50, 7)).astype(np.uint16)
    for subtract_mean in (False, True):
        a, cov_a = comoving_stack(cube, times, 1.3, 4.0, pad=6, subtract_mean=subtract_mean)
        b, cov_b = comoving_stack(cube.astype(np.float64), times, 1.3, 4.0, pad=6,
                                  subtract_mean=subtract_mean)
        np.testing.assert_array_equal(cov_a, cov_b)
        np.testing.assert_allclose(a, b, atol=0.05)  # float32 rounding of ~1e5-count sums
        assert a.dtype == np.float32


def test_binomial_smoothing_equals_scipy_correlate1d():
    from scipy import ndimage

    from giirs.detection.stack_image import BINOMIAL, binomial_smooth

    image = np.random.default_rng(1).normal(0, 10, (31, 17)).astype(np.float32)
    for axis in (0, 1):
        np.testing.assert_allclose(binomial_smooth(image, axis),
                                   ndimage.correlate1d(image, BINOMIAL, axis), atol=1e-5)

