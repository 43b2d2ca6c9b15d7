"""Bad input, made for real as files (FITS and NPZ), meets one-line errors naming the file and
the keyword (giirs.contract); a batch over them goes on and lists each one."""

from __future__ import annotations

import gzip
import shutil
import tracemalloc
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from astropy.io import fits

from giirs.batch import find_sequences
from giirs.cli import main
from giirs.contract import DATE_OBS_RANGE_UTC, MAX_FLOAT_COUNTS, MAX_FRAMES
from giirs.pipeline import SATURATED_SKY_FRACTION, PipelineConfig, process
from giirs.sequence import (
    SEQUENCE_SUFFIXES,
    Sequence,
    SequenceError,
    read_sequence,
    sequence_stem,
    write_sequence,
)
from giirs.truth import truth_path_for

SAMPLE = Path(__file__).resolve().parents[1] / "sample_data"
SHAPE = (24, 256, 330)
HEADER = {"NFRAMES": 24, "FRAMERAT": 3.0, "LOS_RA": 84.063, "LOS_DEC": -5.648,
          "DATE-OBS": "2017-04-12T04:00:00.000", "TARGHIP": 26727, "TARG_X": 120.5,
          "TARG_Y": 160.25, "SEQID": "probe", "SAT_LON": 104.7}

# (case name, header changes: keyword -> value or None to delete it, keyword named, message)
HEADER_CASES = [
    ("framerat_text", {"FRAMERAT": "fast"}, "FRAMERAT", "must be a number"),
    ("targx_text", {"TARG_X": "left"}, "TARG_X", "must be a number"),
    ("nframes_text", {"NFRAMES": "many"}, "NFRAMES", "must be a positive integer"),
    ("framerat_bool", {"FRAMERAT": True}, "FRAMERAT", "must be a number, got True"),
    ("losdec_bool", {"LOS_DEC": False}, "LOS_DEC", "must be a number, got False"),
    ("framerat_zero", {"FRAMERAT": 0.0}, "FRAMERAT", "must be positive"),
    ("framerat_negative", {"FRAMERAT": -3.0}, "FRAMERAT", "must be positive"),
    ("losra_high", {"LOS_RA": 400.0}, "LOS_RA", "outside [0, 360)"),
    ("losra_360", {"LOS_RA": 360.0}, "LOS_RA", "outside [0, 360)"),
    ("losra_negative", {"LOS_RA": -0.5}, "LOS_RA", "outside [0, 360)"),
    ("losdec_high", {"LOS_DEC": 90.5}, "LOS_DEC", "outside [-90, 90]"),
    ("satlon_high", {"SAT_LON": 360.0}, "SAT_LON", "outside [-180, 360)"),
    ("satlon_low", {"SAT_LON": -181.0}, "SAT_LON", "outside [-180, 360)"),
    ("targhip_negative", {"TARGHIP": -26727}, "TARGHIP", "must be a positive integer"),
    ("targhip_fraction", {"TARGHIP": 26727.5}, "TARGHIP", "must be a positive integer"),
    ("targhip_text", {"TARGHIP": "Betelgeuse"}, "TARGHIP", "must be a positive integer"),
    ("nframes_wrong", {"NFRAMES": 23}, "NFRAMES", "but the cube holds 24 frames"),
    ("date_early", {"DATE-OBS": "1950-06-01T00:00:00"}, "DATE-OBS", "outside 1960-01-01"),
    ("date_late", {"DATE-OBS": "2150-06-01T00:00:00"}, "DATE-OBS", "outside 1960-01-01"),
    ("date_text", {"DATE-OBS": "yesterday"}, "DATE-OBS", "not an ISO UTC time"),
    ("targx_alone", {"TARG_Y": None}, "TARG_X", "without TARG_Y"),
    ("targy_alone", {"TARG_X": None}, "TARG_Y", "without TARG_X"),
    ("seqid_bool", {"SEQID": True}, "SEQID", "must be text"),
    ("no_losra", {"LOS_RA": None}, "LOS_RA", "missing required keyword"),
]
# Values only an NPZ file can carry: (case, members changed, keyword named, message)
NPZ_CASES = [
    ("targx_array", {"TARG_X": np.array([1.0, 2.0, 3.0])}, "TARG_X", "single value"),
    ("losra_row", {"LOS_RA": np.array([84.0])}, "LOS_RA", "single value"),
    ("losra_string", {"LOS_RA": np.asarray("84.0")}, "LOS_RA", "must be a number, got '84.0'"),
    ("targhip_object", {"TARGHIP": np.array([26727], dtype=object)}, "TARGHIP", "allow_pickle"),
    ("framerat_complex", {"FRAMERAT": np.asarray(3 + 1j)}, "FRAMERAT", "dtype complex"),
    ("framerat_inf", {"FRAMERAT": np.asarray(np.inf)}, "FRAMERAT", "must be finite"),
    ("framerat_nan", {"FRAMERAT": np.asarray(np.nan)}, "FRAMERAT", "must be finite"),
    ("frames_0d", {"frames": np.asarray(7, np.uint16)}, "frames", "got 0-D shape ()"),
    ("frames_object", {"frames": np.full(SHAPE, None, dtype=object)}, "frames", "allow_pickle"),
    ("times_text", {"times": np.array(["t"] * 24)}, "times", "must be numbers"),
]


