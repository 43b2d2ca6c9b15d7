"""The pipeline end to end on simulated sequences, against the simulation's ground truth."""

import dataclasses
import json
import re

import numpy as np
import pytest

from giirs import measure, pipeline
from giirs.pipeline import PipelineConfig, process
from giirs.recorder import MemoryRecorder
from giirs.simulate import BackgroundConfig, PixelStar, multi_star_scene

REQUIRED = {"sequence", "status", "reason", "target", "stars"}
STAR_KEYS = {"catalog_id", "magnitude", "fit", "frames", "residual_rms", "flux"}


def scene(stars, sigma_n=4.0, seed=0, **kw):
    return multi_star_scene(stars, sigma_n=sigma_n, seed=seed, **kw)


def mean_error(star, truth_star):
    tx, ty = np.asarray(truth_star.x), np.asarray(truth_star.y)
    return float(np.mean([np.hypot(f.x - tx[f.i], f.y - ty[f.i]) for f in star.frames]))


def match(result, truth):
    """Mean error of each true star's nearest detected star (inf when none)."""
    out = []
    for t in truth.stars:
        errs = [mean_error(s, t) for s in result.stars]
        out.append(min(errs) if errs else np.inf)
    return out


@pytest.mark.parametrize("mag, sigma_n, tol", [(4.0, 2.0, 0.003), (6.0, 6.0, 0.02),
                                                (7.0, 10.0, 0.06)])
def test_single_star_found_and_accurate(mag, sigma_n, tol):
    seq, truth = scene([PixelStar(122.8, 165.37, mag)], sigma_n=sigma_n, seed=3)
    result = process(seq)
    assert result.status == "ok", result.reason
    assert len(result.stars) == 1 and result.target == 0
    assert match(result, truth)[0] < tol
    fit = result.stars[0].fit
    assert fit.vx == pytest.approx(seq_velocity(seq), rel=0.05)


def seq_velocity(seq):
    from giirs import instrument

    return float(instrument.drift_velocity(seq.los_dec))


def test_paper_method_shows_the_y_phase_bias_that_ours_removes():
    # y at a quarter pixel: the COM of a 0.3 px PSF is pulled towards the pixel centre (Fig. 15)
    seq, truth = scene([PixelStar(122.8, 165.25, 5.0)], sigma_n=0.0)
    ours = process(seq)
    paper = process(seq, PipelineConfig.paper())
    assert paper.status == "ok" and ours.status == "ok"
    ty = truth.stars[0].y[0]
    eps_y_paper = np.mean([abs(f.y - ty) for f in paper.stars[0].frames])
    eps_y_ours = np.mean([abs(f.y - ty) for f in ours.stars[0].frames])
    assert eps_y_paper > 0.02
    assert eps_y_ours < 0.002
    assert eps_y_paper > 10 * eps_y_ours


@pytest.mark.parametrize("sigma_n", [0.0, 4.0, 10.0, 30.0])
def test_no_false_track_on_star_free_sequences(sigma_n):
    bg = BackgroundConfig(hot_pixels=5, cosmic_rays=4)
    for seed in range(3):
        seq, _ = scene([], sigma_n=sigma_n, seed=seed, background=bg, target=None)
        result = process(seq)
        assert result.status == "no_star", (sigma_n, seed, result.reason)
        assert result.stars == ()


def test_cosmic_rays_and_hot_pixels_do_not_disturb_a_star():
    bg = BackgroundConfig(hot_pixels=20, cosmic_rays=15)
    seq, truth = scene([PixelStar(122.8, 165.6, 6.0)], sigma_n=6.0, seed=5, background=bg)
    result = process(seq)
    assert result.status == "ok"
    assert len(result.stars) == 1
    assert match(result, truth)[0] < 0.03


def test_two_stars_three_pixels_apart_are_both_measured():
    seq, truth = scene([PixelStar(122.8, 160.3, 5.0), PixelStar(124.1, 163.3, 5.5)],
                       sigma_n=4.0, seed=2)
    result = process(seq)
    assert len(result.stars) == 2
    errs = match(result, truth)
    assert max(errs) < 0.03, errs


def test_target_is_the_star_nearest_the_prediction():
    seq, truth = scene([PixelStar(100.0, 100.2, 5.0), PixelStar(150.0, 230.4, 5.0)],
                       sigma_n=2.0, target=1, target_offset=(1.0, -1.5))
    result = process(seq)
    assert result.status == "ok"
    target = result.stars[result.target]
    assert mean_error(target, truth.stars[1]) < 0.01


def test_prediction_far_from_any_star_is_rejected():
    seq, _ = scene([PixelStar(100.0, 100.2, 5.0)], sigma_n=2.0, target_xy=(200.0, 300.0))
    result = process(seq)
    assert result.status == "rejected"
    assert "within" in result.reason
    assert len(result.stars) == 1 and result.target is None  # the track is still reported


