"""How the values of an image cube are stored in a recording, and how they come back.

The encoding and the decoding of each format sit side by side here, so that what the recorder
writes and what the readers compute can be checked against each other:

- **raw**: the cube's own dtype, bit-exact (:data:`CHANNEL_DATATYPES`, :func:`blob_column`;
  read back by :func:`decode_image` without ``as_float``).
- **scaled integers** (:func:`scaled_uint16`, :func:`frame_scale`): a float cube that is a
  per-frame ratio of integer sums, such as the Eq. 4 mask (a sum of C_i integer frames over
  C_i), goes as uint16 ``rint(cube_i * C_i)`` with the DepthImage ``meter = C_i``, and reads
  back as ``float32(k) / float32(C_i)``.
- **compact floats** (:func:`compact_exact`): integer-valued floats as int16/uint16, others as
  float32 rounded to :data:`FLOAT_QUANTUM` counts.

:func:`depth_encoding` chooses among them for a DepthImage cube, and every choice reads back
within :data:`MAX_ERROR` counts of the cube.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr

__all__ = ["CHANNEL_DATATYPES", "FLOAT_QUANTUM", "MAX_ERROR", "blob_column", "compact_exact",
           "decode_image", "depth_encoding", "frame_scale", "image_format", "native_byte_order",
           "scaled_uint16"]

#: Rerun's ``ImageFormat.channel_datatype`` of each numpy dtype it can store.
CHANNEL_DATATYPES: dict[np.dtype, rr.encodings.ChannelDatatype] = {
    np.dtype({"U": "uint", "I": "int", "F": "float"}[d.name[0]] + d.name[1:]): d
    for d in rr.encodings.ChannelDatatype
}
_DTYPE_OF_CODE = {d.value: dtype for dtype, d in CHANNEL_DATATYPES.items()}

#: Grid of the float cubes on disk, counts: the read-back error is then at most half of it,
#: 2**-11 = 4.9e-4 counts (goal: 1e-3). Rounding also zeroes the low mantissa bits, pure
#: arithmetic noise in a mean of integer frames, so the chunks compress better.
FLOAT_QUANTUM: float = 2.0**-10

#: Largest read-back error any encoding here accepts, counts (half of FLOAT_QUANTUM).
MAX_ERROR: float = FLOAT_QUANTUM / 2

# The Arrow type of Rerun's ImageBuffer component, from its public batch class.
_IMAGE_BUFFER_TYPE = rr.components.ImageBufferBatch([np.zeros(0, np.uint8)]).as_arrow_array().type


def native_byte_order(cube: np.ndarray) -> np.ndarray:
    """``cube`` in native byte order (FITS data are big-endian; Rerun takes native dtypes)."""
    cube = np.asarray(cube)
    return cube if cube.dtype in CHANNEL_DATATYPES else cube.astype(cube.dtype.newbyteorder("="))


def image_format(cube: np.ndarray, color_model: str | None = None) -> rr.components.ImageFormat:
    """The ``ImageFormat`` of one frame of a (C, H, W) cube of a dtype Rerun knows."""
    _, h, w = cube.shape
    return rr.components.ImageFormat(width=w, height=h, color_model=color_model,
                                     channel_datatype=CHANNEL_DATATYPES[cube.dtype])


def blob_column(cube: np.ndarray) -> pa.Array:
    """The frames of a cube as an Arrow list-of-bytes array (one cell per frame), no copy.

    ``rr.Image.columns(buffer=ndarray)`` copies the cube twice (``np.array``, ``flatten``);
    a ready Arrow array of the component's type is taken as it is.
    """
    cube = np.ascontiguousarray(cube)
    n = cube.shape[0]
    frame_bytes = cube[0].nbytes if n else 0
    offsets = pa.array(np.arange(n + 1, dtype=np.int32) * frame_bytes, type=pa.int32())
    inner = pa.array(cube.reshape(-1).view(np.uint8))
    return pa.ListArray.from_arrays(offsets, inner, type=_IMAGE_BUFFER_TYPE)


def decode_image(buffer: np.ndarray, fmt: dict[str, Any], meter: float | None = None, *,
                 as_float: bool) -> np.ndarray:
    """One image from its stored bytes, format and (DepthImage) meter.

    Parameters
    ----------
    buffer : ndarray of uint8
        The image's bytes.
    fmt : dict
        The ``ImageFormat`` as stored: ``width``, ``height``, ``channel_datatype`` (the
        enum's value).
    meter : float or None
        The DepthImage ``meter``; integer buffers are divided by it (None means 1).
    as_float : bool
        False: the stored dtype, bit-exact (a copy). True: float32, divided by ``meter``.

    Returns
    -------
    ndarray, shape (height, width)
    """
    dtype = _DTYPE_OF_CODE[int(fmt["channel_datatype"])]
    image = buffer.view(dtype).reshape(int(fmt["height"]), int(fmt["width"]))
    if not as_float:
        return image.copy()
    out = image.astype(np.float32)
    if meter is not None and image.dtype.kind in "iu" and float(meter) != 1.0:
        out /= np.float32(meter)  # exactly what scaled_uint16 checked
    return out


def depth_encoding(cube: np.ndarray, value_range: tuple[float, float],
                   scale: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """How to store a float cube as DepthImages: buffer, meters and colormap ranges.

    Scaled integers (:func:`scaled_uint16`) when ``scale`` is given and holds the cube, else
    :func:`compact_exact`. The colormap range is in stored units (the viewer shows
    ``value / meter`` on hover).

    Parameters
    ----------
    cube : ndarray, shape (C, H, W)
    value_range : (float, float)
        Colormap range in counts.
    scale : ndarray, shape (C,), optional
        Per-frame integer denominators (:func:`frame_scale`).

    Returns
    -------
    buffer : ndarray, shape (C, H, W)
        What to store (uint16, int16 or float32).
    meter : ndarray of float32, shape (C,), or None
        Per-frame meters; None for float buffers (the viewer then divides by nothing).
    ranges : ndarray of float64, shape (C, 2)
        Per-frame colormap ranges in stored units.
    """
    n = np.shape(cube)[0]
    lo, hi = value_range
    scaled = scaled_uint16(cube, scale) if scale is not None else None
    if scaled is not None:
        meter = np.asarray(scale, np.float32).reshape(-1)
        return scaled, meter, np.column_stack([lo * meter, hi * meter]).astype(np.float64)
    buf = compact_exact(np.asarray(cube))
    # Integer buffers need meter = 1: the viewer's default for them is 1000.
    meter = np.ones(n, np.float32) if buf.dtype.kind in "iu" else None
    return buf, meter, np.tile(np.asarray(value_range, np.float64), (n, 1))


def compact_exact(cube: np.ndarray, quantum: float | None = FLOAT_QUANTUM) -> np.ndarray:
    """The cube in the most compact form that keeps it within ``quantum / 2`` counts.

    Integer-valued cubes within the 16-bit range become int16/uint16 (exact, half the bytes;
    read back as float32). Other float cubes become float32 rounded to multiples of
    ``quantum`` when all values are below 2**13 counts (where such multiples are exact in
    float32), else plain float32. float16 is never used: its step exceeds 1e-3 counts above
    about 2 counts.

    Parameters
    ----------
    cube : ndarray
        Float (or integer) array.
    quantum : float or None
        Rounding grid for non-integer floats; None stores them untouched.

    Returns
    -------
    ndarray
        C-contiguous, int16, uint16 or float32.
    """
    cube = np.ascontiguousarray(cube)
    if cube.dtype.kind in "iu" and cube.dtype.itemsize <= 2:
        return cube
    lo, hi = (float(v) for v in (cube.min(), cube.max())) if cube.size else (0.0, 0.0)
    if _integer_valued(cube, lo, hi):
        return cube.astype(np.int16 if lo < 0 else np.uint16)
    if quantum is None or not max(abs(lo), abs(hi)) < 2.0**13:  # also False for NaN
        return cube.astype(np.float32, copy=False)
    # Three passes into a new array: the pipeline's own array is never modified.
    out = np.multiply(cube, np.float32(1.0 / quantum), dtype=np.float32)
    np.rint(out, out=out)
    np.multiply(out, np.float32(quantum), out=out)
    return out


def _integer_valued(cube: np.ndarray, lo: float, hi: float) -> bool:
    """Whether every value is an integer that fits int16 (lo < 0) or uint16 (lo >= 0).

    A sparse sample is tested first, so that the full comparison only runs on cubes likely
    to pass (a mean of frames never does).
    """
    info = np.iinfo(np.int16 if lo < 0 else np.uint16)
    if not (info.min <= lo and hi <= info.max):  # False for NaN
        return False
    sample = cube.reshape(-1)[::101]
    if not np.array_equal(sample, np.rint(sample)):
        return False
    return bool(np.array_equal(cube, np.rint(cube)))


def frame_scale(n_frames: int, n_s: Any, method: Any) -> np.ndarray | None:
    """The per-frame integer denominators of a fixed-noise mask, or None when unknown.

    Eq. 4 divides a sum of ``C_i`` integer frames by ``C_i``
    (:func:`giirs.noise.exclusion_counts`); Eq. 1 divides the sum of all C frames by C. So
    ``mask_i * C_i`` is an integer, and so is ``(raw_i - mask_i) * C_i`` (denoised,
    segmented) up to float32 rounding.

    Parameters
    ----------
    n_frames : int
    n_s : int or None
        Frame threshold N^s of the noise stage.
    method : str or None
        ``"eq4"`` or ``"eq1"`` (``PipelineConfig.noise_mask``).

    Returns
    -------
    ndarray of float32, shape (n_frames,), or None
    """
    from giirs.noise import exclusion_counts

    if method == "eq1":
        return np.full(n_frames, n_frames, np.float32)
    if method == "eq4" and n_s is not None:
        try:
            return exclusion_counts(int(n_frames), int(n_s)).astype(np.float32)
        except ValueError:
            return None
    return None


def scaled_uint16(cube: np.ndarray, scale: np.ndarray, tol: float = MAX_ERROR
                  ) -> np.ndarray | None:
    """``rint(cube_i * scale_i)`` as uint16 when that holds the cube within ``tol``, else None.

    The check decodes exactly as :func:`decode_image` does, ``float32(k) / float32(scale_i)``,
    so a returned cube reads back within ``tol`` (the Eq. 4 mask bit-exact). None when a
    value is negative, NaN, or beyond 65535 / scale_i, or when the cube is not such a ratio.

    Parameters
    ----------
    cube : ndarray, shape (C, H, W)
    scale : ndarray, shape (C,)
        Positive integers (as float32), one per frame.
    tol : float

    Returns
    -------
    ndarray of uint16 or None
    """
    cube = np.asarray(cube)
    scale = np.asarray(scale, np.float32).reshape(-1)
    if cube.ndim != 3 or scale.size != cube.shape[0] or cube.dtype.kind != "f":
        return None
    out = np.empty(cube.shape, np.uint16)
    # Frame by frame, so that every pass runs on one frame held in cache rather than
    # streaming the whole cube through memory once per pass. There is no range test: a
    # negative, NaN or too large value casts to some wrong uint16 (hence errstate), which
    # the comparison of the decoded frame with the cube then rejects.
    k = np.empty(cube.shape[1:], np.float32)
    with np.errstate(invalid="ignore", over="ignore"):
        for i, s in enumerate(scale):
            frame = cube[i]
            np.multiply(frame, s, out=k, casting="same_kind")
            np.rint(k, out=k)
            out[i] = k
            np.divide(out[i], s, out=k, dtype=np.float32)  # decode_image's arithmetic
            np.subtract(k, frame, out=k, casting="same_kind")
            if not max(-float(k.min()), float(k.max())) <= tol:  # False for NaN
                return None
    return out