def _frames() -> np.ndarray:
    return np.full(SHAPE, 200, np.uint16)  # a valid cube that compresses in milliseconds


def _npz_members(changes: dict) -> dict:
    members = {"frames": _frames(), **{k.replace("-", "_"): np.asarray(v)
                                       for k, v in HEADER.items()}}
    for key, value in changes.items():
        name = key.replace("-", "_")
        if value is None:
            members.pop(name)
        else:
            members[name] = value if isinstance(value, np.ndarray) else np.asarray(value)
    return members


def write_bad_npz(path: Path, changes: dict) -> Path:
    with open(path, "wb") as fh:
        np.savez_compressed(fh, **_npz_members(changes))  # object arrays go in as pickles
    return path


def write_bad_fits(path: Path, changes: dict, template: Path) -> Path:
    shutil.copy(template, path)
    with fits.open(path, mode="update") as hdul:
        for key, value in changes.items():
            if value is None:
                del hdul[0].header[key]
            else:
                hdul[0].header[key] = value
    return path


@pytest.fixture(scope="module")
def fits_template(tmp_path_factory) -> Path:
    seq = Sequence(frames=_frames(), times=np.arange(24) / 3.0, los_ra=HEADER["LOS_RA"],
                   los_dec=HEADER["LOS_DEC"], date_obs=HEADER["DATE-OBS"], seq_id="probe",
                   target_hip=HEADER["TARGHIP"], target_xy=(HEADER["TARG_X"], HEADER["TARG_Y"]),
                   sat_lon=HEADER["SAT_LON"])
    return write_sequence(seq, tmp_path_factory.mktemp("template") / "good.fits")


def _assert_names(path: Path, keyword: str, message: str) -> str:
    with pytest.raises(SequenceError) as exc:
        read_sequence(path)
    text = str(exc.value)
    assert text.startswith(f"{path}: "), text
    assert keyword in text and message in text, text
    assert "\n" not in text
    return text


@pytest.mark.parametrize(("case", "changes", "keyword", "message"), HEADER_CASES,
                         ids=[c[0] for c in HEADER_CASES])
def test_bad_fits_header_values_are_named(tmp_path, fits_template, case, changes, keyword,
                                          message):
    _assert_names(write_bad_fits(tmp_path / f"{case}.fits", changes, fits_template), keyword,
                  message)


