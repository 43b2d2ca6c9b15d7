"""Star-sensing sequences: the ``Sequence`` object and its FITS / NPZ files (DESIGN.md section 2).

A sequence is a cube of C frames of shape ``(C, 256, 330)`` indexed ``[frame, x, y]``, the
frame times in seconds from the first frame, and the pointing metadata (line of sight,
observation date, optionally the predicted star). Files are validated on read and before
write; every problem raises :class:`SequenceError` naming the file and what is wrong.
Writes go to a temporary file renamed into place, so no half-written sequence is ever left.
"""

from __future__ import annotations

import dataclasses
import math
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from giirs import instrument
from giirs.outputs import atomic_write

__all__ = [
    "Sequence",
    "SequenceError",
    "read_sequence",
    "write_sequence",
    "validate_frames",
]

#: Header keywords every sequence file must carry.
REQUIRED_KEYS: tuple[str, ...] = ("LOS_RA", "LOS_DEC", "DATE-OBS")
_NPZ_KEY = {"DATE-OBS": "DATE_OBS"}  # NPZ member names cannot hold '-'


class SequenceError(ValueError):
    """A sequence file or array is unusable; the message names the file and the problem."""


@dataclasses.dataclass(frozen=True, eq=False)
class Sequence:
    """One star-sensing sequence.

    Attributes
    ----------
    frames : ndarray, shape (C, 256, 330)
        Detector counts, indexed ``[frame, x, y]`` (DESIGN.md section 1). Integer or float.
    times : ndarray, shape (C,)
        Frame times t_i, seconds from the first frame, strictly increasing.
    los_ra, los_dec : float
        Apparent line of sight at the first frame, degrees.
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
        where = self.source or self.seq_id
        validate_frames(self.frames, where)
        times = np.asarray(self.times, dtype=float)
        _validate_times(times, self.frames.shape[0], where)
        object.__setattr__(self, "times", times)
        for name in ("los_ra", "los_dec", "frame_rate"):
            value = getattr(self, name)
            if not isinstance(value, (int, float, np.number)) or not math.isfinite(value):
                raise SequenceError(f"{where}: {name} must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.frame_rate <= 0:
            raise SequenceError(f"{where}: FRAMERAT must be positive, got {self.frame_rate}")
        if not -90.0 <= self.los_dec <= 90.0:
            raise SequenceError(f"{where}: LOS_DEC {self.los_dec} is outside [-90, 90] deg")
        _parse_date(self.date_obs, where)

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


def validate_frames(frames: Any, where: str = "<array>") -> None:
    """Check a frame cube against the input contract; raise :class:`SequenceError` if unusable.

    Checks: a numpy array of 3 dimensions with frames of 256 x 330 pixels, an integer or real
    floating dtype, only finite values, and enough frames for the N^s exclusion of Eq. 4
    (C >= 2 N^s + 2 at the equator).
    """
    if not isinstance(frames, np.ndarray):
        raise SequenceError(f"{where}: frames must be a numpy array, got {type(frames).__name__}")
    if frames.ndim != 3:
        raise SequenceError(
            f"{where}: frames must have shape (C, 256, 330), got {frames.ndim}-D shape "
            f"{frames.shape}"
        )
    if frames.shape[1:] != instrument.FRAME_SHAPE:
        raise SequenceError(
            f"{where}: each frame must be 256 x 330 pixels ([x, y]), got "
            f"{frames.shape[1]} x {frames.shape[2]} (cube shape {frames.shape})"
        )
    kind = frames.dtype.kind
    if kind not in "iuf":
        raise SequenceError(
            f"{where}: frames dtype {frames.dtype} is not supported (use integers or floats)"
        )
    if kind == "f" and not np.isfinite(frames).all():
        n_bad = int(np.count_nonzero(~np.isfinite(frames)))
        raise SequenceError(f"{where}: frames contain {n_bad} NaN or infinite values")
    n_s = instrument.frame_threshold(0.0)
    needed = instrument.min_frames_for_exclusion(n_s)
    if frames.shape[0] < needed:
        raise SequenceError(
            f"{where}: {frames.shape[0]} frames are too few: the N^s = {n_s} exclusion of Eq. 4 "
            f"needs at least {needed}"
        )


def _validate_times(times: np.ndarray, n_frames: int, where: str) -> None:
    if times.shape != (n_frames,):
        raise SequenceError(
            f"{where}: times must have one value per frame ({n_frames}), got shape {times.shape}"
        )
    if not np.isfinite(times).all():
        raise SequenceError(f"{where}: times contain NaN or infinite values")
    if n_frames > 1 and not (np.diff(times) > 0).all():
        bad = int(np.argmax(~(np.diff(times) > 0)))
        raise SequenceError(
            f"{where}: times must increase strictly; t[{bad + 1}] = {times[bad + 1]} s does not "
            f"follow t[{bad}] = {times[bad]} s"
        )


def _parse_date(value: Any, where: str) -> None:
    from astropy.time import Time

    try:
        Time(str(value), format="isot", scale="utc")
    except ValueError as exc:
        raise SequenceError(f"{where}: DATE-OBS {value!r} is not an ISO UTC time ({exc})") from exc


def _from_header(
    frames: np.ndarray, hdr: dict[str, Any], times: np.ndarray | None, path: Path
) -> Sequence:
    missing = [k for k in REQUIRED_KEYS if k not in hdr]
    if missing:
        raise SequenceError(f"{path}: missing required keyword(s) {', '.join(missing)}")
    frame_rate = float(hdr.get("FRAMERAT", instrument.FRAME_RATE_HZ))
    if "NFRAMES" in hdr and int(hdr["NFRAMES"]) != frames.shape[0]:
        raise SequenceError(
            f"{path}: NFRAMES = {hdr['NFRAMES']} but the cube holds {frames.shape[0]} frames"
        )
    if times is None:
        if not (frame_rate > 0 and math.isfinite(frame_rate)):
            raise SequenceError(f"{path}: FRAMERAT must be positive, got {frame_rate}")
        times = np.arange(frames.shape[0], dtype=float) / frame_rate
    target_xy = None
    if "TARG_X" in hdr and "TARG_Y" in hdr:
        target_xy = (float(hdr["TARG_X"]), float(hdr["TARG_Y"]))
    try:
        return Sequence(
            frames=frames,
            times=times,
            los_ra=_number(hdr["LOS_RA"], "LOS_RA", path),
            los_dec=_number(hdr["LOS_DEC"], "LOS_DEC", path),
            date_obs=str(hdr["DATE-OBS"]),
            seq_id=str(hdr.get("SEQID") or _stem(path)),
            frame_rate=frame_rate,
            target_hip=int(hdr["TARGHIP"]) if hdr.get("TARGHIP") not in (None, "") else None,
            target_xy=target_xy,
            sat_lon=float(hdr["SAT_LON"]) if "SAT_LON" in hdr else None,
            source=str(path),
        )
    except SequenceError:
        raise
    except (TypeError, ValueError) as exc:
        raise SequenceError(f"{path}: bad header value ({exc})") from exc


def _number(value: Any, key: str, path: Path) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise SequenceError(f"{path}: {key} must be a number, got {value!r}") from None


def _stem(path: Path) -> str:
    name = path.name
    for suffix in (".fits.fz", ".fits.gz", ".fits", ".fit", ".fz", ".npz"):
        if name.lower().endswith(suffix):
            return name[: -len(suffix)]
    return path.stem


def _is_fits(path: Path) -> bool:
    suffixes = (".fits", ".fit", ".fits.fz", ".fz", ".fits.gz")
    return any(path.name.lower().endswith(s) for s in suffixes)


def read_sequence(path: str | os.PathLike[str]) -> Sequence:
    """Read and validate a sequence file (FITS or NPZ, DESIGN.md section 2).

    Parameters
    ----------
    path : path-like
        ``*.fits`` / ``*.fits.fz`` (primary HDU or a tile-compressed image HDU holding the cube,
        optional ``TIMES`` binary table with column ``T``) or ``*.npz`` (``frames``, optional
        ``times`` and the header keys as 0-d arrays; pickles are refused).

    Returns
    -------
    Sequence

    Raises
    ------
    SequenceError
        If the file is missing, unreadable, truncated or breaks the input contract.
    """
    path = Path(path)
    if not path.is_file():
        raise SequenceError(f"{path}: no such file")
    if path.suffix.lower() == ".npz":
        return _read_npz(path)
    if _is_fits(path):
        return _read_fits(path)
    raise SequenceError(f"{path}: unknown sequence format (expected .fits, .fits.fz or .npz)")


def _read_npz(path: Path) -> Sequence:
    try:
        with np.load(path, allow_pickle=False) as data:
            members = {name: data[name] for name in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise SequenceError(f"{path}: unreadable or truncated NPZ file ({exc})") from exc
    if "frames" not in members:
        raise SequenceError(f"{path}: NPZ file has no 'frames' array")
    frames = members.pop("frames")
    times = members.pop("times", None)
    hdr: dict[str, Any] = {}
    for key in ("NFRAMES", "FRAMERAT", "LOS_RA", "LOS_DEC", "DATE-OBS", "TARGHIP", "TARG_X",
                "TARG_Y", "SEQID", "SAT_LON"):
        member = _NPZ_KEY.get(key, key)
        if member in members:
            hdr[key] = members[member].item()
    return _from_header(frames, hdr, None if times is None else np.asarray(times, float), path)


def _read_fits(path: Path) -> Sequence:
    from astropy.io import fits

    try:
        with fits.open(path, memmap=False) as hdul:
            image_hdu = None
            for hdu in hdul:
                if isinstance(hdu, (fits.PrimaryHDU, fits.ImageHDU, fits.CompImageHDU)) and (
                    hdu.header.get("NAXIS", 0) == 3
                ):
                    image_hdu = hdu
                    break
            if image_hdu is None:
                shapes = [getattr(h, "shape", None) for h in hdul]
                raise SequenceError(
                    f"{path}: no 3-D image HDU holding the frame cube (HDUs: {shapes})"
                )
            frames = np.array(image_hdu.data)
            hdr = dict(hdul[0].header)
            hdr.update({k: v for k, v in image_hdu.header.items() if k in _HEADER_KEYS})
            times = None
            if "TIMES" in hdul:
                table = hdul["TIMES"].data
                if table is None or "T" not in table.columns.names:
                    raise SequenceError(f"{path}: TIMES extension has no column 'T'")
                times = np.asarray(table["T"], dtype=float)
    except SequenceError:
        raise
    except (OSError, ValueError, TypeError, IndexError, KeyError) as exc:
        raise SequenceError(f"{path}: unreadable or truncated FITS file ({exc})") from exc
    if frames.dtype.byteorder not in ("=", "|"):
        frames = frames.astype(frames.dtype.newbyteorder("="))
    return _from_header(frames, hdr, times, path)


_HEADER_KEYS = ("NFRAMES", "FRAMERAT", "LOS_RA", "LOS_DEC", "DATE-OBS", "TARGHIP", "TARG_X",
                "TARG_Y", "SEQID", "SAT_LON")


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
        ``*.fits`` (tile-compressed image HDU when ``compress``, else primary HDU) or ``*.npz``.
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
    if path.suffix.lower() == ".npz":
        return atomic_write(path, lambda tmp: _write_npz(sequence, tmp, compress))
    if _is_fits(path):
        return atomic_write(path, lambda tmp: _write_fits(sequence, tmp, compress))
    raise SequenceError(f"{path}: unknown sequence format (use .fits or .npz)")


def _write_npz(sequence: Sequence, tmp: Path, compress: bool) -> None:
    arrays: dict[str, np.ndarray] = {"frames": sequence.frames, "times": sequence.times}
    for key, value in sequence.header().items():
        arrays[_NPZ_KEY.get(key, key)] = np.asarray(value)
    with open(tmp, "wb") as fh:
        (np.savez_compressed if compress else np.savez)(fh, **arrays)


def _write_fits(sequence: Sequence, tmp: Path, compress: bool) -> None:
    from astropy.io import fits

    primary = fits.PrimaryHDU()
    for key, value in sequence.header().items():
        primary.header[key] = value
    nominal = np.arange(sequence.n_frames) / sequence.frame_rate
    hdus: list[Any] = [primary]
    frames = sequence.frames
    if compress and frames.dtype.kind in "iu":
        # One tile per frame: astropy decodes tile by tile in a Python loop, and with its
        # default (one tile per image row: 6144 for 24 x 256 rows) decoding a sequence took
        # ~77 ms, against ~22 ms with 24 tiles; the file is ~5 % smaller too.
        hdus.append(fits.CompImageHDU(frames, compression_type="RICE_1", name="FRAMES",
                                      tile_shape=(1, *frames.shape[1:])))
    else:
        primary.data = frames
    if not np.allclose(sequence.times, nominal, rtol=0, atol=1e-9):
        col = fits.Column(name="T", format="D", unit="s", array=sequence.times)
        hdus.append(fits.BinTableHDU.from_columns([col], name="TIMES"))
    fits.HDUList(hdus).writeto(tmp, overwrite=True, checksum=True)
