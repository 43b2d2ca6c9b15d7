"""Headless reading of one giirs recording: numpy arrays and pandas tables back out of a ``.rrd``.

Everything goes through Rerun's own reader, :class:`rerun.chunk.RrdReader`: its chunk stream
is decoded to Arrow record batches, kept per entity (:class:`viz.rows.EntityRows`) and turned
into arrays and tables here. This needs only pyarrow (no datafusion) and keeps every row
(a dataframe query keeps one row per index value, which would merge log lines sharing a
frame). With a footer, the reader's chunk manifest lets a filtered read (``contents=``) load
only the matching chunks, never the images.

Damaged files are read as far as they go:

- **footerless** (its writer was killed between two messages): every chunk is read, front
  to back;
- **cut mid-message** (a copy cut short, a full disk, a writer killed inside a write):
  ``RrdReader`` refuses the whole file, so the complete messages are first copied out with
  Rerun's own repair tool, ``rerun rrd merge --continue-on-error`` (the binary that ships
  with rerun-sdk), into a temporary file that is read instead. The recording then has
  ``salvaged = True`` and a :class:`RuntimeWarning` says what happened; whatever was after
  the cut is missing.

Many recordings at once: :func:`viz.summary_table.summarize`.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from viz.coords import uv_to_xy
from viz.rows import EntityRows, decode, first_value, py

__all__ = ["Recording", "open_recording"]

#: Size of an RRD file with no message (file header and an empty footer), bytes: what
#: ``rerun rrd merge`` writes when it finds nothing to keep.
_EMPTY_RRD_BYTES = 60


def _entity(path: str) -> str:
    """Normalise an entity path to Rerun's form with a leading slash."""
    return "/" + str(path).strip("/")


def _salvage(path: Path, folder: Path, error: Exception) -> Path:
    """Copy the complete messages of a file cut mid-message into ``folder``; return the copy.

    Raises
    ------
    ValueError
        When nothing could be salvaged (not an RRD file, or cut inside its header).
    """
    from viz.view import rerun_binary

    copy = folder / "salvaged.rrd"
    proc = subprocess.run([rerun_binary(), "rrd", "merge", "--continue-on-error", str(path),
                           "-o", str(copy)], stdin=subprocess.DEVNULL, capture_output=True,
                          check=False)
    # An empty result is an RRD header alone: nothing before the cut was a whole message.
    if proc.returncode != 0 or not copy.is_file() or copy.stat().st_size <= _EMPTY_RRD_BYTES:
        raise ValueError(f"{path}: not a readable Rerun recording ({error})") from error
    return copy


class Recording:
    """A giirs recording opened for reading (see :func:`open_recording`).

    Parameters
    ----------
    path : path-like
        A ``.rrd`` file: complete, footerless or cut mid-message (see the module docstring).
    contents : str or None
        Entity filter for the chunk stream (e.g. ``"/summary/**"``); None reads everything.

    Attributes
    ----------
    path : Path
    recording_id : str or None
        The recording id (giirs uses the sequence id).
    salvaged : bool
        True when the file was cut mid-message and only the messages before the cut were read.

    Raises
    ------
    ValueError
        For a missing file, or one that holds no readable message at all.
    """

    def __init__(self, path: str | os.PathLike[str], contents: str | None = None) -> None:
        self.path = Path(path)
        self.salvaged = False
        self._entities: dict[str, EntityRows] = {}
        try:
            self.recording_id = self._load(self.path, contents)
        except RuntimeError as exc:  # cut mid-message: RrdReader reads none of it
            with tempfile.TemporaryDirectory(prefix="giirs-salvage-") as tmp:
                copy = _salvage(self.path, Path(tmp), exc)
                self._entities = {}
                self.recording_id = self._load(copy, contents)
            self.salvaged = True
            warnings.warn(f"{self.path}: the file ends inside a message ({exc}); read the "
                          f"{len(self._entities)} entities written before it", RuntimeWarning,
                          stacklevel=2)

    def _load(self, path: Path, contents: str | None) -> str | None:
        """Read the chunks of ``path`` into ``self._entities``; return the recording id."""
        from rerun.chunk import RrdReader

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a footerless file warns; its chunks still load
            reader = RrdReader(path)
            try:
                # With a footer, the lazy store's manifest lets a filtered stream load only
                # the matching chunks.
                stream = reader.store().stream()
            except RuntimeError:  # no footer (writer killed): decode the file front to back
                stream = reader.stream()
            if contents is not None:
                stream = stream.filter(content=contents)
            for chunk in stream:
                rows = self._entities.setdefault(chunk.entity_path, EntityRows())
                rows.add(chunk.to_record_batch(), chunk.is_static)
            recs = reader.recordings()
        return recs[0].recording_id if recs else None

    # -- discovery ----------------------------------------------------------------------------
    def entities(self) -> list[str]:
        """Entity paths present in the recording, sorted."""
        return sorted(self._entities)

    def _rows(self, entity: str) -> EntityRows:
        try:
            return self._entities[_entity(entity)]
        except KeyError:
            raise KeyError(f"{self.path}: no entity {_entity(entity)!r} (have: "
                           f"{', '.join(self.entities())})") from None

    # -- images -------------------------------------------------------------------------------
    def _image_component(self, rows: EntityRows) -> tuple[str, bool]:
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
            return decode(rows.static[buf], rows.static[fmt], as_float,
                                 rows.static.get(met))
        frames, bufs = rows.latest_per_frame(buf)
        _, fmts = rows.latest_per_frame(fmt)
        hit = np.flatnonzero(frames == int(frame))
        if not hit.size:
            raise KeyError(f"{self.path}: {entity!r} has no frame {frame}")
        k = int(hit[0])
        return decode(bufs[k], fmts[k], as_float, self._meters(rows, arch, frames)[k])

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
        return np.stack([decode(b, f, as_float, m)
                         for b, f, m in zip(bufs, fmts, meters, strict=True)])

    @staticmethod
    def _meters(rows: EntityRows, arch: str, frames: np.ndarray) -> list[Any]:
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
            extras = {c: py(vals[c].get(int(f))) for c in extra}
            for k, (u, v) in enumerate(py(cell)):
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
        strips = py(rows.static.get("LineStrips2D:strips")) or []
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
        return pd.Series([float(first_value(py(v))) for v in vals],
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
            cell = py(arrow_cell)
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
        return str(first_value(py(self._rows("summary").static["TextDocument:text"])))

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
        level = dict(enumerate(first_value(py(c)) for _, c in rows.cells("TextLog:level")))
        df = pd.DataFrame({
            "step": [int(i.get("step", -1)) for i, _ in text],
            "frame": [int(i.get("frame", -1)) for i, _ in text],
            "level": [level.get(k) for k in range(len(text))],
            "text": [first_value(py(c)) for _, c in text],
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
            props["name"] = first_value(py(base.static["RecordingInfo:name"]))
        return props


def open_recording(path: str | os.PathLike[str]) -> Recording:
    """Open a giirs ``.rrd`` for headless reading.

    Parameters
    ----------
    path : path-like
        The recording. A footerless file is read whole; a file cut mid-message is read up to
        the last complete message before the cut, with a :class:`RuntimeWarning` and
        ``salvaged = True`` (see :mod:`viz.readers`).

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


