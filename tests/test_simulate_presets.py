"""Presets, midnight stray light, the ``giirs simulate`` CLI and the sample data set."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from giirs import instrument
from giirs.cli import main
from giirs.commands import simulate as simulate_cmd
from giirs.sequence import read_sequence
from giirs.simulate import PresetOptions, make_preset, straylight_strength, write_sample_data
from giirs.simulate.presets import PRESETS, SAMPLE_DATA, point_los_at
from giirs.simulate.scene import SkyStar
from giirs.simulate.straylight import (
    StrayLightConfig,
    local_solar_time,
    straylight_cube,
    utc_for_local_time,
)
from giirs.truth import read_truth, truth_path_for

SAMPLE_DIR = Path(__file__).resolve().parents[1] / "sample_data"


# ---------------------------------------------------------------- stray light


def test_straylight_strength_mapping():
    assert straylight_strength(0.0) == 1.0 and straylight_strength(24.0) == 1.0
    for h in (2.0, 3.0, 6.0, 12.0, 18.0, 21.99, 22.0):
        assert straylight_strength(h) == pytest.approx(0.0, abs=1e-12)
    assert straylight_strength(23.0) == pytest.approx(0.5)
    assert straylight_strength(1.0) == pytest.approx(0.5)
    assert straylight_strength(22.5) == pytest.approx(straylight_strength(1.5))
    assert 0.1 < straylight_strength(22.5) < 0.2
    hours = np.arange(0, 24, 0.5)
    s = straylight_strength(hours)
    assert s.shape == hours.shape and np.count_nonzero(s) == 7  # 22:30 ... 01:30


def test_local_solar_time_of_fy4a():
    assert local_solar_time("2017-04-12T17:01:12.000") == pytest.approx(0.0, abs=1e-9)
    assert local_solar_time("2017-04-12T05:01:12") == pytest.approx(12.0)
    utc = utc_for_local_time("2017-04-12", 23.5)
    assert local_solar_time(utc) == pytest.approx(23.5, abs=1e-6)


def test_straylight_cube_varies_in_time():
    times = np.arange(24) / 3.0
    cube = straylight_cube(StrayLightConfig(strength=1.0), times)
    assert cube.shape == (24, 256, 330) and cube.dtype == np.float32
    centre = cube[:, 128, 165]
    assert (np.diff(centre) > 0).all() and centre[-1] > 1.2 * centre[0]
    assert cube[0, :, 0].max() > 4095 and cube[0, :, -1].max() < 500  # glow from low y
    assert not straylight_cube(StrayLightConfig(strength=0.0), times).any()


def test_midnight_preset_saturates_and_varies():
    (seq, truth), = make_preset("midnight")
    frames = seq.frames.astype(float)
    assert seq.frames.max() == instrument.SATURATION_COUNTS
    assert truth.params["saturated_pixels"] > 1000
    assert truth.params["straylight_strength"] == 1.0
    band = frames[:, 100:150, 140:190].mean(axis=(1, 2))
    assert band[-1] - band[0] > 100  # not removable by a fixed mask (Eq. 4)
    # Shot noise: frame differences are far noisier than sigma_n = 4 would give.
    assert np.std(frames[1, 100:150, 140:190] - frames[0, 100:150, 140:190]) > 4 * 4 * 1.41


# ---------------------------------------------------------------- presets


@pytest.mark.parametrize("name", [p for p in PRESETS if p != "day"])
def test_presets_metadata(name):
    (seq, truth), = make_preset(name)
    assert seq.shape == (24, 256, 330) and seq.frames.dtype == np.uint16
    assert abs(seq.los_dec) < 11.5 and 0 <= seq.los_ra < 360
    assert seq.sat_lon == instrument.FY4A_LONGITUDE_DEG and seq.target_hip is None
    assert seq.target_xy is not None and seq.seq_id == name.replace("-", "_")
    assert truth.sequence == seq.seq_id and len(truth.times) == 24
    for star in truth.stars:
        assert star.ra is not None and star.dec is not None
        assert len(star.x) == 24


def test_preset_specifics():
    (two, t2), = make_preset("two-star")
    a, b = t2.stars
    assert abs(a.y[0] - b.y[0]) < 3.0 and abs(a.x[0] - b.x[0]) < 4.0
    (corner, tc), = make_preset("corner")
    s = tc.stars[0]
    assert s.flux[0] < 0.5 * s.energy and s.flux[-1] < s.flux[0]  # runs into the shade
    (empty, te), = make_preset("empty")
    assert te.stars == () and len(te.params["cosmic_rays"]) == 2
    (single, ts), = make_preset("single", PresetOptions(magnitude=4.0, sigma_n=0.0))
    assert ts.stars[0].magnitude == 4.0 and ts.params["sigma_n"] == 0.0
    tx, ty = single.target_xy
    assert 0.3 < np.hypot(tx - ts.stars[0].x[0], ty - ts.stars[0].y[0]) < 1.5  # pointing error


def test_preset_count_seeds_and_options():
    runs = make_preset("single", PresetOptions(count=2, seed=5, exposure=0.0, quantize=False))
    (s0, _), (s1, _) = runs
    assert [s.seq_id for s, _ in runs] == ["single_000", "single_001"]
    assert s0.frames.dtype == np.float32 and not np.array_equal(s0.frames, s1.frames)
    again = make_preset("single", PresetOptions(count=2, seed=5, exposure=0.0, quantize=False))
    assert np.array_equal(again[1][0].frames, s1.frames)
    with pytest.raises(ValueError, match="unknown preset"):
        make_preset("nope")


def test_catalogue_star_hook():
    star = SkyStar(84.063, -5.648, 5.2, catalog_id="HIP 26727")
    (seq, truth), = make_preset("single", PresetOptions(target_star=star))
    assert seq.target_hip == 26727
    assert truth.stars[0].catalog_id == "HIP 26727"
    assert truth.stars[0].x[0] == pytest.approx(118.3, abs=1e-6)
    assert truth.stars[0].y[0] == pytest.approx(160.6, abs=1e-6)
    ra, dec = point_los_at(10.0, 5.0, 128.0, 165.0)
    assert ra == pytest.approx(10.0, abs=1e-9) and dec == pytest.approx(5.0, abs=1e-9)


def test_day_preset():
    runs = make_preset("day", PresetOptions(step_minutes=180.0))
    assert [s.seq_id for s, _ in runs] == [f"day_{h:02d}00" for h in range(0, 24, 3)]
    strengths = [t.params["straylight_strength"] for _, t in runs]
    assert strengths[0] == 1.0 and all(s == 0.0 for s in strengths[1:])
    for seq, truth in runs:
        assert len(truth.stars) == 1
        assert local_solar_time(seq.date_obs) == pytest.approx(truth.params["local_time_h"])


# ---------------------------------------------------------------- CLI


def _run(argv: list[str]) -> int:
    return main(["simulate", *argv])


def test_cli_help_documents_every_option(capsys):
    with pytest.raises(SystemExit) as exc:
        _run(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for opt in ("--day", "--sample-data", "--magnitude", "--sigma-n", "--seed", "--out",
                "--format", "--count", "--exposure", "--strength", "--hot-pixels",
                "--cosmic-rays", "--no-quantize", "--date", "--step-minutes"):
        assert opt in text
    for preset in simulate_cmd.PRESET_NAMES:
        assert preset in text
    assert set(simulate_cmd.PRESET_NAMES) == set(PRESETS) - {"day"}


def test_cli_writes_sequences_and_truth(tmp_path, capsys):
    assert _run(["two-star", "--out", str(tmp_path), "--sigma-n", "3", "--seed", "4",
                 "--hot-pixels", "2", "--cosmic-rays", "1", "--format", "npz"]) == 0
    out = capsys.readouterr().out
    seq = read_sequence(tmp_path / "two_star.npz")
    truth = read_truth(truth_path_for(tmp_path / "two_star.npz"))
    assert "two_star.npz" in out and len(truth.stars) == 2
    assert truth.params["sigma_n"] == 3.0 and truth.params["hot_pixels"] == 2
    assert seq.frames.dtype == np.uint16
    assert _run(["faint", "--out", str(tmp_path), "--count", "2", "--exposure", "0"]) == 0
    assert read_sequence(tmp_path / "faint_001.fits").seq_id == "faint_001"


@pytest.mark.parametrize("argv", [
    [], ["single", "--day"], ["--day", "--count", "3"], ["single", "--sigma-n", "-1"],
    ["single", "--count", "0"], ["--day", "--step-minutes", "0"], ["nope"],
    ["single", "--magnitude", "nan"], ["single", "--format", "tif"],
    ["single", "--step-minutes", "60"], ["single", "--date", "2017-13-01"],
    ["single", "--sample-data", "x"], ["single", "--hot-pixels", "1.5"],
])
def test_cli_bad_options_are_argparse_errors(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        _run(argv)
    assert exc.value.code == 2
    assert "error:" in capsys.readouterr().err


# ---------------------------------------------------------------- sample data


def _header_values(hdul) -> list[dict]:
    skip = {"CHECKSUM"}  # its comment and value carry the write time
    return [{k: v for k, v in h.header.items() if k not in skip} for h in hdul]


def test_sample_data_regenerates_identically(tmp_path):
    from astropy.io import fits

    write_sample_data(tmp_path)
    names = sorted(p.name for p in SAMPLE_DIR.iterdir() if p.suffix in (".fits", ".json"))
    assert names == sorted(p.name for p in tmp_path.iterdir())
    assert len(names) == 2 * len(SAMPLE_DATA)
    total = sum((SAMPLE_DIR / n).stat().st_size for n in names)
    assert total < 20e6
    for stem, _, _ in SAMPLE_DATA:
        new, old = tmp_path / f"{stem}.fits", SAMPLE_DIR / f"{stem}.fits"
        assert np.array_equal(read_sequence(new).frames, read_sequence(old).frames)
        with fits.open(new) as a, fits.open(old) as b:
            assert _header_values(a) == _header_values(b)
        _assert_same_truth(json.loads((tmp_path / f"{stem}.truth.json").read_text()),
                           json.loads((SAMPLE_DIR / f"{stem}.truth.json").read_text()))


# The truth positions go through astropy's apparent places, which read the IERS tables of the
# installed astropy-iers-data: a newer release of it moves them in the last bits (seen: 2e-13 px).
TRUTH_REPRODUCIBLE_PX = 1e-9


def _assert_same_truth(new, old, where="truth"):
    """Equal structure, equal strings and integers, floats within TRUTH_REPRODUCIBLE_PX."""
    assert type(new) is type(old), where
    if isinstance(old, dict):
        assert new.keys() == old.keys(), where
        for key in old:
            _assert_same_truth(new[key], old[key], f"{where}.{key}")
    elif isinstance(old, list):
        assert len(new) == len(old), where
        for i, (a, b) in enumerate(zip(new, old, strict=True)):
            _assert_same_truth(a, b, f"{where}[{i}]")
    elif isinstance(old, float):
        assert abs(new - old) <= TRUTH_REPRODUCIBLE_PX, where
    else:
        assert new == old, where
