"""Headless readers of giirs recordings: numpy arrays and pandas tables back out of ``.rrd``.

Everything goes through Rerun's own reader, :class:`rerun.chunk.RrdReader`: its chunk stream
is decoded to Arrow record batches and turned into arrays here. This needs only pyarrow
(no datafusion), works on files without a footer, and keeps every row (a dataframe query
keeps one row per index value, which would merge log lines sharing a frame).

For many files, :func:`summarize` reads only the ``/summary`` subtree of each file: with a
footer, ``RrdReader.store()`` holds the chunk manifest and its filtered stream loads only the
matching chunks, never the images. ``engine="server"`` offers the alternative through
``rr.server.Server`` and its dataset query API (needs the optional ``datafusion`` package;
see ``docs/viz.md`` for measured timings of both).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa

from viz.coords import uv_to_xy

__all__ = ["Recording", "open_recording", "recording_paths", "summarize"]

_CONTROL = "rerun.controls.RowId"
_TIMELINES = ("frame", "time", "step")
_DTYPES = {"U8": np.uint8, "U16": np.uint16, "U32": np.uint32, "U64": np.uint64,
           "I8": np.int8, "I16": np.int16, "I32": np.int32, "I64": np.int64,
           "F16": np.float16, "F32": np.float32, "F64": np.float64}
# Rerun's ChannelDatatype enum values, as stored in ImageFormat.channel_datatype.
_CHANNEL_CODES = {6: "U8", 7: "I8", 8: "U16", 9: "I16", 10: "U32", 11: "I32", 12: "U64",
                  13: "I64", 33: "F16", 34: "F32", 35: "F64"}


def _entity(path: str) -> str:
    """Normalise an entity path to Rerun's form with a leading slash."""
    return "/" + str(path).strip("/")


