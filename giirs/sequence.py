"""Star-sensing sequences: the ``Sequence`` object and its FITS / NPZ files (DESIGN.md section 2).

A sequence is a cube of C frames of shape ``(C, 256, 330)`` indexed ``[frame, x, y]``, the
frame times in seconds from the first frame, and the pointing metadata (line of sight,
observation date, optionally the predicted star). Every value read from a file goes through
the rules of ``giirs.contract`` before any use (a compressed cube's declared shape before it is
decompressed); every problem raises :class:`SequenceError` naming the file and what is wrong.
The file-name suffixes of sequence files are defined here, once (:data:`SEQUENCE_SUFFIXES`).
Writes go to a temporary file renamed into place, so no half-written sequence is ever left.
"""

from __future__ import annotations

import dataclasses
import gzip
import os
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from giirs import fits_cube, instrument
from giirs.contract import (
    FIELD_KEYS,
    HEADER_KEYS,
    REQUIRED_KEYS,
    SequenceError,
    check_cube_shape,
    check_header_value,
    check_times,
    header_fields,
    validate_frames,
)
from giirs.outputs import atomic_write

__all__ = [
    "FITS_SUFFIXES",
    "NPZ_SUFFIXES",
    "REQUIRED_KEYS",
    "SEQUENCE_SUFFIXES",
    "Sequence",
    "SequenceError",
    "is_sequence_file",
    "read_sequence",
    "sequence_stem",
    "write_sequence",
    "validate_frames",
]

#: File-name endings of FITS sequence files, matched without regard to case: plain, gzipped
#: (astropy reads it through gzip) and the fpack convention ``.fz`` for tile-compressed files.
FITS_SUFFIXES: tuple[str, ...] = (".fits.fz", ".fits.gz", ".fits", ".fit", ".fz")
#: File-name endings of NPZ sequence files.
NPZ_SUFFIXES: tuple[str, ...] = (".npz",)
#: Every sequence file-name ending; where two match (``.fits.fz`` and ``.fz``), the longer one
#: comes first and is the one :func:`sequence_stem` removes.
SEQUENCE_SUFFIXES: tuple[str, ...] = FITS_SUFFIXES + NPZ_SUFFIXES
_NPZ_KEY = {"DATE-OBS": "DATE_OBS"}  # NPZ member names cannot hold '-'


def _suffix(path: str | os.PathLike[str]) -> str | None:
    name = Path(path).name.lower()
    return next((s for s in SEQUENCE_SUFFIXES if name.endswith(s)), None)


def is_sequence_file(path: str | os.PathLike[str]) -> bool:
    """True when the file name ends in one of :data:`SEQUENCE_SUFFIXES` (any case)."""
    return _suffix(path) is not None


def sequence_stem(path: str | os.PathLike[str]) -> str:
    """The file name without its sequence suffix: ``a/b.fits.fz`` -> ``b``.

    A name with no suffix of :data:`SEQUENCE_SUFFIXES` loses its last suffix only.
    """
    path = Path(path)
    suffix = _suffix(path)
    return path.name[: -len(suffix)] if suffix else path.stem


