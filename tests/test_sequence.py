"""Sequence files (giirs.sequence): FITS / NPZ round trips and clear errors (DESIGN.md 2)."""

from __future__ import annotations

import numpy as np
import pytest

from giirs.sequence import Sequence, SequenceError, read_sequence, write_sequence

SHAPE = (24, 256, 330)


def _sequence(dtype=np.uint16, times=None, **changes) -> Sequence:
    rng = np.random.default_rng(0)
    # Low-entropy counts keep the compressed writes fast; the top value checks 12 bits.
    frames = (200 + rng.integers(0, 8, size=SHAPE)).astype(dtype)
    frames[0, 0, 0] = 4095
    fields = dict(frames=frames, times=np.arange(24) / 3.0 if times is None else times,
                  los_ra=84.063, los_dec=-5.648, date_obs="2017-04-12T04:00:00.000",
                  seq_id="abc", target_hip=26727, target_xy=(120.5, 160.25), sat_lon=104.7)
    fields.update(changes)
    return Sequence(**fields)


@pytest.mark.parametrize("suffix", [".fits", ".npz"])
@pytest.mark.parametrize("dtype", [np.uint16, np.float32, np.int32])
def test_round_trip_bit_exact(tmp_path, suffix, dtype):
    seq = _sequence(dtype)
    path = write_sequence(seq, tmp_path / f"s{suffix}")
    back = read_sequence(path)
    assert back.frames.dtype == np.dtype(dtype) and np.array_equal(back.frames, seq.frames)
    np.testing.assert_array_equal(back.times, seq.times)
    assert back.header() == seq.header()
    assert back.source == str(path) and back.seq_id == "abc"
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary left


def test_fits_header_and_compression(tmp_path):
    from astropy.io import fits

    path = write_sequence(_sequence(), tmp_path / "s.fits")
    with fits.open(path) as hdul:
        assert isinstance(hdul[1], fits.CompImageHDU)
        assert hdul[1].compression_type == "RICE_1"
        # one tile per frame (astropy's per-row default reads ~4x slower)
        assert tuple(int(n) for n in hdul[1].tile_shape) == (1, *hdul[1].data.shape[1:])
        hdr = hdul[0].header
        for key in ("NFRAMES", "FRAMERAT", "LOS_RA", "LOS_DEC", "DATE-OBS", "TARGHIP", "TARG_X",
                    "TARG_Y", "SEQID", "SAT_LON"):
            assert key in hdr
        assert "TIMES" not in hdul  # uniform times need no table


@pytest.mark.parametrize("suffix", [".fits", ".npz"])
def test_non_uniform_times(tmp_path, suffix):
    times = np.arange(24) / 3.0
    times[12:] += 0.05
    path = write_sequence(_sequence(times=times), tmp_path / f"t{suffix}")
    back = read_sequence(path)
    np.testing.assert_array_equal(back.times, times)
    if suffix == ".fits":
        from astropy.io import fits

        with fits.open(path) as hdul:
            assert "TIMES" in hdul and "T" in hdul["TIMES"].columns.names


def test_stem_is_the_default_seqid(tmp_path):
    seq = _sequence()
    path = tmp_path / "plain.fits"
    write_sequence(seq, path)
    from astropy.io import fits

    with fits.open(path, mode="update") as hdul:
        del hdul[0].header["SEQID"]
    assert read_sequence(path).seq_id == "plain"


@pytest.mark.parametrize("frames, match", [
    (np.zeros((24, 330, 256), np.uint16), "256 x 330"),
    (np.zeros((256, 330), np.uint16), "shape"),
    (np.zeros(SHAPE, bool), "dtype bool"),
    (np.zeros(SHAPE, complex), "dtype complex"),
    (np.zeros((11, 256, 330), np.uint16), "too few"),
])
def test_bad_arrays(frames, match):
    with pytest.raises(SequenceError, match=match):
        _sequence(frames=frames)


@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_nan_inf(value):
    frames = np.zeros(SHAPE, np.float32)
    frames[3, 4, 5] = value
    with pytest.raises(SequenceError, match="NaN or infinite"):
        _sequence(frames=frames)


def test_non_increasing_times():
    times = np.arange(24) / 3.0
    times[5] = times[4]
    with pytest.raises(SequenceError, match="increase strictly"):
        _sequence(times=times)


def _npz(path, **members):
    with open(path, "wb") as fh:
        np.savez(fh, **members)
    return path


def test_file_errors_name_the_file(tmp_path):
    good = dict(frames=np.zeros(SHAPE, np.uint16), LOS_RA=np.asarray(1.0),
                LOS_DEC=np.asarray(2.0), DATE_OBS=np.asarray("2017-04-12T04:00:00"))
    cases = {
        "shape.npz": ({**good, "frames": np.zeros((24, 10, 10), np.uint16)}, "256 x 330"),
        "bool.npz": ({**good, "frames": np.zeros(SHAPE, bool)}, "dtype bool"),
        "complex.npz": ({**good, "frames": np.zeros(SHAPE, np.complex64)}, "dtype complex"),
        "nan.npz": ({**good, "frames": np.full(SHAPE, np.nan, np.float32)}, "NaN"),
        "few.npz": ({**good, "frames": np.zeros((5, 256, 330), np.uint16)}, "too few"),
        "times.npz": ({**good, "times": np.zeros(24)}, "increase strictly"),
        "nokey.npz": ({k: v for k, v in good.items() if k != "DATE_OBS"}, "DATE-OBS"),
        "noframes.npz": ({k: v for k, v in good.items() if k != "frames"}, "no 'frames'"),
        "pickle.npz": ({**good, "frames": np.array([object()], dtype=object)}, "pickle|Object"),
    }
    for name, (members, match) in cases.items():
        path = _npz(tmp_path / name, **members)
        with pytest.raises(SequenceError, match=match) as exc:
            read_sequence(path)
        assert str(path) in str(exc.value)


def test_missing_fits_keywords(tmp_path):
    from astropy.io import fits

    path = tmp_path / "nokeys.fits"
    hdu = fits.PrimaryHDU(np.zeros(SHAPE, np.int16))
    hdu.header["DATE-OBS"] = "2017-04-12T04:00:00"
    hdu.writeto(path)
    with pytest.raises(SequenceError, match="LOS_RA, LOS_DEC") as exc:
        read_sequence(path)
    assert str(path) in str(exc.value)


@pytest.mark.filterwarnings("ignore:File may have been truncated")
@pytest.mark.parametrize("suffix", [".fits", ".npz"])
def test_truncated_files(tmp_path, suffix):
    path = write_sequence(_sequence(), tmp_path / f"cut{suffix}")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(SequenceError, match="truncated|unreadable") as exc:
        read_sequence(path)
    assert str(path) in str(exc.value)


def test_unreadable_and_missing(tmp_path):
    junk = tmp_path / "junk.fits"
    junk.write_bytes(b"not a fits file at all" * 10)
    with pytest.raises(SequenceError, match="junk.fits"):
        read_sequence(junk)
    with pytest.raises(SequenceError, match="no such file"):
        read_sequence(tmp_path / "missing.fits")
    other = tmp_path / "x.txt"
    other.write_text("x")
    with pytest.raises(SequenceError, match="unknown sequence format"):
        read_sequence(other)


def test_bad_write_leaves_nothing(tmp_path):
    with pytest.raises(SequenceError):
        write_sequence(_sequence(), tmp_path / "s.tif")
    assert list(tmp_path.iterdir()) == []
    path = write_sequence(_sequence(), tmp_path / "s.fits")
    with pytest.raises(FileExistsError):
        write_sequence(_sequence(), path, overwrite=False)
