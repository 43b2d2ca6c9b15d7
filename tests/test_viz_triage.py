"""viz triage: anomaly features against simulation truth, and ``summarize`` on bad files."""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from giirs import instrument
from giirs.pipeline import process
from giirs.recorder import MemoryRecorder
from giirs.simulate import make_preset
from giirs.simulate.background import BackgroundConfig, vignetting_map
from giirs.simulate.straylight import StrayLightConfig, straylight_cube
from viz import make_recorder, open_recording, summarize
from viz.features import frame_features, reason_category, record_features, rejection_name
from viz.summary_table import SUMMARY_DTYPES


@pytest.fixture(scope="module")
def night_and_day(tmp_path_factory: pytest.TempPathFactory) -> tuple[pd.DataFrame, dict]:
    """The midnight preset and a mid-morning one, recorded with the summary policy only."""
    out = tmp_path_factory.mktemp("triage")
    seqs = {name: make_preset(name)[0][0] for name in ("midnight", "single")}
    memories = {}
    for name, seq in seqs.items():
        process(seq, recorder=make_recorder("summary", out))
        memories[name] = MemoryRecorder()
        process(seq, recorder=memories[name])
    table = summarize(out).set_index("sequence")
    return table, {"seqs": seqs, "memories": memories}


def _slope(t: np.ndarray, v: np.ndarray) -> float:
    return float(np.polyfit(t, v, 1)[0])


def test_midnight_stray_light_features_match_the_simulated_glow(night_and_day) -> None:
    table, ctx = night_and_day
    seq = ctx["seqs"]["midnight"]
    # Truth: the noiseless glow the simulator added (strength 1, shaded by the lens hood)
    # over the fixed background (about 200 counts): where it clips and how its median grows.
    glow = straylight_cube(StrayLightConfig(strength=1.0), seq.times,
                           vignetting_map(BackgroundConfig().vignetting))
    true_area = np.count_nonzero(glow + 200.0 >= instrument.SATURATION_COUNTS, axis=(1, 2))
    true_trend = _slope(seq.times, np.median(glow[:, ::4, ::4], axis=(1, 2)))
    row = table.loc["midnight"]
    assert row.saturated_area_px == pytest.approx(true_area.mean(), rel=0.05)
    assert row.saturated_area_max_px == pytest.approx(true_area.max(), rel=0.05)
    assert row.saturated_growth_px_s == pytest.approx(_slope(seq.times, true_area), rel=0.05)
    assert row.background_trend == pytest.approx(true_trend, rel=0.05)


def test_midnight_looks_worse_than_day_in_a_summary_only_recording(night_and_day) -> None:
    table, _ = night_and_day
    night, day = table.loc["midnight"], table.loc["single"]
    assert (table.recorded == "summary").all()  # no image stage was recorded
    assert night.saturated_area_px > 1000 and day.saturated_area_px == 0
    assert night.background_trend > 10 and abs(day.background_trend) < 1
    assert night.background > day.background + 500
    assert night.n_rejected > day.n_rejected
    assert night.anomalous and not day.anomalous


def test_rejections_by_reason_are_the_pipelines_candidates(night_and_day) -> None:
    table, ctx = night_and_day
    import json

    for name, mem in ctx["memories"].items():
        cands = mem.stages["detect"][0]["candidates"]
        rejected = [c for c in cands if not c.accepted]
        row = table.loc[name]
        assert row.n_candidates == len(cands) and row.n_rejected == len(rejected)
        reasons = json.loads(row.rejected_reasons)
        assert sum(reasons.values()) == len(rejected)
        # The record's own counts by check name when the pipeline gives them, else the names
        # the recorder derives from the candidates themselves.
        own = mem.result.to_dict().get("rejected_candidates")
        assert reasons == (own if own is not None else
                           dict(Counter(rejection_name(c) for c in rejected)))


def test_target_distance_is_the_pointing_error(night_and_day) -> None:
    # TARG_X/TARG_Y are the true t = 0 position plus the presets' (0.6, -0.4) px error.
    table, _ = night_and_day
    assert table.loc["single"].target_distance_px == pytest.approx(math.hypot(0.6, 0.4),
                                                                   abs=0.05)


def test_reason_category_drops_the_measured_values() -> None:
    assert reason_category("stack SNR 3.1 < 5") == "stack SNR"
    assert reason_category("sidelobe of track 2 (40x weaker)") == "sidelobe of track"
    assert reason_category("extended, not point-like (concentration 0.31)") == \
        "extended, not point-like"
    assert reason_category("") == "unspecified"


def test_record_features_take_misfit_keys_when_present_and_tolerate_absence() -> None:
    star = {"fit": {"x0": 110.0, "vx": 1.0, "y0": 150.0, "vy": 0.0, "t_ref": 4.0},
            "residual_rms": 0.8}
    record = {"status": "ok", "target": 0, "stars": [star]}
    plain = record_features(record, target_xy=(106.0, 153.0))
    assert plain["target_distance_px"] == pytest.approx(3.0)  # x(0) = 110 - 4 = 106, y = 150
    assert plain["target_residual_rms"] == 0.8 and "misfit" not in plain
    flagged = record_features({**record, "rejected_candidates": {"extended": 3, "snr": 1},
                               "stars": [{**star, "psf": {"sigma": 0.9, "sigma_err": 0.02},
                                          "misfit": {"chi2": 300.0, "dof": 100, "p_value": 1e-9,
                                                     "flagged": True}}]})
    assert flagged["misfit"] is True and flagged["misfit_p"] == 1e-9
    assert flagged["misfit_chi2_dof"] == pytest.approx(3.0) and flagged["psf_sigma"] == 0.9
    assert flagged["n_rejected"] == 4 and flagged["top_rejection"] == "extended"
    assert flagged["rejected_reasons"] == {"extended": 3, "snr": 1}
    assert math.isnan(flagged["target_distance_px"])  # no prediction, no navigation