@dataclasses.dataclass(frozen=True, eq=False)
class Sequence:
    """One star-sensing sequence.

    Every field is checked on creation by the rules of ``giirs.contract`` (the same ones a file
    header goes through), so a Sequence always meets the input contract.

    Attributes
    ----------
    frames : ndarray, shape (C, 256, 330)
        Detector counts, indexed ``[frame, x, y]`` (DESIGN.md section 1). Integers within the
        12-bit ADC range or finite floats.
    times : ndarray, shape (C,)
        Frame times t_i, seconds from the first frame, strictly increasing.
    los_ra, los_dec : float
        Apparent line of sight at the first frame, degrees, in [0, 360) and [-90, 90].
    date_obs : str
        ISO time (UTC) of the first frame.
    seq_id : str
        Sequence identifier (file stem when the file has no ``SEQID``).
    frame_rate : float
        Nominal frame rate f, Hz.
    target_hip : int or None
        Hipparcos number of the predicted star (``TARGHIP``); None asks for no identification.
    target_xy : tuple of float or None
        Predicted pixel position (x, y) of the target at t = 0 (``TARG_X``, ``TARG_Y``).
    sat_lon : float or None
        Geostationary sub-satellite longitude, degrees east (``SAT_LON``).
    source : str or None
        Path the sequence was read from.
    """

    frames: np.ndarray
    times: np.ndarray
    los_ra: float
    los_dec: float
    date_obs: str
    seq_id: str = "sequence"
    frame_rate: float = instrument.FRAME_RATE_HZ
    target_hip: int | None = None
    target_xy: tuple[float, float] | None = None
    sat_lon: float | None = None
    source: str | None = None

    def __post_init__(self) -> None:
        where = self.source or str(self.seq_id)
        validate_frames(self.frames, where)
        object.__setattr__(self, "times", check_times(self.times, self.frames.shape[0], where))
        for field, key in FIELD_KEYS.items():
            value = getattr(self, field)
            if value is not None or field in _REQUIRED_FIELDS:
                object.__setattr__(self, field, check_header_value(key, value, where))
        if self.target_xy is not None:
            if not isinstance(self.target_xy, (tuple, list, np.ndarray)) or len(
                    self.target_xy) != 2:
                raise SequenceError(f"{where}: target_xy must be (x, y), got {self.target_xy!r}")
            object.__setattr__(self, "target_xy", tuple(
                check_header_value(k, v, where) for k, v in zip(("TARG_X", "TARG_Y"),
                                                                self.target_xy, strict=True)))

    @property
    def n_frames(self) -> int:
        """Number of frames C."""
        return int(self.frames.shape[0])

    @property
    def shape(self) -> tuple[int, int, int]:
        """Cube shape ``(C, 256, 330)``."""
        return tuple(self.frames.shape)  # type: ignore[return-value]

    def header(self) -> dict[str, Any]:
        """The DESIGN.md section 2 header keywords of this sequence (absent optionals left out)."""
        hdr: dict[str, Any] = {
            "NFRAMES": self.n_frames,
            "FRAMERAT": self.frame_rate,
            "LOS_RA": self.los_ra,
            "LOS_DEC": self.los_dec,
            "DATE-OBS": self.date_obs,
            "SEQID": self.seq_id,
        }
        if self.target_hip is not None:
            hdr["TARGHIP"] = int(self.target_hip)
        if self.target_xy is not None:
            hdr["TARG_X"], hdr["TARG_Y"] = (float(v) for v in self.target_xy)
        if self.sat_lon is not None:
            hdr["SAT_LON"] = float(self.sat_lon)
        return hdr

    def replace(self, **changes: Any) -> Sequence:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


# Sequence fields that may not be None (the others are optional keywords).
_REQUIRED_FIELDS: frozenset[str] = frozenset({"frame_rate", "los_ra", "los_dec", "date_obs",
                                             "seq_id"})


def _from_header(
    frames: np.ndarray, hdr: dict[str, Any], times: np.ndarray | None, path: Path
) -> Sequence:
    where = str(path)
    # The cube's shape first: the header checks use its frame count (Sequence checks the rest).
    check_cube_shape(getattr(frames, "shape", ()), where)
    fields = header_fields(hdr, frames.shape[0], where)
    if times is None:
        times = np.arange(frames.shape[0], dtype=float) / fields["frame_rate"]
    fields.setdefault("seq_id", sequence_stem(path))
    if not fields["seq_id"]:
        fields["seq_id"] = sequence_stem(path)
    return Sequence(frames=frames, times=times, source=where, **fields)


