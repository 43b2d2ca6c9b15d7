"""Fixed-noise removal: Eq. 1, Eq. 4 (hand-computed on a tiny cube) and Eq. 5."""

import numpy as np
import pytest

from giirs.noise import exclusion_counts, exclusion_masks, global_mask, remove_fixed_noise


def test_eq4_mask_by_hand_on_tiny_cube():
    # 12 frames of one pixel with values 0..11 and N^s = 5 (the smallest C the rule allows).
    cube = np.arange(12, dtype=float).reshape(12, 1, 1)
    masks = exclusion_masks(cube, 5)
    # Frame 0 uses frames 6..11, frame 5 uses frame 11 only, frame 6 frame 0 only, frame 11
    # frames 0..5.
    assert masks[0, 0, 0] == pytest.approx(np.mean([6, 7, 8, 9, 10, 11]))
    assert masks[5, 0, 0] == pytest.approx(11.0)
    assert masks[6, 0, 0] == pytest.approx(0.0)
    assert masks[11, 0, 0] == pytest.approx(np.mean([0, 1, 2, 3, 4, 5]))
    assert list(exclusion_counts(12, 5)) == [6, 5, 4, 3, 2, 1, 1, 2, 3, 4, 5, 6]


def test_eq4_matches_direct_definition_on_random_cube():
    rng = np.random.default_rng(1)
    cube = rng.integers(0, 4096, size=(24, 7, 5)).astype(np.uint16)
    n_s = 5
    masks = exclusion_masks(cube, n_s)
    for i in range(24):
        far = [k for k in range(24) if abs(k - i) > n_s]
        np.testing.assert_allclose(masks[i], cube[far].astype(float).mean(axis=0), rtol=1e-5)


def test_eq4_rejects_too_few_frames():
    with pytest.raises(ValueError, match="too few"):
        exclusion_masks(np.zeros((11, 2, 2)), 5)


def test_eq1_is_the_mean_frame():
    cube = np.arange(24 * 6, dtype=np.uint16).reshape(24, 2, 3)
    np.testing.assert_allclose(global_mask(cube), cube.mean(axis=0))


def test_eq5_clips_negative_and_keeps_star():
    frames = np.full((24, 3, 3), 100.0)
    frames[10, 1, 1] = 150.0  # a star in frame 10 only
    masks = exclusion_masks(frames, 5)
    out = remove_fixed_noise(frames, masks)
    # Eq. 4 leaves the star's frame out of its own mask: the full 50 counts survive.
    assert out[10, 1, 1] == pytest.approx(50.0)
    assert out.min() == 0.0
    # Eq. 1 would take 50/24 off the star.
    assert remove_fixed_noise(frames, global_mask(frames))[10, 1, 1] == pytest.approx(
        50 - 50 / 24, rel=1e-6)
    unclipped = remove_fixed_noise(frames, masks, clip=False)
    assert unclipped.min() < 0  # frames far from 10 see the star in their mask


def test_eq4_small_frames_path_equals_the_running_window(monkeypatch):
    # Regions of interest take a vectorised cumulative-sum path; integer counts must come out
    # bit-identical to the running window used for whole frames.
    from giirs import noise

    cube = np.random.default_rng(3).integers(0, 4096, size=(24, 22, 12)).astype(np.uint16)
    small = exclusion_masks(cube, 5)
    monkeypatch.setattr(noise, "_SMALL_FRAME_PIXELS", 0)
    np.testing.assert_array_equal(small, exclusion_masks(cube, 5))