def test_frame_features_of_a_flat_cube_have_no_trend() -> None:
    frames = np.full((6, *instrument.FRAME_SHAPE), 300, np.uint16)
    f = frame_features(frames, np.arange(6) / 3.0)
    assert f["background"] == 300 and f["background_trend"] == pytest.approx(0.0, abs=1e-9)
    assert f["saturated_area_px"] == 0 and f["saturated_fraction"] == 0


def test_summarize_gives_bad_files_a_row_and_keeps_the_column_types(night_and_day,
                                                                    tmp_path: Path) -> None:
    table, ctx = night_and_day
    good = Path(table.loc["single"].path)
    (tmp_path / "single.rrd").write_bytes(good.read_bytes())
    (tmp_path / "garbage.rrd").write_bytes(b"this is not a recording at all" * 10)
    (tmp_path / "empty.rrd").write_bytes(b"")
    full = make_recorder("full", tmp_path / "full")
    process(ctx["seqs"]["single"], recorder=full)
    data = full.path.read_bytes()
    (tmp_path / "torn.rrd").write_bytes(data[: len(data) // 2])  # cut before the summary
    missing = tmp_path / "gone.rrd"
    out = summarize([tmp_path, missing]).set_index("sequence")
    assert sorted(out.index) == ["empty", "garbage", "gone", "single", "torn"]
    for name in ("empty", "garbage", "gone", "torn"):
        assert out.loc[name, "status"] == "unreadable" and out.loc[name, "file"] == "unreadable"
        assert out.loc[name, "reason"]
    assert "cut before its summary" in out.loc["torn", "reason"]
    assert out.loc["single", "status"] == "ok" and out.loc["single", "file"] == "ok"
    out = out.reset_index()
    for col, dtype in SUMMARY_DTYPES.items():
        assert str(out[col].dtype) == str(pd.Series([], dtype=dtype).dtype), col
    assert out.n_rejected.isna().sum() == 4  # unreadable rows: <NA>, not a float NaN


def test_summarize_never_decodes_the_images(night_and_day, tmp_path: Path) -> None:
    # Damage the first 90 % of a full recording (its image chunks; the summary is written
    # last, before the footer): the full read loses the cubes, the summary row is intact.
    _, ctx = night_and_day
    full = make_recorder("full", tmp_path / "full")
    process(ctx["seqs"]["single"], recorder=full)
    data = bytearray(full.path.read_bytes())
    for i in range(len(data) // 50, 9 * len(data) // 10, 61):
        data[i] ^= 0xFF
    bad = tmp_path / "single.rrd"
    bad.write_bytes(bytes(data))
    with pytest.warns(RuntimeWarning):
        assert "/frames/raw" not in open_recording(bad).entities()
    row = summarize([bad]).iloc[0]
    assert row.status == "ok" and row.file == "ok" and row.recorded == "full"
    assert row.n_segmented > 0 and row.saturated_area_px == 0


def test_misfit_columns_are_the_records_own_verdict(night_and_day) -> None:
    table, ctx = night_and_day
    for name, mem in ctx["memories"].items():
        record = mem.result.to_dict()
        star = record["stars"][record["target"]]
        misfit = star.get("misfit")
        row = table.loc[name]
        if isinstance(misfit, dict):  # the fit reports its chi-square test (issue 11)
            assert row.misfit == misfit["flagged"]
            assert row.misfit_p == pytest.approx(misfit["p_value"])
        else:  # a pipeline without it: the columns are there, empty
            assert pd.isna(row.misfit) and math.isnan(row.misfit_p)


def test_frame_features_count_every_saturated_sample() -> None:
    # A saturating star track, a blob growing frame by frame and one hot pixel: the counts of
    # the features' two-step search equal the plain comparison of every sample.
    rng = np.random.default_rng(3)
    c = 8
    frames = rng.integers(280, 320, (c, *instrument.FRAME_SHAPE)).astype(np.uint16)
    full = instrument.SATURATION_COUNTS
    for i in range(c):
        frames[i, 100 + i, 40:42] = full  # a bright star drifting along x
        frames[i, 200 : 200 + 3 * i, 300:320] = full  # a glow growing with the sequence
    frames[5, 7, 7] = full
    f = frame_features(frames, np.arange(c) / 3.0)
    truth = np.count_nonzero(frames >= full, axis=(1, 2))
    assert f["saturated_area_max_px"] == truth.max() == 2 + 3 * (c - 1) * 20
    assert f["saturated_area_px"] == pytest.approx(truth.mean(), abs=1e-12)
    assert f["saturated_fraction"] == pytest.approx(truth.sum() / frames.size, abs=1e-15)
    assert f["saturated_growth_px_s"] == pytest.approx(180.0, rel=1e-3)  # 60 px a frame, 3 Hz
