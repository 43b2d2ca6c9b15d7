"""The stack detector's fast kernels against straightforward reference computations.

Each kernel (the noise map's block medians, the map at the candidates' pixels alone, the
candidates ranked on the divided SNR, the co-moving
stack's uint16 partial sums, the in-place row medians, the NaN-skipping region bounds, the
point-source checks' medians) is compared with the plain numpy/scipy computation it replaces,
on a simulated day sequence under stray light and on edge cases: a frame whose size is not a
multiple of the block, a saturated block, float frames, counts large enough to overflow uint16.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from giirs.detection import sky_map
from giirs.detection.point_source import flux_consistency, profile_width
from giirs.detection.stack_image import (
    box_mean,
    local_maxima,
    normalised_stack,
    refine_peaks,
    stack_peaks,
    strongest_peaks,
)
from giirs.fusion import comoving_stack, frame_shifts
from giirs.robust import row_medians
from giirs.simulate.schedule import paper_day_sequence
from giirs.tracks import TRACK_MARGIN_PX, roi_for_tracks

SIGMA = 5.0


@pytest.fixture(scope="module")
def day_frames() -> tuple[np.ndarray, np.ndarray]:
    """A morning sequence of the simulated day: stray light that grows during the sequence."""
    seq, _ = paper_day_sequence("2017-04-12", 7, step_minutes=60)
    return seq.frames, seq.times


def reference_noise_blocks(frames: np.ndarray, pixel_sigma: float) -> np.ndarray:
    """The noise map's blocks block by block in float64: every other frame, every 4th pixel,
    |frame difference - its pixel's mean| and np.median, over 0.6745 sqrt(2)."""
    f = frames[::2, ::4, ::4].astype(np.float64)
    nbx, nby = max(f.shape[1] // 4, 1), max(f.shape[2] // 4, 1)
    sigma = np.empty((nbx, nby))
    for bi in range(nbx):
        for bj in range(nby):
            d = np.diff(f[:, 4 * bi : 4 * bi + 4, 4 * bj : 4 * bj + 4], axis=0)
            sigma[bi, bj] = np.median(np.abs(d - d.mean(axis=0))) / (0.6745 * np.sqrt(2.0))
    return sigma


def expand(blocks: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Blocks to pixels, the rows and columns past the last whole block taking the edge's."""
    rows = np.minimum(np.arange(shape[0]) // 16, blocks.shape[0] - 1)
    cols = np.minimum(np.arange(shape[1]) // 16, blocks.shape[1] - 1)
    return blocks[rows][:, cols]


def edge_cases(frames: np.ndarray) -> dict[str, np.ndarray]:
    saturated = frames.copy()
    saturated[:, 40:80, 100:140] = 4095  # two whole blocks and parts of others never change
    return {
        "day": frames,
        "not a multiple of 16": frames[:, 3:250, 5:301],
        "saturated block": saturated,
        "float32": frames.astype(np.float32),
        "float64, odd size": frames[:, :-9, :-7].astype(np.float64),
    }


@pytest.mark.parametrize("case", ["day", "not a multiple of 16", "saturated block", "float32",
                                  "float64, odd size"])
def test_noise_ratio_map_is_the_block_median_of_the_frame_differences(day_frames, case):
    frames = edge_cases(day_frames[0])[case]
    sky_map._LAST.clear()
    sigma = reference_noise_blocks(frames, SIGMA)
    ratio = np.maximum(sigma / SIGMA, 1.0)
    # integer counts: exact block medians (float32 rounding of the ratio); float frames: the
    # float32 differences' rounding
    rtol = 1e-6 if frames.dtype.kind in "iu" else 1e-5
    np.testing.assert_allclose(sky_map.noise_ratio_blocks(frames, SIGMA), ratio, rtol=rtol)
    full = sky_map.noise_ratio_map(frames, SIGMA)
    assert full.shape == frames.shape[1:] and full.dtype == np.float32
    np.testing.assert_allclose(full, expand(ratio, frames.shape[1:]), rtol=rtol)
    lit = sigma[sigma > 0]
    if case == "saturated block":
        assert lit.size < sigma.size  # the saturated blocks do not count as sky
    np.testing.assert_allclose(sky_map.dark_sky_sigma(frames, SIGMA),
                               np.percentile(lit, sky_map.DARK_PERCENTILE), rtol=rtol)
    assert (ratio > 1.05).any() and (ratio == 1.0).any()  # stray light here, dark sky there


@pytest.mark.parametrize("case", ["day", "not a multiple of 16", "float32"])
@pytest.mark.parametrize("pad", [0, 7, 40])
@pytest.mark.parametrize("n_pixels", [5, 4000])  # a few blocks measured alone; the whole map
@pytest.mark.parametrize("kept", [False, True])  # the map made already, or not
def test_noise_ratio_at_pixels_is_the_map_there(day_frames, case, pad, n_pixels, kept):
    frames = edge_cases(day_frames[0])[case]
    sky_map._LAST.clear()
    n_x, n_y = frames.shape[1:]
    rng = np.random.default_rng(pad + n_pixels)
    rows = rng.integers(0, n_x + 2 * pad, n_pixels)
    cols = rng.integers(0, n_y, n_pixels)
    expected = sky_map.noise_ratio_map(frames, SIGMA)[np.clip(rows - pad, 0, n_x - 1), cols]
    if not kept:
        sky_map._LAST.clear()
    got = sky_map.noise_ratio_at(frames, SIGMA, rows, cols, pad)
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, expected)
    # asked for a few blocks, it measures those alone and keeps no map
    assert ("noise" in sky_map._LAST) == (kept or n_pixels > 100)


@pytest.mark.parametrize("threshold", [2.5, 3.5])
def test_candidates_from_the_map_at_their_pixels_are_those_of_the_divided_image(day_frames,
                                                                                threshold):
    """Ranking the thresholded local maxima on their values over the map at their pixels
    gives the peaks of the whole SNR image divided by the map: the map (>= 1) only lowers the
    SNR, so no pixel under the threshold before the division reaches it after."""
    frames, times = day_frames
    pad = 9
    _, norm, along_x = normalised_stack(frames, times, 0.7, float(np.mean(times)), 15,
                                        pad=pad, min_coverage=24, pixel_sigma=SIGMA)
    sky_map.forget_maps()
    rows = np.clip(np.arange(norm.shape[0]) - pad, 0, frames.shape[1] - 1)
    divided = norm / sky_map.noise_ratio_map(frames, SIGMA)[rows]
    assert (divided < norm).any()  # the map is not all ones here
    expected = stack_peaks(divided, along_x, threshold, 40, 1.5)
    sky_map.forget_maps()
    xs, ys = local_maxima(norm, along_x, threshold)
    values = norm[xs, ys] / sky_map.noise_ratio_at(frames, SIGMA, xs, ys, pad)
    got = strongest_peaks(xs, ys, values, threshold, 40, 1.5)
    assert got == expected and len(got) > 3


def reference_stack(frames: np.ndarray, times: np.ndarray, velocity: float, pad: int):
    """Eq. 1-2 by the definition: every frame less the mean frame, shifted, summed (float64)."""
    f = frames.astype(np.float64)
    f -= f.mean(axis=0)
    n, n_x, n_y = f.shape
    stack = np.zeros((n_x + 2 * pad, n_y))
    coverage = np.zeros(n_x + 2 * pad, int)
    for frame, s in zip(f, frame_shifts(times, velocity, float(np.mean(times))), strict=True):
        for r in range(n_x + 2 * pad):
            if 0 <= r - pad + s < n_x:
                stack[r] += frame[r - pad + s]
                coverage[r] += 1
    return stack, coverage


@pytest.mark.parametrize("case", ["12-bit uint16", "saturated 12-bit", "full-scale uint16",
                                  "uint8", "int16", "float32"])
def test_comoving_stack_equals_the_shifted_sum_of_mean_subtracted_frames(day_frames, case):
    frames, times = day_frames
    frames = frames[:, 100:160, 40:90]
    if case == "saturated 12-bit":  # 16 frames fill uint16: the partial sums are flushed
        frames = frames.copy()
        frames[:, 20:23, 10:40] = 4095
        frames[::3, 30, 5:45] = 4095
    elif case == "full-scale uint16":  # 2 frames may overflow uint16: the int32 sums only
        frames = frames.copy()
        frames[5, 10, 10] = 65000
    elif case == "uint8":
        frames = (frames // 16).astype(np.uint8)
    elif case == "int16":
        frames = frames.astype(np.int16)
    elif case == "float32":
        frames = frames.astype(np.float32)
    velocity = 0.7  # runs of 1 to 2 frames, shifts of -8 to 8 px
    for pad in (0, 9):
        stack, coverage = comoving_stack(frames, times, velocity, float(np.mean(times)),
                                         pad=pad, subtract_mean=True)
        ref, ref_coverage = reference_stack(frames, times, velocity, pad)
        np.testing.assert_array_equal(coverage, ref_coverage)
        assert stack.dtype == np.float32
        # integer counts are summed exactly, rounded once to float32 (and its 1 / C), and the
        # float64 reference leaves ~1e-13 where the exact sum is 0; float frames are summed in
        # float32 (a few ulp of the sum of C frames)
        sums = float(np.abs(frames.astype(np.float64)).sum(axis=0).max())
        atol = 4e-7 * sums if case == "float32" else 1e-9
        np.testing.assert_allclose(stack, ref, rtol=3e-7, atol=atol)
        told, _ = comoving_stack(frames, times, velocity, float(np.mean(times)), pad=pad,
                                 subtract_mean=True, peak=float(frames.max()))
        np.testing.assert_array_equal(told, stack)  # the maximum handed in, not found


def test_comoving_stack_of_long_runs_without_subtraction(day_frames):
    """A slow drift (runs of several frames share a shift), no mean subtracted."""
    frames, times = day_frames
    frames = frames[:, :50, :30]
    stack, _ = comoving_stack(frames, times, 0.05, float(np.mean(times)), pad=2)
    ref = np.zeros(stack.shape)
    for frame, s in zip(frames.astype(np.float64),
                        frame_shifts(times, 0.05, float(np.mean(times))), strict=True):
        for r in range(stack.shape[0]):
            if 0 <= r - 2 + s < frames.shape[1]:
                ref[r] += frame[r - 2 + s]
    np.testing.assert_array_equal(stack, ref.astype(np.float32))


@pytest.mark.parametrize("dtype", [np.int32, np.float32, np.float64])
@pytest.mark.parametrize("m", [175, 176])
def test_row_medians_in_place_equal_numpy_median(dtype, m):
    values = np.random.default_rng(m).integers(0, 40, (50, m)).astype(dtype)  # many ties
    expected = np.median(values, axis=1)
    work = values.copy()
    np.testing.assert_array_equal(row_medians(work, overwrite=True), expected)
    np.testing.assert_array_equal(np.sort(work, axis=1), np.sort(values, axis=1))


def test_region_bounds_skip_the_frames_off_the_track():
    rng = np.random.default_rng(4)
    x = rng.uniform(-5, 260, (6, 24))
    y = rng.uniform(0, 330, (6, 24))
    x[rng.random(x.shape) < 0.4] = np.nan
    m = TRACK_MARGIN_PX
    for k, roi in enumerate(roi_for_tracks(x, y, (256, 330))):
        xs, ys = x[k][np.isfinite(x[k])], y[k]
        r0 = max(int(np.floor(xs.min())) - m, 0)
        c0 = max(int(np.floor(ys.min())) - m, 0)
        assert (roi.r0, roi.r1, roi.c0, roi.c1) == (
            r0, max(min(int(np.ceil(xs.max())) + m + 1, 256), r0 + 1),
            c0, max(min(int(np.ceil(ys.max())) + m + 1, 330), c0 + 1))


def test_flux_consistency_reports_the_numpy_median_scatter():
    rng = np.random.default_rng(5)
    flux = 100.0 + rng.normal(0, 1, 24) * np.linspace(1, 150, 24)  # changing light
    sigma_f = np.full(24, 5.0)
    med = float(np.median(flux))
    scatter = 1.4826 * float(np.median(np.abs(flux - med))) / med
    reason = flux_consistency(flux, sigma_f)
    assert f"scatters by {100 * scatter:.0f} % of its median" in reason
    assert flux_consistency(np.full(24, 50.0) + rng.normal(0, 5, 24), sigma_f) == ""


def test_profile_width_takes_the_box_median_as_the_level():
    """A point source on a constant level of any height is as narrow as without it: the
    level is the 7 x 7 box's median."""
    stack = np.zeros((20, 20), np.float32)
    stack[10, 9:12] = (2.0, 10.0, 2.0)
    for level in (0.0, 3.0, -40.0):
        assert profile_width(stack + np.float32(level), 10, 10) == ""
    wide = stack.copy()
    wide[9:12, 6:15] += 8.0
    assert "wide across the drift" in profile_width(wide, 10, 10)


def reference_guard(frames: np.ndarray, saturation: float) -> np.ndarray | None:
    """Saturated in any frame, connected, wider across the drift than a star's clipped
    pixels, grown by a (2 GUARD_PX + 1)^2 square: scipy's label and 2-D maximum filter."""
    sat = (frames >= saturation).any(axis=0)
    labels, n = ndimage.label(sat)
    wide = [k for k in range(1, n + 1)
            if np.ptp(np.nonzero(labels == k)[1]) + 1 > sky_map.STAR_SATURATED_WIDTH_PX]
    if not wide:
        return None
    structure = np.isin(labels, wide).astype(np.uint8)
    return ndimage.maximum_filter(structure, 2 * sky_map.GUARD_PX + 1).astype(bool)


@pytest.mark.parametrize("case", ["rim", "star only", "rim, ghost and star", "corner ghost"])
def test_saturation_guard_is_the_grown_extended_structures(day_frames, case):
    frames = day_frames[0].copy()
    star = (slice(None), slice(120, 122), slice(50, 52))  # 2 x 2 clipped pixels: a star
    if case in ("rim", "rim, ghost and star"):
        frames[10:, :, 326:] = 4095  # the rim of the glow, growing during the sequence
    if case in ("star only", "rim, ghost and star"):
        frames[star] = 4095
    if case == "rim, ghost and star":
        frames[3:9, 60:70, 150:170] = 4095  # a ghost in a few frames
    if case == "corner ghost":
        frames[:4, :5, :9] = 4095
    expected = reference_guard(frames, 4095.0)
    got = sky_map._saturation_guard(frames, 4095.0)
    if case == "star only":
        assert expected is None and got is None
    else:
        assert got is not None and got.dtype == bool
        np.testing.assert_array_equal(got, expected)
        assert not got[120, 20]  # the dark sky away from the structures
        if case == "rim, ghost and star":
            assert got[52, 142] and not got[51, 142]  # GUARD_PX = 8 from the ghost's corner


def test_stack_peaks_are_the_thresholded_local_maxima(day_frames):
    """Pixels of the normalised stack above the threshold where the x-smoothed stack is a
    3 x 3 maximum (scipy's maximum_filter, edges replicated), strongest first, none within
    min_sep of a stronger one."""
    frames, times = day_frames
    stack, norm, along_x = normalised_stack(frames, times, 0.7, float(np.mean(times)), 15,
                                            pad=9, min_coverage=24, pixel_sigma=SIGMA)
    threshold = 3.0  # low: many peaks, some close together
    local_max = along_x >= ndimage.maximum_filter(along_x, 3, mode="nearest")
    xs, ys = np.nonzero((norm >= threshold) & local_max)
    expected: list[tuple[int, int]] = []
    for k in np.argsort(norm[xs, ys], kind="stable")[::-1]:
        if all(np.hypot(xs[k] - a, ys[k] - b) >= 1.5 for a, b in expected):
            expected.append((int(xs[k]), int(ys[k])))
    got = stack_peaks(norm, along_x, threshold, 40, 1.5)
    assert len(expected) > 40 and got == expected[:40]


def test_refined_peaks_are_the_centres_of_mass_of_the_positive_3x3_values():
    """Inside, at the edges and corners (the box cut, not padded) and where the box holds
    nothing positive (the pixel itself), against each box summed directly."""
    rng = np.random.default_rng(5)
    stack = rng.normal(0.0, 1.0, (12, 9)).astype(np.float32)
    stack[6, 4] = stack[7, 4] = 3.0
    stack[2:5, 2:5] = -1.0  # no positive value about (3, 3)
    rows = np.array([6, 0, 11, 0, 11, 3, 5, 7])
    cols = np.array([4, 0, 8, 5, 0, 3, 8, 0])
    x, y = refine_peaks(stack, rows, cols)
    for k, (i, j) in enumerate(zip(rows, cols, strict=True)):
        r0, c0 = max(i - 1, 0), max(j - 1, 0)
        w = np.clip(stack[r0 : i + 2, c0 : j + 2].astype(float), 0.0, None)
        if w.sum() <= 0:
            assert (x[k], y[k]) == (i, j)
            continue
        ii, jj = np.mgrid[r0 : r0 + w.shape[0], c0 : c0 + w.shape[1]]
        assert x[k] == pytest.approx((w * ii).sum() / w.sum(), abs=1e-12)
        assert y[k] == pytest.approx((w * jj).sum() / w.sum(), abs=1e-12)
    assert 6.0 < x[0] < 7.0 and (x[5], y[5]) == (3, 3)


@pytest.mark.parametrize("shape", [(276, 330), (31, 3), (4, 17)])
def test_binomial_smoothing_along_rows_is_the_one_along_columns_transposed(shape):
    """The flattened-rows path and the generic one make the same numbers, and both are scipy's
    correlation with the binomial kernel (edges reflected) to float32 rounding."""
    from giirs.detection.stack_image import BINOMIAL, binomial_smooth

    image = np.random.default_rng(shape[0]).normal(0, 30, shape).astype(np.float32)
    along_rows = binomial_smooth(image, 1)
    np.testing.assert_array_equal(along_rows, binomial_smooth(image.T.copy(), 0).T)
    np.testing.assert_array_equal(along_rows, binomial_smooth(image, -1))
    np.testing.assert_array_equal(binomial_smooth(image[:, ::-1], 1),  # a strided view
                                  binomial_smooth(image[:, ::-1].copy(), 1))
    np.testing.assert_allclose(along_rows, ndimage.correlate1d(image, BINOMIAL, 1), atol=1e-4)


def test_saturated_per_frame_counts_every_saturated_sample():
    # the two-step count (maximum over time, then the pixels it flags) equals the comparison
    # of every sample: unsigned and float frames, none saturated, and a peak handed in
    from giirs.detection.sky_map import saturated_per_frame

    rng = np.random.default_rng(11)
    frames = rng.integers(0, 4000, (7, 40, 33)).astype(np.uint16)
    frames[2, 5, 6] = frames[3, 5, 6] = frames[6, 30:34, 3] = 4095
    for cube in (frames, frames.astype(np.float32)):
        truth = np.count_nonzero(cube >= 4095, axis=(1, 2))
        assert np.array_equal(saturated_per_frame(cube, 4095), truth)
        assert np.array_equal(saturated_per_frame(cube, 4095, float(cube.max())), truth)
    assert not saturated_per_frame(frames, 5000).any()
    assert saturated_per_frame(frames[:0], 4095).shape == (0,)


@pytest.mark.parametrize("shape", [(1, 1), (5, 7), (40, 3), (262, 330)])
@pytest.mark.parametrize("size", [1, 3, 15, 31])
def test_box_mean_is_scipys_uniform_filter_with_edges_replicated(shape, size):
    # boxes wider than the image included: its edge values repeat as far as the box reaches
    image = np.random.default_rng(size).normal(100.0, 30.0, shape).astype(np.float32)
    expected = ndimage.uniform_filter(image, size, mode="nearest")
    got = box_mean(image, size)
    assert got.dtype == np.float32 and got.shape == shape
    # float32 sums in another order: rounding of a few ulp of the values
    np.testing.assert_allclose(got, expected, rtol=0, atol=2e-5 * np.abs(image).max())


def test_box_mean_refuses_an_even_box():
    with pytest.raises(ValueError, match="odd"):
        box_mean(np.zeros((4, 4), np.float32), 4)