def test_result_record_follows_the_design_contract():
    seq, _ = scene([PixelStar(122.8, 165.5, 5.0)], sigma_n=2.0)
    record = json.loads(process(seq).to_json())
    assert REQUIRED <= set(record)
    star = record["stars"][0]
    assert STAR_KEYS <= set(star)
    assert set(star["fit"]) == {"x0", "vx", "y0", "vy", "t_ref"}
    frame = star["frames"][0]
    assert {"i", "t", "x", "y", "x_com", "y_com"} <= set(frame)
    # the trajectory fit's per-frame positions are the fitted line at t_i
    fit = star["fit"]
    for f in star["frames"]:
        assert f["x"] == pytest.approx(fit["x0"] + fit["vx"] * (f["t"] - fit["t_ref"]))


def test_recorder_sees_every_intermediate():
    seq, _ = scene([PixelStar(122.8, 165.5, 5.0)], sigma_n=2.0)
    rec = MemoryRecorder()
    result = process(seq, recorder=rec)
    assert rec.sequence is seq and rec.result is result
    for name in ("raw", "noise", "segment", "fusion", "stack", "detect", "centroid", "fit"):
        assert name in rec.stages, name
    c = seq.n_frames
    assert rec.stages["raw"][0]["frames"] is seq.frames
    assert rec.stages["noise"][0]["mask"].shape == (c, 256, 330)
    assert rec.stages["noise"][0]["denoised"].min() >= 0
    assert rec.stages["segment"][0]["thresholds"].shape == (c,)
    assert rec.stages["fusion"][0]["fused"].shape == (256, 330)
    cands = rec.stages["detect"][0]["candidates"]
    assert any(cd.accepted for cd in cands)
    assert {p["method"] for p in rec.stages["fit"]} == {"lsf", "psf"}
    assert rec.stages["centroid"][0]["x_com"].shape == (c,)
    assert any("status ok" in m for _, m in rec.messages)


class _Refusing:
    """A disabled recorder must receive no image intermediate: only the small stages that
    every recorder gets (the candidate list, the identification)."""

    enabled = False

    def begin(self, sequence, config):
        self.stages = []

    def stage(self, name, **payload):
        if name not in ("detect", "recognise"):
            raise AssertionError(f"stage {name} sent to a disabled recorder")
        images = [k for k, v in payload.items() if getattr(v, "ndim", 0) >= 2]
        assert not images, f"stage {name} sent images {images} to a disabled recorder"
        self.stages.append(name)

    def log(self, message, level="INFO"):
        pass

    def end(self, result):
        self.result = result


def test_disabled_recorder_costs_nothing():
    seq, _ = scene([PixelStar(122.8, 165.5, 5.0)], sigma_n=2.0)
    rec = _Refusing()
    assert process(seq, recorder=rec).status == "ok"
    assert rec.stages == ["detect"]


def test_errors_become_an_error_record(monkeypatch):
    seq, _ = scene([PixelStar(122.8, 165.5, 5.0)], sigma_n=2.0)

    def boom(*a, **k):
        raise RuntimeError("detector exploded")

    monkeypatch.setattr(pipeline, "detect_stack", boom)
    rec = MemoryRecorder()
    result = process(seq, recorder=rec)
    assert result.status == "error" and "detector exploded" in result.reason
    assert rec.result is result


def test_config_is_frozen_and_validated():
    cfg = PipelineConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.detector = "line"
    with pytest.raises(ValueError, match="detector"):
        PipelineConfig(detector="hough")
    assert json.loads(cfg.to_json())["detector"] == "stack"
    assert PipelineConfig.paper().refine == "lsf"


@pytest.mark.parametrize("x0, y0", [(-4.0, 120.4), (248.0, 200.3), (100.0, 0.8),
                                    (120.0, 328.6)],
                         ids=["entering", "leaving", "y-edge-low", "y-edge-high"])
def test_tracks_cut_by_the_frame_edge_are_found(x0, y0):
    seq, truth = scene([PixelStar(x0, y0, 5.5)], sigma_n=4.0, seed=1)
    result = process(seq)
    assert result.status == "ok", result.reason
    assert len(result.stars) == 1
    assert match(result, truth)[0] < 0.1


def test_saturated_bright_star_is_measured_and_flagged():
    seq, truth = scene([PixelStar(122.8, 165.4, 1.5)], sigma_n=4.0, seed=1)
    assert (seq.frames >= 4095).any()
    result = process(seq)
    assert result.status == "ok", result.reason
    star = result.stars[result.target]
    assert star.extra["saturated"] is True
    assert match(result, truth)[0] < 0.1