def read_sequence(path: str | os.PathLike[str]) -> Sequence:
    """Read and validate a sequence file (FITS or NPZ, DESIGN.md section 2).

    Parameters
    ----------
    path : path-like
        A FITS file (a name ending in one of :data:`FITS_SUFFIXES`: the primary HDU or a
        tile-compressed image HDU holding the cube, optional ``TIMES`` binary table with
        column ``T``) or an NPZ file (``frames``, optional ``times`` and the header keys as
        0-d arrays; pickles are refused).

    Returns
    -------
    Sequence

    Raises
    ------
    SequenceError
        If the file is missing, unreadable, truncated or breaks the input contract
        (``giirs.contract``): the message names the file and the keyword or the problem. A
        cube whose declared shape is refused is not decompressed.

    Notes
    -----
    A FITS cube is decoded by :mod:`giirs.fits_cube` (plain images memory-mapped, RICE tiles
    of any shape in one pass) or, for other codecs and scalings, by astropy.
    """
    path = Path(path)
    if not path.is_file():
        raise SequenceError(f"{path}: no such file")
    suffix = _suffix(path)
    if suffix in NPZ_SUFFIXES:
        return _read_npz(path)
    if suffix in FITS_SUFFIXES:
        return _read_fits(path)
    raise SequenceError(f"{path}: unknown sequence format (expected a name ending in "
                        f"{', '.join(SEQUENCE_SUFFIXES)})")


def _npy_shape(archive: zipfile.ZipFile, member: str, where: str) -> tuple[int, ...]:
    """The shape a .npy member declares in its header, read without loading its data."""
    fmt = np.lib.format
    with archive.open(member) as fh:
        version = fmt.read_magic(fh)
        if version == (1, 0):
            shape, _, _ = fmt.read_array_header_1_0(fh)
        elif version == (2, 0):
            shape, _, _ = fmt.read_array_header_2_0(fh)
        else:
            raise SequenceError(f"{where}: NPZ member {member!r} has .npy format version "
                                f"{version}, which sequences do not use")
    return shape


def _npz_value(array: np.ndarray, key: str, where: str) -> Any:
    """The single value of a 0-d NPZ header member, as a Python value for the contract."""
    if array.shape != ():
        raise SequenceError(f"{where}: {key} must be a single value (a 0-d array), got an "
                            f"array of shape {array.shape}")
    if array.dtype.kind not in "biufUS":
        raise SequenceError(f"{where}: {key} has dtype {array.dtype}, not a number or text")
    return array.item()


def _read_npz(path: Path) -> Sequence:
    where = str(path)
    wanted = {_NPZ_KEY.get(k, k): k for k in HEADER_KEYS}
    members: dict[str, np.ndarray] = {}
    try:
        with np.load(path, allow_pickle=False) as data:
            if "frames" not in data.files:
                raise SequenceError(f"{where}: NPZ file has no 'frames' array")
            check_cube_shape(_npy_shape(data.zip, "frames.npy", where), where)
            for name in ("frames", "times", *wanted):
                if name not in data.files:
                    continue
                try:
                    members[name] = data[name]
                except ValueError as exc:  # an object array (a pickle), or a broken header
                    raise SequenceError(f"{where}: NPZ member {name!r} cannot be read "
                                        f"({exc})") from exc
    except SequenceError:
        raise
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
        raise SequenceError(f"{where}: unreadable or truncated NPZ file ({exc})") from exc
    frames = members.pop("frames")
    times = members.pop("times", None)
    hdr = {wanted[name]: _npz_value(array, wanted[name], where)
           for name, array in members.items()}
    return _from_header(frames, hdr, times, path)


def _declared_shape(header: Any, where: str) -> tuple[int, ...]:
    """The cube shape ``(NAXIS3, NAXIS2, NAXIS1)`` an image HDU's header declares."""
    try:
        naxis = [int(header[f"NAXIS{k}"]) for k in range(int(header["NAXIS"]), 0, -1)]
    except (KeyError, TypeError, ValueError) as exc:
        raise SequenceError(f"{where}: image header has no usable NAXISn ({exc})") from exc
    return tuple(naxis)


