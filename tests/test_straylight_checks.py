"""Stray light: the calibrated midnight, the glare setting and the point-source checks.

Against simulation truth: on star-free glare sequences every reported track is false, so the
pipeline must report none; with a star it must measure it or refuse with a reason, never
report a wrong centroid; each check must reject what it is meant to and pass real stars.
"""

from __future__ import annotations

import numpy as np
import pytest

from giirs import instrument
from giirs.detection import REJECTION_NAMES, DetectionConfig
from giirs.detection.point_source import (
    CHECKS,
    MAX_PROFILE_WIDTH_PX,
    flux_consistency,
    profile_width,
    saturated_surroundings,
)
from giirs.pipeline import PipelineConfig, process
from giirs.reproduce.table8_eval import evaluate
from giirs.simulate import PresetOptions, make_preset
from giirs.simulate.glare import glare_config
from giirs.simulate.schedule import glare_night, is_midnight, paper_day_sequence
from giirs.simulate.straylight import (
    CALIBRATED_PEAK,
    CALIBRATED_WIDTH_H,
    MIDNIGHT_RIM_PX,
    calibrated_config,
    calibrated_strength,
)


def test_calibrated_strength_is_the_lorentzian_of_the_docs():
    assert calibrated_strength(0.0) == pytest.approx(CALIBRATED_PEAK)
    assert calibrated_strength(24.0) == pytest.approx(CALIBRATED_PEAK)
    assert calibrated_strength(CALIBRATED_WIDTH_H) == pytest.approx(CALIBRATED_PEAK / 2)
    assert calibrated_strength(-CALIBRATED_WIDTH_H) == pytest.approx(CALIBRATED_PEAK / 2)
    hours = np.linspace(0, 12, 49)
    assert np.all(np.diff(calibrated_strength(hours)) < 0)  # falls off away from midnight
    assert calibrated_config(0.0).rim_px == pytest.approx(MIDNIGHT_RIM_PX)
    assert calibrated_config(12.0).rim_px == 0.0


def test_midnight_window_is_table8s():
    assert is_midnight(22.5) and is_midnight(0.0) and is_midnight(1.49)
    assert not is_midnight(1.5) and not is_midnight(22.49) and not is_midnight(12.0)


def test_calibrated_midnight_saturates_the_rim_and_grows_during_the_sequence():
    seq, truth = paper_day_sequence("2017-04-12", 0, step_minutes=30.0, seed=3)
    rim = int(round(MIDNIGHT_RIM_PX))
    assert (seq.frames[:, 8:-8, :rim] == instrument.SATURATION_COUNTS).all()
    assert truth.params["midnight"] and truth.params["straylight_strength"] == CALIBRATED_PEAK
    # the glow next to the rim grows by ~38 % of its ~60-80 counts over the sequence
    near = seq.frames[:, 100:160, rim + 1: rim + 20].astype(float).mean(axis=(1, 2))
    assert 10 < near[-3:].mean() - near[:3].mean() < 40
    noon, _ = paper_day_sequence("2017-04-12", 24, step_minutes=30.0, seed=3)
    assert not (noon.frames >= instrument.SATURATION_COUNTS).any()


@pytest.mark.parametrize("strength", [0.5, 2.0])
def test_glare_reaches_its_strength_at_the_edge_and_ghosts_saturate(strength):
    cfg = glare_config(strength, np.random.default_rng(1))
    assert len(cfg.ghosts) >= 2
    assert all(g.amplitude > instrument.SATURATION_COUNTS for g in cfg.ghosts)
    [(seq, truth)] = make_preset("glare-empty", PresetOptions(strength=strength, seed=1))
    edge = seq.frames[0, int(cfg.source_xy[0]), 0]
    assert truth.params["glare_strength"] == strength
    if strength >= 1:
        assert edge == instrument.SATURATION_COUNTS
        assert np.mean(seq.frames >= instrument.SATURATION_COUNTS) > 0.15
    else:
        assert 0.3 * instrument.SATURATION_COUNTS < edge < 0.8 * instrument.SATURATION_COUNTS