@pytest.mark.parametrize(("case", "changes", "keyword", "message"), HEADER_CASES + NPZ_CASES,
                         ids=[c[0] for c in HEADER_CASES + NPZ_CASES])
def test_bad_npz_members_are_named(tmp_path, case, changes, keyword, message):
    _assert_names(write_bad_npz(tmp_path / f"{case}.npz", changes), keyword, message)


def write_unparsable_card(path: Path, template: Path) -> Path:
    data = bytearray(template.read_bytes())
    at = data.find(b"FRAMERAT=")
    data[at : at + 80] = b"FRAMERAT= 3.0.0x".ljust(80)  # no FITS value astropy can parse
    path.write_bytes(bytes(data))
    return path


def test_an_unparsable_fits_card_is_named(tmp_path, fits_template):
    path = write_unparsable_card(tmp_path / "card.fits", fits_template)
    # astropy refuses to parse the card's value when it is read
    _assert_names(path, "FRAMERAT", "a header card cannot be parsed")


def test_the_good_file_and_its_edge_values_are_read(tmp_path, fits_template):
    seq = read_sequence(fits_template)
    assert seq.header() == HEADER
    edges = {"LOS_RA": 0.0, "LOS_DEC": -90.0, "SAT_LON": -180.0, "TARGHIP": 1,
             "DATE-OBS": DATE_OBS_RANGE_UTC[0]}
    back = read_sequence(write_bad_fits(tmp_path / "edges.fits", edges, fits_template))
    assert (back.los_ra, back.los_dec, back.sat_lon, back.target_hip, back.date_obs) == (
        0.0, -90.0, -180.0, 1, DATE_OBS_RANGE_UTC[0])
    # an empty TARGHIP asks for no identification, as an absent one does
    assert read_sequence(write_bad_npz(tmp_path / "nohip.npz", {"TARGHIP": ""})).target_hip is None


def test_sequences_built_in_python_meet_the_same_rules():
    good = read_sequence(SAMPLE / "bright_single.fits")
    for changes, keyword in [({"los_ra": 360.0}, "LOS_RA"), ({"frame_rate": True}, "FRAMERAT"),
                             ({"target_hip": 0}, "TARGHIP"), ({"sat_lon": 400.0}, "SAT_LON"),
                             ({"target_xy": (1.0, np.nan)}, "TARG_Y"),
                             ({"date_obs": "2200-01-01T00:00:00"}, "DATE-OBS")]:
        with pytest.raises(SequenceError, match=keyword):
            good.replace(**changes)


# ------------------------------------------------------------- data that cannot be a sky


def _cube_file(path: Path, frames: np.ndarray) -> Path:
    with open(path, "wb") as fh:
        np.savez(fh, **_npz_members({"frames": frames, "SEQID": path.stem}))
    return path


@pytest.mark.parametrize(("dtype", "value"), [(np.uint16, 4096), (np.int32, 70000),
                                              (np.int16, -1)])
def test_integers_beyond_the_12_bit_adc_are_refused(tmp_path, dtype, value):
    frames = _frames().astype(dtype)
    frames[5, 10, 20] = value
    path = _cube_file(tmp_path / "adc.npz", frames)
    text = _assert_names(path, "12-bit ADC range 0..4095", f"{value}")
    assert "1 integer counts outside" in text


def test_float_counts_that_overflow_float32_are_refused(tmp_path):
    frames = _frames().astype(np.float64)
    frames[3, 4, 5] = 1e36
    _assert_names(_cube_file(tmp_path / "big.npz", frames), "overflow the pipeline's float32",
                  "1e+36")