def _image_hdu(hdul: Any) -> tuple[int, tuple[int, ...]] | None:
    """Index and declared shape (C order) of the first 3-D image, plain or tile-compressed."""
    from astropy.io import fits

    for index, hdu in enumerate(hdul):
        header = hdu.header
        if isinstance(hdu, fits.BinTableHDU) and fits_cube.is_compressed(header):
            if header.get("ZNAXIS", 0) == 3:
                return index, fits_cube.compressed_shape(header)
        elif isinstance(hdu, (fits.PrimaryHDU, fits.ImageHDU)) and header.get("NAXIS", 0) == 3:
            return index, _declared_shape(header, "")
    return None


def _read_fits(path: Path) -> Sequence:
    from astropy.io import fits

    with warnings.catch_warnings():
        # A card astropy cannot parse (FRAMERAT= 3.0.0x) comes as its text, which the
        # contract refuses naming the keyword; astropy's warning about it is not repeated.
        warnings.simplefilter("ignore", fits.verify.VerifyWarning)
        return _read_fits_checked(path)


def _read_fits_checked(path: Path) -> Sequence:
    from astropy.io import fits

    where = str(path)
    try:
        # Compressed images as their tile tables: giirs.fits_cube decodes them (or says that
        # astropy must), and a plain cube is memory-mapped there.
        with fits.open(path, memmap=False, disable_image_compression=True) as hdul:
            try:
                found = _image_hdu(hdul)
            except (KeyError, TypeError, ValueError) as exc:
                raise SequenceError(f"{where}: image header has no usable NAXISn ({exc})") \
                    from exc
            if found is None:
                shapes = [getattr(h, "shape", None) for h in hdul]
                raise SequenceError(
                    f"{where}: no 3-D image HDU holding the frame cube (HDUs: {shapes})"
                )
            index, declared = found
            # The declared size, before the data is read or decompressed.
            check_cube_shape(declared, where)
            frames = fits_cube.read_cube(path, hdul, index, declared)
            if frames is None:
                frames = _astropy_cube(path, hdul, index)
            # Only the contract's keywords: astropy parses a card's value when it is read,
            # and the other cards (BZERO, CHECKSUM, COMMENT, ...) are not needed.
            hdr = _keywords(hdul[0].header)
            if index:  # the cube's own HDU: its keywords win
                hdr.update(_keywords(hdul[index].header))
            times = None
            if "TIMES" in hdul:
                rows = hdul["TIMES"].header.get("NAXIS2")
                if rows != declared[0]:
                    raise SequenceError(f"{where}: TIMES table declares {rows!r} rows but the "
                                        f"cube holds {declared[0]} frames")
                table = hdul["TIMES"].data
                if table is None or "T" not in table.columns.names:
                    raise SequenceError(f"{where}: TIMES extension has no column 'T'")
                times = np.asarray(table["T"])
    except SequenceError:
        raise
    except fits.VerifyError as exc:  # a card astropy cannot parse, e.g. FRAMERAT= 3.0.0
        raise SequenceError(f"{where}: a header card cannot be parsed ({exc})") from exc
    except (OSError, ValueError, TypeError, IndexError, KeyError, ArithmeticError,
            *fits_cube.DECODE_ERRORS) as exc:
        # ArithmeticError: astropy's tile arithmetic on a zero ZTILEn; DECODE_ERRORS: a
        # damaged tile
        raise SequenceError(f"{where}: unreadable or truncated FITS file ({exc})") from exc
    if frames.dtype.byteorder not in ("=", "|"):
        frames = frames.astype(frames.dtype.newbyteorder("="))
    return _from_header(frames, hdr, times, path)