@pytest.mark.parametrize("strength", [0.5, 1.0, 2.0])
def test_no_false_track_on_star_free_glare(strength):
    for seq, _ in glare_night(strength, step_minutes=45.0, seed=5, stars=False):
        result = process(seq)
        assert result.stars == () and result.status in ("no_star", "rejected"), seq.seq_id
        assert sum(result.extra["rejected_candidates"].values()) <= result.extra["n_candidates"]


def test_without_the_checks_glare_makes_false_tracks():
    """The checks and sky maps are what keeps these sequences clean (the ablation in small)."""
    none = PipelineConfig(detection=DetectionConfig(point_checks=(), sky_maps=False))
    false = 0
    for seq, _ in glare_night(0.5, step_minutes=30.0, seed=0, stars=False):
        false += len(process(seq, none).stars)
        assert process(seq).stars == ()
    assert false > 0


def test_glare_with_stars_gives_no_wrong_centroid_and_a_reason_for_every_refusal():
    outcomes = [evaluate(seq, truth, "ours")
                for g in (1.0, 2.0)
                for seq, truth in glare_night(g, step_minutes=60.0, seed=2)]
    assert not any(o.wrong for o in outcomes)
    assert all(o.reason for o in outcomes if o.status != "ok")
    assert all(o.false_tracks == 0 for o in outcomes)


def test_rejection_counts_are_named_in_the_record():
    [(seq, _)] = make_preset("glare", PresetOptions(strength=1.0, seed=4))
    counts = process(seq).extra["rejected_candidates"]
    assert counts and set(counts) <= set(REJECTION_NAMES)


def test_saturated_surroundings_rejects_a_ghost_edge_and_passes_a_saturating_star():
    frames = np.full((6, 40, 40), 200, np.uint16)
    x, y = np.full(6, 20.0), np.full(6, 20.0)
    assert saturated_surroundings(frames, x, y, 4095) == ""
    frames[:, 20, 20] = 4095  # the star's own core saturates: allowed
    assert saturated_surroundings(frames, x, y, 4095) == ""
    frames[2:, 24:30, 14:26] = 4095  # a ghost 4 px away
    assert "saturated" in saturated_surroundings(frames, x, y, 4095)
    assert saturated_surroundings(frames, x, y, None) == ""


def test_profile_width_tells_a_point_from_a_streak():
    stack = np.zeros((30, 30), np.float32)
    stack[14:17, 15] = 100.0  # a point across y (the drift smear is along x)
    stack[14:17, 14] = stack[14:17, 16] = 5.0
    assert profile_width(stack, 15, 15) == ""
    wide = np.zeros_like(stack)
    wide[14:17, 12:19] = 100.0  # 7 px across the drift
    assert f"limit {MAX_PROFILE_WIDTH_PX:g}" in profile_width(wide, 15, 15)


def test_flux_consistency_passes_steady_light_and_rejects_changing_light():
    rng = np.random.default_rng(0)
    sigma = np.full(24, 10.0)
    assert flux_consistency(50 + rng.normal(0, 10, 24), sigma) == ""  # faint star
    assert flux_consistency(5000 * (1 + 0.2 * np.sin(np.arange(24))), sigma) == ""  # phases
    assert "not positive" in flux_consistency(rng.normal(-20, 10, 24), sigma)
    changing = np.r_[np.full(12, 5.0), np.full(12, 400.0)]
    assert "changing light" in flux_consistency(changing, sigma)


def test_checks_are_configurable_and_validated():
    assert DetectionConfig().point_checks == CHECKS
    assert DetectionConfig(point_checks=["local_snr"]).point_checks == ("local_snr",)
    with pytest.raises(ValueError, match="unknown point-source check"):
        DetectionConfig(point_checks=("nope",))
    cfg = PipelineConfig.from_dict(PipelineConfig().to_dict())
    assert cfg == PipelineConfig()


def test_a_target_under_saturated_glare_is_rejected_with_the_reason():
    seen = 0
    for seq, truth in glare_night(2.0, step_minutes=30.0, seed=0):
        i, j = int(round(truth.stars[0].x[12])), int(round(truth.stars[0].y[12]))
        if (seq.frames[12, i - 1: i + 2, j - 1: j + 2] >= instrument.SATURATION_COUNTS).all():
            result = process(seq)
            assert result.status == "rejected" and "saturated stray-light" in result.reason
            seen += 1
    assert seen >= 2