class _Rows:
    """All rows of one entity, kept as the Arrow arrays of their chunks.

    Only small cells are turned into Python objects, and only when asked for; image buffers
    are viewed as numpy arrays without copying (``to_pylist`` of an image costs ~10 ms).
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


def _py(cell: Any) -> Any:
    """A small Arrow cell as Python (component batches are lists)."""
    return cell.as_py() if hasattr(cell, "as_py") else cell


def _blob(cell: Any) -> np.ndarray:
    """The bytes of the first blob of an image-buffer cell, as a uint8 view (no copy)."""
    return cell.values[0].values.to_numpy(zero_copy_only=True)


def _decode_image(buffer_cell: Any, format_cell: Any, as_float: bool,
                  meter_cell: Any = None) -> np.ndarray:
    """One image from its Arrow ``buffer`` and ``format`` cells (and DepthImage ``meter``).

    Integer DepthImages are divided by their ``meter`` in float32 (the recorder stores e.g. the
    Eq. 4 mask as the integer sums ``mask_i * C_i`` with ``meter = C_i``); no meter means 1.
    """
    fmt = _first(_py(format_cell))
    dtype = _DTYPES[_CHANNEL_CODES[int(fmt["channel_datatype"])]]
    image = _blob(buffer_cell).view(dtype).reshape(int(fmt["height"]), int(fmt["width"]))
    if not as_float:
        return image.copy()
    out = image.astype(np.float32)
    meter = None if meter_cell is None else _first(_py(meter_cell))
    if meter is not None and image.dtype.kind in "iu" and float(meter) != 1.0:
        out /= np.float32(meter)
    return out


def _first(value: Any) -> Any:
    """The first element of a component batch (cells are lists), or the value itself."""
    if isinstance(value, (list, np.ndarray)):
        return value[0] if len(value) else None
    return value


class Recording:
    """A giirs recording opened for reading (see :func:`open_recording`).

    Parameters
    ----------
    path : path-like
        A ``.rrd`` file (complete, or footerless after a crash: every whole chunk is read).
    contents : str or None
        Entity filter for the chunk stream (e.g. ``"/summary/**"``); None reads everything.

    Attributes
    ----------
    path : Path
    recording_id : str or None
        The recording id (giirs uses the sequence id).
    """

    def __init__(self, path: str | os.PathLike[str], contents: str | None = None) -> None:
        import warnings

        from rerun.chunk import RrdReader

        self.path = Path(path)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a footerless file warns; its chunks still load
            reader = RrdReader(self.path)
            try:
                # With a footer, the lazy store's manifest lets a filtered stream load only
                # the matching chunks (3 ms instead of 45 ms for /summary of a full file).
                stream = reader.store().stream()
            except RuntimeError:  # no footer (writer killed): decode the file front to back
                stream = reader.stream()
            if contents is not None:
                stream = stream.filter(content=contents)
            self._entities: dict[str, _Rows] = {}
            for chunk in stream:
                rows = self._entities.setdefault(chunk.entity_path, _Rows())
                rows.add(chunk.to_record_batch(), chunk.is_static)
            recs = reader.recordings()
        self.recording_id = recs[0].recording_id if recs else None

    # -- discovery ----------------------------------------------------------------------------
    def entities(self) -> list[str]:
        """Entity paths present in the recording, sorted."""
        return sorted(self._entities)

    def _rows(self, entity: str) -> _Rows:
        try:
            return self._entities[_entity(entity)]
        except KeyError:
            raise KeyError(f"{self.path}: no entity {_entity(entity)!r} (have: "
                           f"{', '.join(self.entities())})") from None

    # -- images -------------------------------------------------------------------------------
    def _image_component(self, rows: _Rows) -> tuple[str, bool]:
        """Archetype prefix (Image / DepthImage / SegmentationImage) and whether it is float."""
        keys = rows.components()
        for arch, as_float in (("Image", False), ("DepthImage", True),
                               ("SegmentationImage", False)):
            if f"{arch}:buffer" in keys:
                return arch, as_float
        raise KeyError(f"{self.path}: entity has no image buffer (components: {sorted(keys)})")

    def image(self, entity: str, frame: int | None = None) -> np.ndarray:
        """One image of ``entity``.

        Parameters
        ----------
        entity : str
            E.g. ``"frames/raw"`` or ``"fused"``.
        frame : int or None
            Frame index for per-frame entities; None for static ones (``fused``).

        Returns
        -------
        ndarray, shape (256, 330)
            ``Image`` entities in their logged dtype (raw frames bit-exact); ``DepthImage``
            entities (the float intermediates) as float32.
        """
        rows = self._rows(entity)
        arch, as_float = self._image_component(rows)
        buf, fmt, met = f"{arch}:buffer", f"{arch}:format", f"{arch}:meter"
        if frame is None:
            if buf not in rows.static:
                raise ValueError(f"{entity!r} is per frame: pass frame=")
            return _decode_image(rows.static[buf], rows.static[fmt], as_float,
                                 rows.static.get(met))
        frames, bufs = rows.latest_per_frame(buf)
        _, fmts = rows.latest_per_frame(fmt)
        hit = np.flatnonzero(frames == int(frame))
        if not hit.size:
            raise KeyError(f"{self.path}: {entity!r} has no frame {frame}")
        k = int(hit[0])
        return _decode_image(bufs[k], fmts[k], as_float, self._meters(rows, arch, frames)[k])

    def cube(self, entity: str) -> np.ndarray:
        """All frames of a per-frame image entity, stacked in frame order.

        Parameters
        ----------
        entity : str
            E.g. ``"frames/raw"``, ``"frames/noise_mask"``, ``"frames/segmented"``.

        Returns
        -------
        ndarray, shape (C, 256, 330)
            Same dtype rules as :meth:`image`.
        """
        rows = self._rows(entity)
        arch, as_float = self._image_component(rows)
        frames, bufs = rows.latest_per_frame(f"{arch}:buffer")
        _, fmts = rows.latest_per_frame(f"{arch}:format")
        meters = self._meters(rows, arch, frames)
        return np.stack([_decode_image(b, f, as_float, m)
                         for b, f, m in zip(bufs, fmts, meters, strict=True)])

    @staticmethod
    def _meters(rows: _Rows, arch: str, frames: np.ndarray) -> list[Any]:
        """The ``meter`` cell in force at each of ``frames`` (None where there is none)."""
        if arch != "DepthImage":
            return [None] * len(frames)
        have, cells = rows.latest_per_frame("DepthImage:meter")
        at = dict(zip(have.tolist(), cells, strict=True))
        static = rows.static.get("DepthImage:meter")
        return [at.get(int(f), static) for f in frames]

    # -- overlays and series ------------------------------------------------------------------
    def points(self, entity: str) -> pd.DataFrame:
        """Per-frame points of ``entity`` (e.g. ``"stars/0/com"``), one row per point.

        Returns
        -------
        DataFrame
            Columns ``frame``, ``time`` (seconds), ``x``, ``y`` (giirs convention), ``u``,
            ``v`` (as logged) and any per-point values (e.g. ``flux``); sorted by frame.
        """
        rows = self._rows(entity)
        frames, pos = rows.latest_per_frame("Points2D:positions")
        tmap = rows.frame_times()
        extra = sorted(c for c in rows.components() if ":" not in c and c not in rows.static)
        vals = {c: dict(zip(*rows.latest_per_frame(c), strict=True)) for c in extra}
        records = []
        for f, cell in zip(frames, pos, strict=True):
            extras = {c: _py(vals[c].get(int(f))) for c in extra}
            for k, (u, v) in enumerate(_py(cell)):
                x, y = uv_to_xy([u, v])
                rec = {"frame": int(f), "time": tmap.get(int(f), math.nan), "x": float(x),
                       "y": float(y), "u": u, "v": v}
                for c, cv in extras.items():
                    rec[c] = cv[k] if isinstance(cv, list) and k < len(cv) else math.nan
                records.append(rec)
        return pd.DataFrame.from_records(
            records, columns=["frame", "time", "x", "y", "u", "v", *extra])

    def lines(self, entity: str) -> list[np.ndarray]:
        """The line strips of a static entity (``stars/<k>/line``, ``fused/candidates``).

        Returns
        -------
        list of ndarray, shape (n_i, 2)
            Each strip's vertices as giirs ``[x, y]``.
        """
        rows = self._rows(entity)
        strips = _py(rows.static.get("LineStrips2D:strips")) or []
        return [np.stack(uv_to_xy(np.asarray(s, float)), axis=-1) for s in strips]

    def scalars(self, entity: str) -> pd.Series:
        """A per-frame scalar series (e.g. ``"stars/0/residual/x"``), indexed by frame.

        Returns
        -------
        Series
            float64, index ``frame``, name = the entity path; the last value logged at a frame
            wins (the final fit's residuals when two fits were logged).
        """
        frames, vals = self._rows(entity).latest_per_frame("Scalars:scalars")
        return pd.Series([float(_first(_py(v))) for v in vals],
                         index=pd.Index(frames, name="frame"), name=_entity(entity), dtype=float)

    def values(self, entity: str) -> dict[str, Any]:
        """Static key-values of ``entity`` (AnyValues; single values unwrapped from lists).

        Returns
        -------
        dict
            E.g. ``values("summary/features")`` or ``values("fused/candidates")["score"]``.
        """
        out = {}
        for name, arrow_cell in self._rows(entity).static.items():
            if ":" in name:
                continue
            cell = _py(arrow_cell)
            out[name] = cell[0] if isinstance(cell, list) and len(cell) == 1 else cell
        return out

    # -- summary, log, properties -------------------------------------------------------------
    def result(self) -> dict[str, Any]:
        """The result record (``SequenceResult.to_dict()``), parsed from ``summary``."""
        return json.loads(self.values("summary")["record"])

    def features(self) -> dict[str, Any]:
        """Anomaly features stored at ``summary/features``."""
        return self.values("summary/features")

    def summary_markdown(self) -> str:
        """The markdown report shown in the viewer's summary panel."""
        return str(_first(_py(self._rows("summary").static["TextDocument:text"])))

    def log(self) -> pd.DataFrame:
        """The decision log, in the order it was written.

        Returns
        -------
        DataFrame
            Columns ``step``, ``frame``, ``level``, ``text``.
        """
        if _entity("log") not in self._entities:
            return pd.DataFrame(columns=["step", "frame", "level", "text"])
        rows = self._rows("log")
        text = rows.cells("TextLog:text")
        level = dict(enumerate(_first(_py(c)) for _, c in rows.cells("TextLog:level")))
        df = pd.DataFrame({
            "step": [int(i.get("step", -1)) for i, _ in text],
            "frame": [int(i.get("frame", -1)) for i, _ in text],
            "level": [level.get(k) for k in range(len(text))],
            "text": [_first(_py(c)) for _, c in text],
        })
        return df.sort_values("step", kind="stable").reset_index(drop=True)

    def properties(self) -> dict[str, Any]:
        """Recording properties: sequence id, LOS, DATE-OBS, config (parsed JSON), versions.

        Returns
        -------
        dict
            Keys of ``/__properties/sequence`` plus ``name`` (the recording name).
        """
        props = self.values("__properties/sequence") if "/__properties/sequence" in \
            self._entities else {}
        for key in ("config", "target_xy"):
            if isinstance(props.get(key), str):
                props[key] = json.loads(props[key])
        base = self._entities.get("/__properties")
        if base is not None and "RecordingInfo:name" in base.static:
            props["name"] = _first(_py(base.static["RecordingInfo:name"]))
        return props


def open_recording(path: str | os.PathLike[str]) -> Recording:
    """Open a giirs ``.rrd`` for headless reading.

    Parameters
    ----------
    path : path-like
        The recording (footerless files from a crash are read as far as they go).

    Returns
    -------
    Recording
        With ``image(entity, frame=None)``, ``cube(entity)``, ``points(entity)``,
        ``lines(entity)``, ``scalars(entity)``, ``values(entity)``, ``result()``,
        ``features()``, ``log()``, ``properties()``.

    Examples
    --------
    >>> rec = open_recording("out/sim-000.rrd")            # doctest: +SKIP
    >>> rec.cube("frames/raw").dtype                       # doctest: +SKIP
    dtype('uint16')
    """
    return Recording(path)


def recording_paths(paths_or_folder: str | os.PathLike[str] | Iterable[Any]) -> list[Path]:
    """The ``.rrd`` files named or found in a folder (sorted), never a writer's temporary.

    Parameters
    ----------
    paths_or_folder : path-like or iterable of path-like
        A folder (searched non-recursively), one file, or several of either.

    Returns
    -------
    list of Path
    """
    items = [paths_or_folder] if isinstance(paths_or_folder, (str, os.PathLike)) else \
        list(paths_or_folder)
    out: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            out.extend(sorted(q for q in p.glob("*.rrd") if q.is_file()))
        elif p.name.endswith(".rrd"):
            out.append(p)
    return out


#: Columns of :func:`summarize`, in order (features may add more after these).
SUMMARY_COLUMNS = ["sequence", "status", "reason", "target", "n_stars", "catalog_id", "x0",
                   "y0", "t_ref", "residual_rms", "background", "saturated_fraction",
                   "n_segmented", "n_candidates", "n_rejected_near_target", "anomalous",
                   "anomalies", "recorded", "path"]


def _summary_row(summary: dict[str, Any], features: dict[str, Any], path: Path) -> dict[str, Any]:
    """One :func:`summarize` row from the ``summary`` and ``summary/features`` key-values."""
    record = json.loads(summary.get("record") or "{}")
    stars = record.get("stars") or []
    target = record.get("target")
    tstar = stars[target] if target is not None and 0 <= target < len(stars) else {}
    fit = tstar.get("fit") or {}
    row = {"sequence": summary.get("sequence"), "status": summary.get("status"),
           "reason": summary.get("reason"), "target": target, "n_stars": len(stars),
           "catalog_id": tstar.get("catalog_id"), "x0": fit.get("x0"), "y0": fit.get("y0"),
           "t_ref": fit.get("t_ref"), "path": str(path)}
    for key, value in features.items():
        if key != "policy":
            if isinstance(value, (list, tuple)):  # a component batch: one value, or none (NaN)
                value = value[0] if len(value) else math.nan
            row[key] = value
    return row


def summarize(paths_or_folder: str | os.PathLike[str] | Iterable[Any], *,
              engine: str = "chunks") -> pd.DataFrame:
    """One row per recording: result summary plus stored anomaly features.

    Parameters
    ----------
    paths_or_folder : path-like or iterable
        Recordings, or folders of them (writers' temporaries are ignored).
    engine : {"chunks", "server"}
        ``"chunks"``: :class:`rerun.chunk.RrdReader` per file, reading only ``/summary/**``
        (no extra dependency). ``"server"``: one ``rr.server.Server`` on 127.0.0.1 over all
        files and a single dataset query (needs ``datafusion``).

    Returns
    -------
    DataFrame
        Columns :data:`SUMMARY_COLUMNS` (feature columns may be NaN for recordings made
        without them), sorted by ``sequence``.
    """
    paths = recording_paths(paths_or_folder)
    if engine == "server":
        rows = _summarize_server(paths)
    elif engine == "chunks":
        rows = []
        for p in paths:
            rec = Recording(p, contents="/summary/**")
            rows.append(_summary_row(rec.values("summary"), rec.features()
                                     if "/summary/features" in rec._entities else {}, p))
    else:
        raise ValueError(f"engine must be 'chunks' or 'server', got {engine!r}")
    df = pd.DataFrame.from_records(rows)
    cols = SUMMARY_COLUMNS + [c for c in df.columns if c not in SUMMARY_COLUMNS]
    df = df.reindex(columns=cols)
    return df.sort_values("sequence", kind="stable").reset_index(drop=True)


def _summarize_server(paths: list[Path]) -> list[dict[str, Any]]:
    """Summary rows through ``rr.server.Server`` + a static dataset query (one per segment)."""
    import rerun as rr

    if not paths:
        return []
    with rr.server.Server(host="127.0.0.1", datasets={"giirs": [str(p) for p in paths]}) as srv:
        ds = srv.client().get_dataset("giirs")
        df = ds.filter_contents(["/summary", "/summary/features"]).reader(index=None).to_pandas()
    by_id = {p: p for p in paths}
    rows = []
    for _, r in df.iterrows():
        summary = {c.split(":", 1)[1]: _first(v) for c, v in r.items()
                   if c.startswith("/summary:") and ":" not in c.split(":", 1)[1]}
        features = {c.split(":", 1)[1]: _first(v) for c, v in r.items()
                    if c.startswith("/summary/features:")}
        seg = r.get("rerun_segment_id")
        path = next((p for p in by_id if p.stem == seg), Path(str(seg)))
        rows.append(_summary_row(summary, features, path))
    return rows