def _keywords(header: Any) -> dict[str, Any]:
    """The :data:`giirs.contract.HEADER_KEYS` a FITS header holds, as astropy reads them."""
    return {key: header[key] for key in HEADER_KEYS if key in header}


def _astropy_cube(path: Path, hdul: Any, index: int) -> np.ndarray:
    """The cube as astropy's own reader gives it (files giirs.fits_cube leaves to it)."""
    from astropy.io import fits

    if not fits_cube.is_compressed(hdul[index].header):
        return np.array(hdul[index].data)
    with fits.open(path, memmap=False) as full:  # the same HDUs, decompressing this time
        return np.array(full[index].data)


def write_sequence(
    sequence: Sequence,
    path: str | os.PathLike[str],
    *,
    compress: bool = True,
    overwrite: bool = True,
) -> Path:
    """Write a sequence to FITS or NPZ, chosen by the file suffix, atomically.

    Parameters
    ----------
    sequence : Sequence
    path : path-like
        A name ending in one of :data:`FITS_SUFFIXES` (tile-compressed image HDU when
        ``compress``, else primary HDU; ``*.fits.gz``: the primary HDU, the whole file
        gzipped) or ``*.npz``.
    compress : bool
        FITS: lossless Rice tile compression of integer cubes (floats are stored uncompressed so
        that they round-trip exactly). NPZ: zip deflate.
    overwrite : bool
        Replace an existing file.

    Returns
    -------
    Path
        The path written.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: exists (pass overwrite=True to replace it)")
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = _suffix(path)
    if suffix in NPZ_SUFFIXES:
        return atomic_write(path, lambda tmp: _write_npz(sequence, tmp, compress))
    if suffix in FITS_SUFFIXES:
        gzipped = suffix == ".fits.gz"  # as the name says: the whole file, no tiles inside
        return atomic_write(path, lambda tmp: _write_fits(sequence, tmp, compress and not gzipped,
                                                         gzipped))
    raise SequenceError(f"{path}: unknown sequence format (use .fits or .npz)")


def _write_npz(sequence: Sequence, tmp: Path, compress: bool) -> None:
    arrays: dict[str, np.ndarray] = {"frames": sequence.frames, "times": sequence.times}
    for key, value in sequence.header().items():
        arrays[_NPZ_KEY.get(key, key)] = np.asarray(value)
    with open(tmp, "wb") as fh:
        (np.savez_compressed if compress else np.savez)(fh, **arrays)


def _write_fits(sequence: Sequence, tmp: Path, compress: bool, gzipped: bool = False) -> None:
    from astropy.io import fits

    primary = fits.PrimaryHDU()
    for key, value in sequence.header().items():
        primary.header[key] = value
    nominal = np.arange(sequence.n_frames) / sequence.frame_rate
    hdus: list[Any] = [primary]
    frames = sequence.frames
    if compress and frames.dtype.kind in "iu":
        # One tile per frame rather than astropy's default of one per image row (6144 for
        # 24 x 256 rows): the file is ~5 % smaller, and readers that loop over tiles in
        # Python (astropy's own) decode it far faster (giirs.fits_cube reads either fast).
        hdus.append(fits.CompImageHDU(frames, compression_type="RICE_1", name="FRAMES",
                                      tile_shape=(1, *frames.shape[1:])))
    else:
        primary.data = frames
    if not np.allclose(sequence.times, nominal, rtol=0, atol=1e-9):
        col = fits.Column(name="T", format="D", unit="s", array=sequence.times)
        hdus.append(fits.BinTableHDU.from_columns([col], name="TIMES"))
    if gzipped:  # astropy gzips by the file name, and a temporary's name ends in .tmp
        with gzip.open(tmp, "wb", compresslevel=6) as fh:  # zlib's default level
            fits.HDUList(hdus).writeto(fh, checksum=True)
    else:
        fits.HDUList(hdus).writeto(tmp, overwrite=True, checksum=True)
