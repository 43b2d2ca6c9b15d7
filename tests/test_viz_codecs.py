"""viz.codecs: every storage format of a cube reads back as the recorder promises."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from viz.codecs import (
    CHANNEL_DATATYPES,
    MAX_ERROR,
    blob_column,
    compact_exact,
    depth_encoding,
    frame_scale,
    image_format,
    scaled_uint16,
)
from viz.readers import open_recording


def _written(tmp_path: Path, entity: str, archetype: type, cube: np.ndarray,
             **columns: object) -> Path:
    """``cube`` sent as one column of ``archetype`` images, through a real file."""
    path = tmp_path / f"{entity}.rrd"
    rec = rr.RecordingStream("codec-test", recording_id=entity, send_properties=False)
    rec.save(path)
    fmt = [image_format(cube)] * cube.shape[0]
    rec.send_columns(entity, indexes=[rr.TimeColumn("frame", sequence=np.arange(cube.shape[0]))],
                     columns=archetype.columns(buffer=blob_column(cube), format=fmt, **columns))
    rec.flush()
    rec.disconnect()
    return path


@pytest.mark.parametrize("dtype", sorted(CHANNEL_DATATYPES, key=str))
def test_every_raw_dtype_reads_back_bit_exact(tmp_path: Path, dtype: np.dtype) -> None:
    rng = np.random.default_rng(7)
    if dtype.kind == "f":
        cube = rng.normal(0, 1e3, (3, 5, 7)).astype(dtype)
    else:
        info = np.iinfo(dtype)
        cube = rng.integers(info.min, info.max, (3, 5, 7), dtype=dtype, endpoint=True)
    back = open_recording(_written(tmp_path, "raw", rr.Image, cube)).cube("raw")
    assert back.dtype == dtype and np.array_equal(back, cube)


def test_depth_encodings_read_back_within_the_stated_error(tmp_path: Path) -> None:
    """Each branch of depth_encoding, written and read back by the real reader."""
    rng = np.random.default_rng(1)
    c = frame_scale(6, 2, "eq4")
    sums = rng.integers(0, 4000 * 4, (6, 8, 9)).astype(np.float32)
    ratio = sums / c[:, None, None]                        # an Eq. 4-like mask
    integers = rng.integers(-50, 50, (6, 8, 9)).astype(np.float32)
    noise = rng.normal(0, 30, (6, 8, 9)).astype(np.float32)
    cases = [(ratio, c, np.uint16, 0.0), (integers, None, np.int16, 0.0),
             (noise, None, np.float32, MAX_ERROR), (noise, c, np.float32, MAX_ERROR)]
    for k, (cube, scale, stored, err) in enumerate(cases):
        buf, meter, ranges = depth_encoding(cube, (-1.0, 2.0), scale)
        assert buf.dtype == stored
        assert ranges.shape == (6, 2)
        entity = f"case{k}"
        extra = {} if meter is None else {"meter": meter}
        back = open_recording(_written(tmp_path, entity, rr.DepthImage, buf, **extra)).cube(entity)
        assert back.dtype == np.float32
        assert np.max(np.abs(back - cube)) <= err, k
        if meter is not None and scale is not None:
            np.testing.assert_array_equal(ranges[:, 1], 2.0 * meter)


def test_compact_storage_is_exact_for_integer_valued_floats() -> None:
    ints = np.arange(-5, 5, dtype=np.float32).reshape(1, 2, 5)
    assert compact_exact(ints).dtype == np.int16
    frac = ints + np.float32(0.123456)
    out = compact_exact(frac)
    assert out.dtype == np.float32 and np.max(np.abs(out - frac)) <= 2.0**-11


def test_scaled_uint16_refuses_what_it_cannot_hold() -> None:
    c = np.array([18, 17], np.float32)
    sums = np.array([[[1, 2, 0]], [[3, 65535, 7]]], np.float32)
    cube = sums / c[:, None, None]
    out = scaled_uint16(cube, c)
    assert out is not None and np.array_equal(out, sums.astype(np.uint16))
    assert scaled_uint16(cube * 2, c) is None          # beyond 65535 / C_i
    assert scaled_uint16(-cube - 1, c) is None         # negative
    assert scaled_uint16(cube + 0.01, c) is None       # not a ratio with these C_i
    nan = cube.copy()
    nan[1, 0, 2] = np.nan
    assert scaled_uint16(nan, c) is None
    assert frame_scale(24, 5, "eq4").tolist()[:3] == [18.0, 17.0, 16.0]
    assert frame_scale(24, 5, "eq1").tolist() == [24.0] * 24
    assert frame_scale(24, 5, "other") is None and frame_scale(4, 5, "eq4") is None