def test_no_false_track_under_midnight_stray_light():
    from giirs.simulate import StrayLightConfig

    bg = BackgroundConfig(hot_pixels=10, cosmic_rays=5)
    for seed in range(4):
        seq, _ = scene([], sigma_n=6.0, seed=seed, background=bg, target=None,
                       straylight=StrayLightConfig(strength=1.0))
        assert (seq.frames >= 4095).any()  # the sky saturates in places
        result = process(seq)
        assert result.status == "no_star", (seed, result.reason)


def test_star_under_midnight_stray_light_is_measured():
    from giirs.simulate import StrayLightConfig

    seq, truth = scene([PixelStar(122.8, 120.4, 6.0)], sigma_n=6.0, seed=2,
                       straylight=StrayLightConfig(strength=1.0))
    result = process(seq)
    assert result.status == "ok", result.reason
    assert match(result, truth)[0] < 0.1


def test_tracks_checked_together_come_out_as_each_alone():
    # The stack detector checks all its candidates at once (tens under stray light), with
    # regions of several shapes, some cut by the frame edge: each must get what it would get
    # checked alone, to the bit.
    from giirs import instrument
    from giirs.detection import frame_checks as fc
    from giirs.geometry import on_detector
    from giirs.noise import exclusion_counts, exclusion_masks, remove_fixed_noise
    from giirs.simulate import StrayLightConfig
    from giirs.tracks import roi_for_track

    seq, _ = scene([PixelStar(122.8, 120.4, 6.0)], sigma_n=6.0, seed=2,
                   straylight=StrayLightConfig(strength=1.0))
    times, shape = seq.times, seq.frames.shape[1:]
    velocity = float(instrument.drift_velocity(seq.los_dec))
    tracks = []
    for x_ref, y_ref in [(122.8, 120.4), (3.2, 60.0), (250.7, 200.3), (128.0, 0.6),
                         (60.5, 328.9), (90.0, 150.0), (-2.5, 10.4)]:
        x = x_ref + velocity * (times - times.mean())
        y = np.full_like(times, y_ref)
        tracks.append(fc.PredictedTrack(x_ref, y_ref, x, y, on_detector(x, y, shape)))
    counts = exclusion_counts(seq.n_frames, 5)
    for local_background in (True, False):
        together = fc.track_evidence(seq.frames, tracks, 5, counts, local_background)
        assert len({together[t][1].shape for t in tracks}) >= 3
        for track in tracks:
            roi, raw, denoised, flux, sigma = together[track]
            alone = fc.track_evidence(seq.frames, [track], 5, counts, local_background)
            a_roi, a_raw, a_denoised, a_flux, a_sigma = alone[track]
            assert roi == a_roi and roi == roi_for_track(track.x_pred, track.y_pred, shape)
            np.testing.assert_array_equal(raw, roi.cut(seq.frames))
            np.testing.assert_array_equal(denoised, a_denoised)
            np.testing.assert_array_equal(  # Eq. 4 of this region by itself
                denoised, remove_fixed_noise(raw, exclusion_masks(raw, 5), clip=False))
            np.testing.assert_array_equal(flux, a_flux)  # NaN where off the detector
            assert sigma == a_sigma and np.isfinite(flux).sum() == track.vis.sum()


def test_other_frame_rates_use_their_own_exposure_and_drift():
    # 2 Hz: 0.65 px per frame, a 0.5 s exposure smear; the fit must follow the sequence's rate.
    seq, truth = scene([PixelStar(115.0, 165.3, 5.0)], sigma_n=2.0, seed=4, frame_rate=2.0)
    assert seq.frame_rate == 2.0
    result = process(seq)
    assert result.status == "ok", result.reason
    assert match(result, truth)[0] < 0.005


def test_measurement_reuses_the_detector_work_without_changing_it():
    # The stack detector hands its Eq. 4 region and centres of mass on; measuring the track
    # from scratch must give the same numbers.
    seq, _ = scene([PixelStar(100.0, 50.3, 6.0), PixelStar(180.0, 200.6, 5.0)], sigma_n=5.0,
                   seed=4)
    config = PipelineConfig()
    from giirs import instrument
    from giirs.detection import detect_stack

    config = dataclasses.replace(config, psf=dataclasses.replace(config.psf, exposure=1 / 3))
    cands, _ = detect_stack(seq.frames, seq.times, velocity=float(instrument.drift_velocity(
        seq.los_dec)), n_s=5, noise_sigma=5.0, saturation=4095)
    accepted = [c for c in cands if c.accepted]
    assert len(accepted) == 2 and all(c.evidence is not None for c in accepted)
    assert any(c.evidence.line is not None for c in accepted)  # bright: every frame strong
    for cand in accepted:
        reused = pipeline.measure_track(seq.frames, seq.times, cand, n_s=5, noise_sigma=5.0,
                                        config=config)
        fresh = pipeline.measure_track(seq.frames, seq.times,
                                       dataclasses.replace(cand, evidence=None), n_s=5,
                                       noise_sigma=5.0, config=config)
        np.testing.assert_array_equal(reused.x_com, fresh.x_com)
        np.testing.assert_array_equal(reused.com_flux, fresh.com_flux)
        assert (reused.lsf.x0, reused.lsf.y0, reused.lsf.vx) == (fresh.lsf.x0, fresh.lsf.y0,
                                                                  fresh.lsf.vx)
        np.testing.assert_array_equal(reused.x, fresh.x)
        np.testing.assert_array_equal(reused.y, fresh.y)