def test_float_counts_up_to_the_limit_process_as_the_unscaled_sky():
    # Without the 12-bit saturation level (scaled counts pass it), the estimators are
    # scale-invariant: a sky scaled to just under the limit gives the same track, without one
    # float32 overflow on the way.
    seq = read_sequence(SAMPLE / "bright_single.fits")
    floats = seq.frames.astype(np.float64)
    config = PipelineConfig(saturation=None)
    reference = process(seq.replace(frames=floats), config)
    scale = 0.99 * MAX_FLOAT_COUNTS / floats.max()
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        scaled = process(seq.replace(frames=floats * scale), config)
    assert reference.status == scaled.status == "ok"
    a, b = reference.target_star.fit, scaled.target_star.fit
    assert abs(a.x0 - b.x0) < 1e-9 and abs(a.y0 - b.y0) < 1e-9


def test_a_saturated_sky_is_rejected_with_the_reason():
    seq = read_sequence(SAMPLE / "bright_single.fits")
    blind = process(seq.replace(frames=np.full(SHAPE, 4095, np.uint16)))
    assert blind.status == "rejected" and blind.stars == ()
    assert blind.reason.startswith("every pixel sample saturated (>= 4095 counts)")
    half = seq.frames.copy()
    half[:, : int(256 * (SATURATED_SKY_FRACTION + 0.1))] = 4095
    mostly = process(seq.replace(frames=half))
    fraction = np.mean(half >= 4095)
    assert mostly.status == "rejected" and mostly.extra["saturated_fraction"] == fraction
    assert mostly.reason.startswith(f"{100 * fraction:.1f} % of the pixel samples saturated")
    # midnight stray light saturates ~2 % and is measured, not rejected
    midnight = process(read_sequence(SAMPLE / "midnight.fits"))
    assert 0 < midnight.extra["saturated_fraction"] < SATURATED_SKY_FRACTION
    assert midnight.status != "rejected"


def test_a_compressed_cube_declaring_a_huge_size_is_refused_unread(tmp_path):
    path = tmp_path / "bomb.fits"
    shutil.copy(SAMPLE / "bright_single.fits", path)
    with fits.open(path, mode="update", disable_image_compression=True) as hdul:
        hdul[1].header["ZNAXIS3"] = 1_000_000  # 1e6 frames: 157 GiB declared, 0.6 MB on disk
    tracemalloc.start()
    try:
        text = _assert_names(path, "1000000 frames", f"at most {MAX_FRAMES}")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert "refused before reading" in text
    assert peak < 20e6  # not even one decompressed cube (4 MB) per declared thousand frames


def test_an_npz_declaring_a_huge_cube_is_refused_unread(tmp_path):
    path = tmp_path / "bomb.npz"
    members = _npz_members({})
    del members["frames"]
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        with zf.open("frames.npy", "w") as fh:
            np.lib.format.write_array_header_1_0(fh, {"descr": "<u2", "fortran_order": False,
                                                      "shape": (1_000_000, 256, 330)})
            fh.write(b"\0" * 1024)  # the data would be 157 GiB
        for name, value in members.items():
            with zf.open(f"{name}.npy", "w") as fh:
                np.lib.format.write_array(fh, value)
    tracemalloc.start()
    try:
        _assert_names(path, "1000000 frames", f"at most {MAX_FRAMES}")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 20e6


def test_a_wrong_frame_size_is_refused_before_decompressing(tmp_path):
    path = tmp_path / "wide.fits"
    shutil.copy(SAMPLE / "bright_single.fits", path)
    with fits.open(path, mode="update", disable_image_compression=True) as hdul:
        hdul[1].header["ZNAXIS1"] = 100_000
    _assert_names(path, "256 x 330", "256 x 100000")


# ------------------------------------------------------------------------ file suffixes


