"""Reading a FITS frame cube fast: plain images memory-mapped, compressed tiles in one pass.

astropy reads a tile-compressed image tile by tile in Python, with a few tens of
microseconds of bookkeeping per tile around its C decoder; with its default tiling (one
image row per tile, 6144 tiles for 24 frames of 256 rows) that costs ~10x the decoding
itself. This module decodes the integer images GIIRS files hold (``RICE_1``, any tile shape,
16 or 32 bit, unsigned through the usual ``BZERO``) with the same C decoder astropy ships,
called once per tile with nothing else in the loop, and joins whole-row or whole-frame tiles
into the cube with one copy. A plain (uncompressed) image is memory-mapped and converted to
native byte order in one pass. Everything else (other codecs, quantised floats, blank values,
other scalings, gzipped files) goes through astropy's own reader: :func:`read_cube` returns
None and the caller uses ``hdu.data``. Both paths give identical arrays
(``tests/test_fits_cube.py``); the header rules stay in ``giirs.contract``.

astropy's per-tile decoder is private API (``astropy.io.fits.hdu.compressed._compression``);
:data:`FAST_TILES` is False when it cannot be imported, and the tiles then go through astropy's
public path.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

try:  # astropy's C RICE decoder (cfitsio's algorithm), private: used only if present
    from astropy.io.fits.hdu.compressed._compression import decompress_rice_1_c
except ImportError:  # pragma: no cover - another astropy layout: the public path
    decompress_rice_1_c = None
try:  # what astropy's C decoders raise on a damaged tile (its public path raises it too)
    from astropy.io.fits.hdu.compressed._compression import CfitsioException
except ImportError:  # pragma: no cover
    CfitsioException = None

__all__ = ["DECODE_ERRORS", "FAST_TILES", "compressed_shape", "is_compressed", "read_cube"]

#: Exceptions of a damaged compressed image, beyond ``ValueError`` and ``OSError``.
DECODE_ERRORS: tuple[type[BaseException], ...] = (
    (CfitsioException,) if isinstance(CfitsioException, type) else ())

#: True when compressed tiles can be decoded here (else astropy's public reader decodes them).
FAST_TILES = decompress_rice_1_c is not None
#: Defaults of the RICE parameters when a header does not name them (FITS tiled image
#: compression convention, as cfitsio and astropy apply them).
RICE_BLOCKSIZE, RICE_BYTEPIX = 32, 4
#: The values the convention allows (cfitsio writes 32 and the pixel size).
RICE_BLOCKSIZES, RICE_BYTEPIXES = (16, 32), (1, 2, 4, 8)
_BITPIX = {16: ">i2", 32: ">i4", -32: ">f4", -64: ">f8"}
# The BZERO of an unsigned integer image stored as signed (FITS), per BITPIX: adding it is
# flipping the sign bit.
_UNSIGNED_ZERO = {16: 2**15, 32: 2**31}


def is_compressed(header: Any) -> bool:
    """True for the binary-table header of a tile-compressed image (``ZIMAGE = T``)."""
    return header.get("ZIMAGE") is True


def compressed_shape(header: Any) -> tuple[int, ...]:
    """The image shape a compressed header declares, C order: ``(ZNAXISn, ..., ZNAXIS1)``.

    Raises ``KeyError``, ``TypeError`` or ``ValueError`` for missing or unusable cards.
    """
    return tuple(int(header[f"ZNAXIS{k}"]) for k in range(int(header["ZNAXIS"]), 0, -1))


def _scaling(header: Any, bitpix: int) -> str | None:
    """``"none"``, ``"unsigned"`` (BZERO flips the sign bit), or None (astropy's job)."""
    if "BLANK" in header or "ZBLANK" in header:
        return None
    bscale, bzero = header.get("BSCALE", 1), header.get("BZERO", 0)
    if bscale != 1:
        return None
    if bzero == 0:
        return "none"
    if bitpix in _UNSIGNED_ZERO and bzero == _UNSIGNED_ZERO[bitpix]:
        return "unsigned"
    return None


def _native(raw: np.ndarray, scaling: str) -> np.ndarray:
    """A native-order copy of ``raw`` (big-endian or native), unsigned if ``scaling`` says."""
    if scaling == "unsigned":
        unsigned = raw.dtype.newbyteorder("=").str.replace("i", "u")
        flipped = np.empty(raw.shape, dtype=unsigned)
        np.bitwise_xor(raw.view(raw.dtype.str.replace("i", "u")), 1 << (8 * raw.itemsize - 1),
                       out=flipped, casting="unsafe")
        return flipped
    return raw.astype(raw.dtype.newbyteorder("="), copy=True)


def _plain(path: Path, header: Any, offset: int, shape: tuple[int, ...]) -> np.ndarray | None:
    bitpix = header.get("BITPIX")
    scaling = _scaling(header, bitpix) if bitpix in _BITPIX else None
    if scaling is None:
        return None
    with open(path, "rb") as fh:
        raw = np.memmap(fh, dtype=_BITPIX[bitpix], mode="r", offset=offset, shape=shape)
        try:
            return _native(raw, scaling)
        finally:
            del raw


def _rice_settings(header: Any) -> tuple[int, int]:
    named = {}
    for k in range(1, 100):
        key = header.get(f"ZNAME{k}")
        if key is None:
            break
        named[str(key).upper()] = header.get(f"ZVAL{k}")
    return (int(named.get("BLOCKSIZE", RICE_BLOCKSIZE)), int(named.get("BYTEPIX",
                                                                         RICE_BYTEPIX)))


def _tiles(path: Path, header: Any, offset: int, shape: tuple[int, ...]) -> np.ndarray | None:
    """Decode a RICE_1 integer image, or None when astropy must (another kind of file)."""
    zbitpix = header.get("ZBITPIX")
    if (not FAST_TILES or header.get("ZCMPTYPE") not in ("RICE_1", "RICE_ONE")
            or zbitpix not in (16, 32) or header.get("TFIELDS") != 1
            or str(header.get("TTYPE1", "")).upper() != "COMPRESSED_DATA"):
        return None
    scaling = _scaling(header, zbitpix)
    form = str(header.get("TFORM1", "")).upper().replace(" ", "")
    descriptor = {"1PB": ">i4", "PB": ">i4", "1QB": ">i8", "QB": ">i8"}.get(form.split("(")[0])
    if scaling is None or descriptor is None:
        return None
    rows, row_bytes = int(header["NAXIS2"]), int(header["NAXIS1"])
    heap_at, heap_size = int(header.get("THEAP", rows * row_bytes)), int(header["PCOUNT"])
    if row_bytes != 2 * np.dtype(descriptor).itemsize:
        return None
    tile = [int(header.get(f"ZTILE{k}", shape[-1] if k == 1 else 1))
            for k in range(len(shape), 0, -1)]  # C order, as shape
    blocksize, bytepix = _rice_settings(header)
    # Values from the file: anything outside what the convention allows is astropy's to judge.
    if (min(tile) < 1 or blocksize not in RICE_BLOCKSIZES or bytepix not in RICE_BYTEPIXES
            or min(rows, heap_at, heap_size) < 0):
        return None
    counts = [math.ceil(n / t) for n, t in zip(shape, tile, strict=True)]
    if rows != math.prod(counts):
        return None
    with open(path, "rb") as fh:
        available = os.fstat(fh.fileno()).st_size - offset
        if available < heap_at + heap_size:  # checked before reading: sizes are the file's
            raise ValueError(f"truncated compressed image: {available} of "
                             f"{heap_at + heap_size} data bytes")
        fh.seek(offset)
        data = fh.read(heap_at + heap_size)
    table = np.frombuffer(data, dtype=descriptor, count=2 * rows).reshape(rows, 2)
    sizes, starts = table[:, 0].tolist(), (table[:, 1] + heap_at).tolist()
    if min(sizes) <= 0 or max(s + n for s, n in zip(starts, sizes, strict=True)) > len(data):
        return None  # empty tiles (stored raw or gzipped beside) or a damaged table
    out_dtype = np.dtype(_BITPIX[zbitpix]).newbyteorder("=")
    # Whole-row or whole-frame tiles lie one after another in C order: join them as bytes.
    contiguous = tile[-1] == shape[-1] and (len(shape) < 3 or tile[-2] == shape[-2]
                                             or tile[-3] == 1) and bytepix == out_dtype.itemsize
    image = np.empty(shape, dtype=out_dtype)
    if contiguous:
        dest, pos = memoryview(image.reshape(-1)).cast("B"), 0
        for start, size, n in zip(starts, sizes, _tile_sizes(shape, tile), strict=True):
            piece = decompress_rice_1_c(data[start:start + size], blocksize, bytepix, n)
            dest[pos:pos + n * bytepix] = piece[:n * bytepix]
            pos += n * bytepix
    else:
        for (start, size), index in zip(zip(starts, sizes, strict=True), np.ndindex(*counts),
                                        strict=True):
            where = tuple(slice(i * t, min((i + 1) * t, n))
                          for i, t, n in zip(index, tile, shape, strict=True))
            part = image[where]
            values = np.frombuffer(decompress_rice_1_c(data[start:start + size], blocksize,
                                                       bytepix, part.size),
                                   dtype=f"i{bytepix}")
            image[where] = values[:part.size].reshape(part.shape)
    if scaling == "unsigned":  # in place: the sign bit flipped is BZERO added
        image = image.view(out_dtype.str.replace("i", "u"))
        image ^= image.dtype.type(1 << (8 * image.itemsize - 1))
    return image


def _tile_sizes(shape: tuple[int, ...], tile: list[int]) -> list[int]:
    """Pixels in each tile, in storage order (the last axis fastest; edge tiles smaller)."""
    sizes = np.ones(1, dtype=np.int64)
    for n, t in zip(shape, tile, strict=True):
        along = np.minimum(t, n - np.arange(0, n, t))
        sizes = np.multiply.outer(sizes, along).reshape(-1)
    return sizes.tolist()


def read_cube(path: str | Path, hdul: Any, index: int,
              shape: tuple[int, ...]) -> np.ndarray | None:
    """The image of HDU ``index`` of an open file, decoded here, or None for astropy to read.

    Parameters
    ----------
    path : path-like
        The file (read again directly: a plain image memory-mapped, compressed tiles in one
        read of the table and heap).
    hdul : astropy.io.fits.HDUList
        The file opened with ``disable_image_compression=True`` (a compressed image is then
        its binary table, whose header :func:`is_compressed` recognises).
    index : int
        The HDU holding the cube.
    shape : tuple of int
        Its declared shape, already checked (``giirs.contract.check_cube_shape``).

    Returns
    -------
    ndarray or None
        Native byte order, the dtype astropy would give; None when this file is for
        astropy (another codec or scaling, a gzipped file, a damaged tile table).

    Raises
    ------
    ValueError
        A compressed image whose data is cut short.
    """
    # The HDU's own fileinfo: the HDUList's adds a "resized" flag by writing out every header
    # (~0.5 ms a file), which a file opened to be read does not need.
    info = hdul[index].fileinfo() or hdul.fileinfo(index)
    if info is None or getattr(info.get("file"), "compression", None):
        return None  # gzipped or in memory: astropy decompresses the whole file anyway
    header = hdul[index].header
    if is_compressed(header):
        return _tiles(Path(path), header, info["datLoc"], shape)
    return _plain(Path(path), header, info["datLoc"], shape)
