"""The rows of one entity of a recording, kept as Arrow arrays, and their cells decoded.

:class:`viz.readers.Recording` sorts every chunk it reads into one :class:`EntityRows` per
entity path; the functions here turn single Arrow cells into Python values and images (the
image bytes by :func:`viz.codecs.decode_image`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa

from viz.codecs import decode_image

__all__ = ["EntityRows", "decode", "first_value", "py"]

_CONTROL = "rerun.controls.RowId"
_TIMELINES = ("frame", "time", "step")


class EntityRows:
    """All rows of one entity, kept as the Arrow arrays of their chunks.

    Only small cells are turned into Python objects, and only when asked for; image buffers
    are viewed as numpy arrays without copying (never converted to Python lists).
    Rows keep their logging order, so "the last row at a frame" is the latest value, as in
    the viewer.
    """

    def __init__(self) -> None:
        self.static: dict[str, Any] = {}  # component -> last Arrow cell (a list scalar)
        self.chunks: list[tuple[dict[str, np.ndarray], dict[str, pa.Array]]] = []

    def add(self, batch: pa.RecordBatch, is_static: bool) -> None:
        """Append one chunk's record batch."""
        names = [n for n in batch.schema.names if n != _CONTROL]
        if is_static:
            # Static: only the latest value of each component survives (Rerun semantics).
            for name in names:
                col = batch.column(name)
                if len(col) and col[len(col) - 1].is_valid:
                    self.static[name] = col[len(col) - 1]
            return
        index = {t: _index_values(batch.column(t)) for t in _TIMELINES if t in names}
        comps = {n: batch.column(n) for n in names if n not in _TIMELINES}
        self.chunks.append((index, comps))

    def components(self) -> set[str]:
        """Names of all components, static or temporal."""
        out = set(self.static)
        for _, comps in self.chunks:
            out.update(comps)
        return out

    def cells(self, component: str) -> list[tuple[dict[str, Any], Any]]:
        """``(index values, Arrow cell)`` of every non-null row of ``component``, in order."""
        out = []
        for index, comps in self.chunks:
            col = comps.get(component)
            if col is None:
                continue
            for i in range(len(col)):
                cell = col[i]
                if cell.is_valid:
                    out.append(({t: v[i] for t, v in index.items()}, cell))
        return out

    def latest_per_frame(self, component: str) -> tuple[np.ndarray, list[Any]]:
        """Frame numbers (sorted) and the last logged Arrow cell of ``component`` at each."""
        last: dict[int, Any] = {}
        for index, cell in self.cells(component):
            if index.get("frame") is not None:
                last[int(index["frame"])] = cell
        frames = np.array(sorted(last), dtype=np.int64)
        return frames, [last[int(f)] for f in frames]

    def frame_times(self) -> dict[int, float]:
        """frame -> time (seconds) from the rows' own index columns."""
        out: dict[int, float] = {}
        for index, _ in self.chunks:
            if "frame" in index and "time" in index:
                out.update({int(f): float(t) for f, t in zip(index["frame"], index["time"],
                                                              strict=True)})
        return out


def _index_values(col: pa.Array) -> np.ndarray:
    """An index column as numpy: int64 sequences, or seconds (float) for durations."""
    if pa.types.is_duration(col.type):
        return col.cast(pa.int64()).to_numpy(zero_copy_only=False) / 1e9
    return col.to_numpy(zero_copy_only=False)


def py(cell: Any) -> Any:
    """A small Arrow cell as Python (component batches are lists)."""
    return cell.as_py() if hasattr(cell, "as_py") else cell


def _blob(cell: Any) -> np.ndarray:
    """The bytes of the first blob of an image-buffer cell, as a uint8 view (no copy)."""
    return cell.values[0].values.to_numpy(zero_copy_only=True)


def decode(buffer_cell: Any, format_cell: Any, as_float: bool,
           meter_cell: Any = None) -> np.ndarray:
    """One image from its Arrow ``buffer``, ``format`` and (DepthImage) ``meter`` cells."""
    meter = None if meter_cell is None else first_value(py(meter_cell))
    return decode_image(_blob(buffer_cell), first_value(py(format_cell)), meter, as_float=as_float)


def first_value(value: Any) -> Any:
    """The first element of a component batch (cells are lists), or the value itself."""
    if isinstance(value, (list, np.ndarray)):
        return value[0] if len(value) else None
    return value