def test_every_sequence_suffix_is_found_and_read(tmp_path):
    template = read_sequence(SAMPLE / "bright_single.fits")
    folder = tmp_path / "all"
    folder.mkdir()
    for suffix in SEQUENCE_SUFFIXES:
        name = f"s{suffix.replace('.', '_')}{suffix}"
        write_sequence(template.replace(seq_id=name), folder / name)
    gz = folder / "s_fits_gz.fits.gz"
    assert gz.read_bytes()[:2] == b"\x1f\x8b"  # written gzipped, as its name says
    plain = write_sequence(template, tmp_path / "plain.fits", compress=False)
    (folder / "other.fits.gz").write_bytes(gzip.compress(plain.read_bytes()))  # gzip's own
    (folder / "S_UPPER.FITS").write_bytes((folder / "s_fits.fits").read_bytes())
    (folder / "notes.txt").write_text("not a sequence")
    found = find_sequences([folder])
    assert sorted(p.name for p in found) == sorted(
        [f"s{s.replace('.', '_')}{s}" for s in SEQUENCE_SUFFIXES]
        + ["S_UPPER.FITS", "other.fits.gz"])
    for path in found:
        seq = read_sequence(path)
        assert np.array_equal(seq.frames, template.frames), path
        stem = sequence_stem(path)
        assert not stem.lower().endswith(SEQUENCE_SUFFIXES) and path.name.startswith(stem)
        assert truth_path_for(path) == path.with_name(stem + ".truth.json")
    with pytest.raises(SequenceError, match="unknown sequence format"):
        read_sequence(folder / "notes.txt")


# ----------------------------------------------------------------------------- a batch


@pytest.fixture(scope="module")
def bad_folder(tmp_path_factory, fits_template) -> tuple[Path, dict[str, str]]:
    """Every bad file above in one folder with two good sequences; name -> expected status."""
    folder = tmp_path_factory.mktemp("batch") / "in"
    folder.mkdir()
    expected = {}
    for case, changes, _, _ in HEADER_CASES:
        write_bad_fits(folder / f"{case}.fits", changes, fits_template)
        expected[f"{case}.fits"] = "invalid"
    for case, changes, _, _ in HEADER_CASES + NPZ_CASES:
        write_bad_npz(folder / f"{case}.npz", changes)
        expected[f"{case}.npz"] = "invalid"
    frames = _frames()
    frames[0, 0, 0] = 4096
    _cube_file(folder / "adc.npz", frames)
    expected["adc.npz"] = "invalid"
    _cube_file(folder / "blind.npz", np.full(SHAPE, 4095, np.uint16))
    expected["blind.npz"] = "rejected"
    write_unparsable_card(folder / "card.fits", fits_template)
    expected["card.fits"] = "invalid"
    (folder / "truncated.fits").write_bytes((SAMPLE / "two_stars.fits").read_bytes()[:30000])
    expected["truncated.fits"] = "invalid"
    for name in ("bright_single", "two_stars"):
        shutil.copy(SAMPLE / f"{name}.fits", folder)
        expected[f"{name}.fits"] = "ok"
    return folder, expected


def test_a_batch_goes_past_every_bad_file(tmp_path, bad_folder, capsys):
    folder, expected = bad_folder
    out = tmp_path / "out"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # astropy warns of the truncation before failing
        code = main(["process", str(folder), "--out", str(out), "--record", "off",
                     "--workers", "1", "--no-progress"])
    assert code == 1  # documented: 1 when any file was invalid
    table = pd.read_csv(out / "results.csv", keep_default_na=False)
    table = table.drop_duplicates("file")  # one row per star: two_stars has two
    assert len(table) == len(expected)
    status = {Path(f).name: s for f, s in zip(table["file"], table["status"], strict=True)}
    assert status == expected
    for _, row in table.iterrows():
        name = Path(row["file"]).name
        if expected[name] == "invalid":
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                with pytest.raises(SequenceError) as exc:
                    read_sequence(row["file"])
            assert row["reason"] == str(exc.value) and row["reason"].startswith(row["file"])
    written = sorted(p.name for p in out.glob("*.result.json"))
    assert written == sorted(["bright_single.result.json", "two_stars.result.json",
                              "blind.result.json"])
    err = capsys.readouterr().err
    assert err.count("giirs process: invalid: ") == list(expected.values()).count("invalid")
