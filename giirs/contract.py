"""The input contract of a sequence (DESIGN.md section 2): what its cube and header may hold.

Everything read from a sequence file is data from outside, so each value is checked here, in
one place, before any use: the cube's declared shape (checked from the file's header before a
compressed cube is decompressed), its dtype and the range of its counts, the frame times, and
every header keyword's type and plausible range. Each check raises :class:`SequenceError`
with one line naming the file (or array) and the problem; ``giirs.sequence`` applies them
when a sequence is read and whenever a :class:`~giirs.sequence.Sequence` is built.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from giirs import instrument

__all__ = [
    "DATE_OBS_RANGE_UTC",
    "FIELD_KEYS",
    "HEADER_KEYS",
    "LOS_DEC_RANGE_DEG",
    "LOS_RA_RANGE_DEG",
    "MAX_FLOAT_COUNTS",
    "MAX_FRAMES",
    "REQUIRED_KEYS",
    "SAT_LON_RANGE_DEG",
    "SequenceError",
    "check_cube_shape",
    "check_header_value",
    "check_times",
    "header_fields",
    "validate_frames",
]

#: Header keywords of a sequence file, in the order files list them.
HEADER_KEYS: tuple[str, ...] = ("NFRAMES", "FRAMERAT", "LOS_RA", "LOS_DEC", "DATE-OBS",
                                "TARGHIP", "TARG_X", "TARG_Y", "SEQID", "SAT_LON")
#: Header keywords every sequence file must carry.
REQUIRED_KEYS: tuple[str, ...] = ("LOS_RA", "LOS_DEC", "DATE-OBS")

#: Right ascension of the line of sight, degrees, half-open [0, 360): one value per direction.
LOS_RA_RANGE_DEG: tuple[float, float] = (0.0, 360.0)
#: Declination of the line of sight, degrees, closed [-90, 90]: the poles are directions too.
LOS_DEC_RANGE_DEG: tuple[float, float] = (-90.0, 90.0)
#: Sub-satellite longitude east, degrees, half-open [-180, 360): signed or 0-360 convention.
SAT_LON_RANGE_DEG: tuple[float, float] = (-180.0, 360.0)
#: DATE-OBS span of the apparent places (giirs.catalog.apparent), half-open: UTC exists from
#: 1960 on, and the Earth ephemeris they use (ERFA epv00, astropy's built-in) holds to 2100.
DATE_OBS_RANGE_UTC: tuple[str, str] = ("1960-01-01T00:00:00", "2100-01-01T00:00:00")
#: Most frames a sequence may hold: a star at |dec| <= 60 deg crosses all 256 rows in at most
#: ~1180 frames (C = 24 nominal), so a larger cube is not a sequence; the check runs on the
#: declared shape, before a compressed file is decompressed (2048 uint16 frames = 346 MB).
MAX_FRAMES: int = 2048
#: Largest |count| of a float cube: the pipeline sums a pixel over all frames in float32 (the
#: co-moving stack, the Eq. 8 fusion); below this a sum of up to MAX_FRAMES frames, and the
#: difference of two such sums, stays finite with a factor 2 to spare (float32 max 3.4e38).
MAX_FLOAT_COUNTS: float = float(np.finfo(np.float32).max) / (4 * MAX_FRAMES)

_NUMBER_TYPES = (int, float, np.integer, np.floating)
_SHOWN_CHARS = 60  # a value quoted in a message is cut to this (a header string can be long)


class SequenceError(ValueError):
    """A sequence file or array is unusable; the message names the file and the problem."""


def _show(value: Any) -> str:
    text = repr(value)
    if len(text) > _SHOWN_CHARS:
        text = text[:_SHOWN_CHARS] + "..."
    return f"{text} ({type(value).__name__})"


def check_cube_shape(shape: tuple[int, ...], where: str) -> None:
    """Check a cube's (declared) shape: ``(C, 256, 330)`` with enough frames and not too many.

    Parameters
    ----------
    shape : tuple of int
        Shape of the cube, or the shape a file header declares for it.
    where : str
        File or array named in the message.

    Raises
    ------
    SequenceError
        Not 3-D, frames other than 256 x 330 pixels, fewer frames than the N^s = 5 exclusion
        of Eq. 4 needs (C >= 2 N^s + 2 at the equator), or more than :data:`MAX_FRAMES`.
    """
    if len(shape) != 3:
        raise SequenceError(
            f"{where}: frames must have shape (C, 256, 330), got {len(shape)}-D shape {shape}")
    if tuple(shape[1:]) != instrument.FRAME_SHAPE:
        raise SequenceError(
            f"{where}: each frame must be 256 x 330 pixels ([x, y]), got "
            f"{shape[1]} x {shape[2]} (cube shape {shape})")
    n_s = instrument.frame_threshold(0.0)
    needed = instrument.min_frames_for_exclusion(n_s)
    if shape[0] < needed:
        raise SequenceError(
            f"{where}: {shape[0]} frames are too few: the N^s = {n_s} exclusion of Eq. 4 "
            f"needs at least {needed}")
    if shape[0] > MAX_FRAMES:
        raise SequenceError(
            f"{where}: {shape[0]} frames are far more than a sequence holds (at most "
            f"{MAX_FRAMES}); refused before reading the data")


def validate_frames(frames: Any, where: str = "<array>") -> None:
    """Check a frame cube against the input contract; raise :class:`SequenceError` if unusable.

    Checks: a numpy array of the shape :func:`check_cube_shape` accepts, an integer or real
    floating dtype, integer counts within the ADC's 12-bit range 0..4095 (giirs.instrument),
    float counts finite and within :data:`MAX_FLOAT_COUNTS`.
    """
    if not isinstance(frames, np.ndarray):
        raise SequenceError(f"{where}: frames must be a numpy array, got {type(frames).__name__}")
    check_cube_shape(frames.shape, where)
    kind = frames.dtype.kind
    if kind not in "iuf":
        raise SequenceError(
            f"{where}: frames dtype {frames.dtype} is not supported (use integers or floats)")
    lo = frames.min() if kind != "u" else 0  # unsigned counts cannot go below the ADC's zero
    hi = frames.max()
    if kind in "iu":
        top = instrument.SATURATION_COUNTS
        if lo < 0 or hi > top:
            n_bad = int(np.count_nonzero((frames < 0) | (frames > top)))
            raise SequenceError(
                f"{where}: {n_bad} integer counts outside the {instrument.ADC_BITS}-bit ADC "
                f"range 0..{top} (min {lo}, max {hi}): not detector data")
        return
    if not (math.isfinite(lo) and math.isfinite(hi)):  # min and max carry any NaN or inf
        n_bad = int(np.count_nonzero(~np.isfinite(frames)))
        raise SequenceError(f"{where}: frames contain {n_bad} NaN or infinite values")
    if max(-lo, hi) > MAX_FLOAT_COUNTS:
        raise SequenceError(
            f"{where}: float counts up to {max(-lo, hi):.3g} overflow the pipeline's float32 "
            f"arithmetic (|counts| must stay within {MAX_FLOAT_COUNTS:.3g})")


def check_times(times: Any, n_frames: int, where: str) -> np.ndarray:
    """Check frame times: numbers, one per frame, finite, strictly increasing.

    Returns
    -------
    ndarray of float, shape (n_frames,)
        The times in seconds.

    Raises
    ------
    SequenceError
        Naming ``where`` and the first problem found.
    """
    times = np.asarray(times)
    if times.dtype.kind not in "iuf":
        raise SequenceError(f"{where}: times must be numbers, got dtype {times.dtype}")
    times = times.astype(float, copy=False)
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
    return times


def _number(value: Any, key: str, where: str, what: str = "a number") -> float:
    # bool is an int in Python, and numpy's bool_ is not a number: both are refused
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, _NUMBER_TYPES):
        raise SequenceError(f"{where}: {key} must be {what}, got {_show(value)}")
    number = float(value)
    if not math.isfinite(number):
        raise SequenceError(f"{where}: {key} must be finite, got {number}")
    return number


def _in_range(value: Any, key: str, where: str, span: tuple[float, float], closed: bool) -> float:
    number = _number(value, key, where)
    low, high = span
    if not (low <= number <= high if closed else low <= number < high):
        bounds = f"[{low:g}, {high:g}{']' if closed else ')'}"
        raise SequenceError(f"{where}: {key} = {number:g} is outside {bounds} deg")
    return number




def _text(value: Any, key: str, where: str) -> str:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (str, int, np.integer)):
        raise SequenceError(f"{where}: {key} must be text, got {_show(value)}")
    return str(value)


@functools.lru_cache(maxsize=1)
def _date_range() -> tuple:
    """``DATE_OBS_RANGE_UTC`` as astropy Times, made once (each costs a quarter millisecond)."""
    from astropy.time import Time

    return tuple(Time(d, format="isot", scale="utc") for d in DATE_OBS_RANGE_UTC)


@functools.lru_cache(maxsize=256)
def _date_problem(text: str) -> str:
    """'' for a usable DATE-OBS, else what is wrong (cached: a batch repeats its dates)."""
    import warnings

    from astropy.time import Time

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ERFA's "dubious year" near the ends: the range decides
        try:
            t = Time(text, format="isot", scale="utc")
        except ValueError:
            return "is not an ISO UTC time (YYYY-MM-DDThh:mm:ss[.sss])"
        low, high = _date_range()
        inside = bool(low <= t < high)
    if not inside:
        return (f"is outside {DATE_OBS_RANGE_UTC[0][:10]} .. {DATE_OBS_RANGE_UTC[1][:10]}, the "
                "span of the catalogue's apparent places")
    return ""


def _date(value: Any, key: str, where: str) -> str:
    if not isinstance(value, str):
        raise SequenceError(f"{where}: {key} must be an ISO UTC time as text, got {_show(value)}")
    problem = _date_problem(value)
    if problem:
        raise SequenceError(f"{where}: {key} {value[:_SHOWN_CHARS]!r} {problem}")
    return value


def _positive(value: Any, key: str, where: str) -> float:
    number = _number(value, key, where)
    if number <= 0:
        raise SequenceError(f"{where}: {key} must be positive, got {number:g}")
    return number


def _count(value: Any, key: str, where: str) -> int:
    number = _number(value, key, where, "a positive integer")
    if not number.is_integer() or number < 1:
        raise SequenceError(f"{where}: {key} must be a positive integer, got {number:g}")
    return int(number)


#: keyword -> check(value, keyword, where) returning the value in its Python type
_CHECKS = {
    "NFRAMES": _count,
    "FRAMERAT": _positive,
    "LOS_RA": lambda v, k, w: _in_range(v, k, w, LOS_RA_RANGE_DEG, closed=False),
    "LOS_DEC": lambda v, k, w: _in_range(v, k, w, LOS_DEC_RANGE_DEG, closed=True),
    "DATE-OBS": _date,
    "TARGHIP": _count,  # Hipparcos numbers start at 1
    "TARG_X": _number,
    "TARG_Y": _number,
    "SEQID": _text,
    "SAT_LON": lambda v, k, w: _in_range(v, k, w, SAT_LON_RANGE_DEG, closed=False),
}
#: Sequence field -> header keyword, for the fields that are one keyword each
FIELD_KEYS: dict[str, str] = {"frame_rate": "FRAMERAT", "los_ra": "LOS_RA",
                              "los_dec": "LOS_DEC", "date_obs": "DATE-OBS", "seq_id": "SEQID",
                              "target_hip": "TARGHIP", "sat_lon": "SAT_LON"}


def check_header_value(key: str, value: Any, where: str) -> Any:
    """Check one header value against its keyword's rule; return it as a Python value.

    Parameters
    ----------
    key : str
        One of :data:`HEADER_KEYS`.
    value : any
        The value as read (FITS card value, or the item of a 0-d NPZ array).
    where : str
        File named in the message.

    Returns
    -------
    int, float or str
        NFRAMES, TARGHIP: int >= 1; FRAMERAT: float > 0; LOS_RA, LOS_DEC, SAT_LON: float
        within :data:`LOS_RA_RANGE_DEG`, :data:`LOS_DEC_RANGE_DEG`, :data:`SAT_LON_RANGE_DEG`;
        TARG_X, TARG_Y: finite float; DATE-OBS: ISO UTC time within
        :data:`DATE_OBS_RANGE_UTC`; SEQID: str.

    Raises
    ------
    SequenceError
        Naming ``where``, the keyword and the problem; booleans and text are not numbers.
    """
    return _CHECKS[key](value, key, where)


def header_fields(header: Mapping[str, Any], n_frames: int, where: str) -> dict[str, Any]:
    """Checked :class:`~giirs.sequence.Sequence` fields from a file's header keywords.

    Parameters
    ----------
    header : mapping
        Keyword -> value as read; keywords outside :data:`HEADER_KEYS` are ignored. An empty
        TARGHIP stands for none.
    n_frames : int
        Frames in the cube, which NFRAMES must match.
    where : str
        File named in the messages.

    Returns
    -------
    dict
        ``frame_rate`` (FRAMERAT, default the instrument's 3 Hz), ``los_ra``, ``los_dec``,
        ``date_obs`` and, when given, ``seq_id``, ``target_hip``, ``target_xy``, ``sat_lon``.

    Raises
    ------
    SequenceError
        A required keyword missing, a value refused by :func:`check_header_value`, NFRAMES
        other than the cube's frame count, TARG_X without TARG_Y or the reverse.
    """
    missing = [k for k in REQUIRED_KEYS if k not in header]
    if missing:
        raise SequenceError(f"{where}: missing required keyword(s) {', '.join(missing)}")
    values = {k: check_header_value(k, header[k], where) for k in HEADER_KEYS
              if k in header and not (k == "TARGHIP" and header[k] == "")}
    if "NFRAMES" in values and values["NFRAMES"] != n_frames:
        raise SequenceError(
            f"{where}: NFRAMES = {values['NFRAMES']} but the cube holds {n_frames} frames")
    given = [k for k in ("TARG_X", "TARG_Y") if k in values]
    if len(given) == 1:
        other = "TARG_Y" if given == ["TARG_X"] else "TARG_X"
        raise SequenceError(f"{where}: {given[0]} is given without {other}")
    fields = {field: values[key] for field, key in FIELD_KEYS.items() if key in values}
    fields.setdefault("frame_rate", instrument.FRAME_RATE_HZ)
    if given:
        fields["target_xy"] = (values["TARG_X"], values["TARG_Y"])
    return fields
