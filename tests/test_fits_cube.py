"""giirs.fits_cube gives exactly what astropy's own reader gives, for every tiling and type it
decodes, and leaves every other file to astropy."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from astropy.io import fits

from giirs import fits_cube
from giirs.sequence import SequenceError, read_sequence, write_sequence

SHAPE = (24, 256, 330)


@pytest.fixture(scope="module")
def counts() -> np.ndarray:
    rng = np.random.default_rng(7)
    cube = rng.poisson(200, SHAPE).astype(np.uint16)
    cube[3, 10, 20] = 4095  # the ADC's top
    cube[5] = 0  # a constant frame (RICE's zero blocks)
    return cube


def _write(path, data, tile=None, kind="RICE_1"):
    if kind == "plain":
        fits.PrimaryHDU(data).writeto(path)
    else:
        hdu = fits.CompImageHDU(data, compression_type=kind, tile_shape=tile)
        fits.HDUList([fits.PrimaryHDU(), hdu]).writeto(path)
    return path


def _ours(path):
    with fits.open(path, memmap=False, disable_image_compression=True) as hdul:
        index = len(hdul) - 1
        header = hdul[index].header
        shape = (fits_cube.compressed_shape(header) if fits_cube.is_compressed(header)
                 else tuple(int(header[f"NAXIS{k}"]) for k in (3, 2, 1)))
        return fits_cube.read_cube(path, hdul, index, shape)


def _astropys(path):
    with fits.open(path, memmap=False) as hdul:
        return np.array(hdul[-1].data)


TILES = {
    "rows (astropy's default)": None,
    "frames": (1, 256, 330),
    "two frames": (2, 256, 330),
    "five frames (last tile short)": (5, 256, 330),
    "100 rows (last tile short)": (1, 100, 330),
    "64 x 64 blocks (edges)": (1, 64, 64),
}


@pytest.mark.parametrize("tile", TILES.values(), ids=TILES.keys())
@pytest.mark.parametrize("dtype", ["uint16", "int16", "int32", "uint32"])
def test_compressed_tiles_decode_as_astropy_decodes_them(tmp_path, counts, tile, dtype):
    data = counts.astype(dtype)
    if dtype.startswith("int"):
        data = data - 100  # negative values too
    path = _write(tmp_path / "c.fits", data, tile)
    ours, theirs = _ours(path), _astropys(path)
    assert ours is not None and fits_cube.FAST_TILES
    assert ours.dtype == theirs.dtype.newbyteorder("=") and ours.dtype.isnative
    assert np.array_equal(ours, theirs) and np.array_equal(ours, data)


@pytest.mark.parametrize("dtype", ["uint16", "int16", "int32", "float32", "float64"])
def test_plain_images_are_memory_mapped_and_exact(tmp_path, counts, dtype):
    data = counts.astype(dtype)
    if dtype.startswith("float"):
        data = data + np.float32(0.25)
    path = _write(tmp_path / "p.fits", data, kind="plain")
    ours = _ours(path)
    assert ours is not None and ours.dtype.isnative
    assert ours.dtype == _astropys(path).dtype.newbyteorder("=")
    assert np.array_equal(ours, _astropys(path)) and np.array_equal(ours, data)


def test_other_files_are_left_to_astropy(tmp_path, counts):
    gzip_tiles = _write(tmp_path / "g.fits", counts, (1, 256, 330), kind="GZIP_1")
    quantised = _write(tmp_path / "q.fits", counts.astype(np.float32) + 0.5, (1, 256, 330))
    scaled = fits.PrimaryHDU(counts.astype(np.int16))
    scaled.header["BSCALE"] = 2.0
    scaled.writeto(tmp_path / "s.fits")
    for path in (gzip_tiles, quantised, tmp_path / "s.fits"):
        assert _ours(path) is None, path


def test_read_sequence_reads_every_tiling_to_the_same_sequence(tmp_path, counts):
    template = read_sequence(write_sequence(_sequence(counts), tmp_path / "frames.fits"))
    primary = fits.PrimaryHDU()
    for key, value in template.header().items():
        primary.header[key] = value
    files = {"rows": fits.CompImageHDU(counts, compression_type="RICE_1"),
             "gzip tiles": fits.CompImageHDU(counts, compression_type="GZIP_1",
                                             tile_shape=(1, 256, 330))}
    for name, hdu in files.items():
        fits.HDUList([primary.copy(), hdu]).writeto(tmp_path / f"{name}.fits")
    write_sequence(template, tmp_path / "plain.fits", compress=False)
    write_sequence(template, tmp_path / "zipped.fits.gz")
    for name in (*files, "plain", "zipped"):
        path = tmp_path / (f"{name}.fits.gz" if name == "zipped" else f"{name}.fits")
        seq = read_sequence(path)
        assert np.array_equal(seq.frames, counts) and seq.frames.dtype == np.uint16, name
        assert seq.header() == template.header(), name


def test_a_compressed_file_cut_short_is_a_sequence_error(tmp_path, counts):
    path = write_sequence(_sequence(counts), tmp_path / "frames.fits")
    data = path.read_bytes()
    cut = tmp_path / "cut.fits"
    cut.write_bytes(data[: len(data) - 200_000])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # astropy warns of the truncation
        with pytest.raises(SequenceError, match="unreadable or truncated"):
            read_sequence(cut)


def _sequence(counts):
    from giirs.sequence import Sequence

    return Sequence(frames=counts, times=np.arange(SHAPE[0]) / 3.0, los_ra=84.0, los_dec=-5.0,
                    date_obs="2017-04-12T00:00:00", seq_id="cube")


@pytest.mark.parametrize("card, value", [("ZTILE1", 0), ("ZTILE2", -3), ("PCOUNT", 10**15),
                                         ("ZVAL1", 0), ("ZVAL2", 3), ("THEAP", -8)])
def test_a_hostile_compression_header_is_a_sequence_error(tmp_path, counts, card, value):
    path = write_sequence(_sequence(counts), tmp_path / "frames.fits")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # astropy warns of the cards it is made to write
        with fits.open(path, mode="update", disable_image_compression=True) as hdul:
            hdul[1].header[card] = value
        with pytest.raises(SequenceError, match="unreadable or truncated|NAXIS"):
            read_sequence(path)


def test_a_damaged_tile_is_a_sequence_error(tmp_path, counts):
    path = write_sequence(_sequence(counts), tmp_path / "frames.fits")
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 4000] = bytes(4000)  # zeros inside the compressed heap
    path.write_bytes(bytes(data))
    with pytest.raises(SequenceError, match="unreadable or truncated"):
        read_sequence(path)