def _fallbacks(result, rec):
    warned = [m for level, m in rec.messages if level == "WARN"]
    return [s.extra.get("fit_fallback") for s in result.stars], warned


def test_psf_fit_that_does_not_converge_says_so_in_the_record_and_the_log():
    seq, _ = scene([PixelStar(122.8, 165.37, 5.0)], sigma_n=4.0, seed=3)
    config = PipelineConfig(psf=dataclasses.replace(PipelineConfig().psf, max_nfev=1))
    rec = MemoryRecorder()
    result = process(seq, config, recorder=rec)
    assert result.status == "ok"
    star = result.stars[0]
    assert star.extra["method"] == "lsf"
    reasons, warned = _fallbacks(result, rec)
    assert reasons[0].startswith("PSF fit did not converge (") and "Levenberg" in reasons[0]
    assert reasons[0].endswith("; the line fit (Eq. 13-14) stands")
    assert f"star 0: {reasons[0]}" in warned
    # and without a fallback there is no such key and no such warning
    result = process(seq, recorder=(rec := MemoryRecorder()))
    reasons, warned = _fallbacks(result, rec)
    assert reasons == [None] and not any("PSF fit" in m for m in warned)


def test_psf_fit_that_moves_too_far_or_fails_says_so(monkeypatch):
    seq, _ = scene([PixelStar(122.8, 165.37, 5.0)], sigma_n=4.0, seed=3)
    fit_track_psf = measure.fit_track_psf

    def moved(*args, **kw):  # the fit lands on another spot, 3.5 px away along y
        fit = fit_track_psf(*args, **kw)
        return dataclasses.replace(fit, y0=fit.y0 + 3.5)

    def singular(*args, **kw):
        raise np.linalg.LinAlgError("Singular matrix")

    def no_room(cube, times, init, **kw):  # neighbours on both sides, 0.4 px away
        return fit_track_psf(cube, times, init, **{**kw, "y_limits": (init.y0 - 0.2,
                                                                      init.y0 + 0.2)})

    # (the seed is the phase-corrected line fit: a few hundredths from where the fit lands)
    expected = {moved: r"PSF fit moved \([+-]0\.0\d, \+3\.[45]\d\) px from its seed \(limit 3 px\)",
                singular: r"PSF fit failed in its linear algebra \(Singular matrix\)",
                no_room: r"PSF fit impossible: columns \d+\.\.\d+ leave no room for the fit"}
    for replacement, pattern in expected.items():
        monkeypatch.setattr(measure, "fit_track_psf", replacement)
        rec = MemoryRecorder()
        result = process(seq, recorder=rec)
        reasons, warned = _fallbacks(result, rec)
        assert result.stars[0].extra["method"] == "lsf"
        stands = r"; the line fit \(Eq. 13-14\) stands"
        # the default estimates the width, so the fit is tried again with the width held
        held = r"; with the width held at 0\.3 px: "
        assert re.fullmatch(pattern + held + pattern + stands, reasons[0]), reasons[0]
        assert f"star 0: {reasons[0]}" in warned


def test_a_runaway_width_estimate_falls_back_to_the_held_width(monkeypatch):
    """A free-width fit that leaves its seed is retried with the width held (not the line fit),
    and the record says so."""
    seq, truth = scene([PixelStar(122.8, 165.37, 5.0)], sigma_n=4.0, seed=3)
    fit_track_psf = measure.fit_track_psf

    def runaway(*args, config, **kw):
        fit = fit_track_psf(*args, config=config, **kw)
        return fit if config.psf_mode == "fixed" else dataclasses.replace(fit, y0=fit.y0 + 3.5)

    monkeypatch.setattr(measure, "fit_track_psf", runaway)
    result = process(seq)
    [star] = result.stars
    assert star.extra["method"] == "psf"
    assert re.fullmatch(r"PSF fit moved .* px from its seed \(limit 3 px\); the fit with the "
                        r"width held at 0\.3 px stands", star.extra["fit_fallback"])
    x, y = star.fit.at(seq.times)
    tx, ty = np.asarray(truth.stars[0].x), np.asarray(truth.stars[0].y)
    assert np.max(np.hypot(x - tx, y - ty)) < 0.1
