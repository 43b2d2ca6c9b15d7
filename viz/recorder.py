"""Rerun implementation of the giirs recorder hook (``giirs/recorder.py``).

One ``.rrd`` per sequence, written through an explicit :class:`rerun.RecordingStream` (never
the global one) under a temporary name and renamed into place once the file's footer is
written, so a crash never leaves a half-written ``<seqid>.rrd``.

Entity paths (see ``docs/viz.md``)::

    frames/raw              Image, the cube as read (dtype kept, uint16 usually)  per frame
    frames/noise_mask       DepthImage float32, fixed-noise mask (Eq. 4)           per frame
    frames/denoised         DepthImage float32 (Eq. 5)                             per frame
    frames/segmented        DepthImage float32 (Eq. 6), mostly zeros               per frame
    frames/thresholds       Scalars (Eq. 7)                                        per frame
    fused                   DepthImage float32 (Eq. 8)                             static
    fused/candidates        LineStrips2D, every scored line, label = score         static
    fused/trajectories      LineStrips2D, the accepted lines                       static
    stack                   DepthImage, stacked image of the co-moving detector    static
    stars/<k>/com           Points2D + AnyValues flux, centre of mass (Eq. 12)     per frame
    stars/<k>/fit           Points2D, final fit (the last "fit" stage, PSF if any) per frame
    stars/<k>/fit_<method>  Points2D, each fit method's own positions (lsf, psf)   per frame
    stars/<k>/line          LineStrips2D, final fitted trajectory                  static
    stars/<k>/residual/x|y  Scalars, COM minus final fit                           per frame
    identification          TextDocument + AnyValues of the "recognise" stage      static
    summary                 TextDocument (markdown) + AnyValues of the result      static
    summary/features        AnyValues, anomaly features used by the readers        static
    log                     TextLog, every decision (timelines step and frame=0)

Timelines: ``frame`` (sequence index) and ``time`` (seconds, a duration); the log also has
``step`` (message number) so that several decisions never share one index value.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun_bindings as rr_bindings
from rerun.chunk import Chunk, LazyChunkStream

from giirs.outputs import safe_name, temporary_path
from viz import features as feat
from viz.coords import xy_to_uv

__all__ = ["RerunRecorder", "POLICIES", "make_recorder", "tmp_path_for", "final_path_for"]

#: Application id of every recording (and of its blueprint).
APPLICATION_ID = "giirs"

#: Recording policies understood by :func:`make_recorder`.
POLICIES: tuple[str, ...] = ("full", "failures", "summary", "off")

_STAR_COLORS = [(255, 80, 80), (80, 200, 255), (120, 255, 120), (255, 200, 60), (220, 120, 255)]
_RAW_FORMAT_DTYPES = {np.dtype(np.uint8): "U8", np.dtype(np.uint16): "U16",
                      np.dtype(np.uint32): "U32", np.dtype(np.int16): "I16",
                      np.dtype(np.int32): "I32", np.dtype(np.float32): "F32",
                      np.dtype(np.float64): "F64", np.dtype(np.int8): "I8",
                      np.dtype(np.uint64): "U64", np.dtype(np.int64): "I64",
                      np.dtype(np.float16): "F16"}


def final_path_for(out_dir: str | os.PathLike[str], seq_id: str) -> Path:
    """Path of the finished recording of ``seq_id``: ``<out_dir>/<seq_id>.rrd``.

    Parameters
    ----------
    out_dir : path-like
        Folder of the recordings.
    seq_id : str
        Sequence identifier.

    Returns
    -------
    Path
        The id is made one safe path component first (:func:`giirs.outputs.safe_name`).
    """
    return Path(out_dir) / f"{safe_name(seq_id)}.rrd"


def tmp_path_for(out_dir: str | os.PathLike[str], seq_id: str) -> Path:
    """Where a recording is written before it is complete (a new name at every call).

    Parameters
    ----------
    out_dir : path-like
        Folder of the recordings (the temporary file lives there too, so that the final
        ``os.replace`` is an atomic rename on one file system).
    seq_id : str
        Sequence identifier.

    Returns
    -------
    Path
        ``.<seq_id>.rrd.<host>-<pid>-<token>.tmp`` (:func:`giirs.outputs.temporary_path`):
        hidden, skipped by the readers, unique to its writer, so that two workers given the
        same sequence never write into one file.
    """
    return temporary_path(final_path_for(out_dir, seq_id))


def _jsonable(value: Any) -> Any:
    """A JSON-safe copy of ``value`` (dataclasses, numpy, paths; NaN/inf to None)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _jsonable(dataclasses.asdict(value))
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return _jsonable(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if value is None or isinstance(value, (str, int, float, bool)):
        return value
    return str(value)


def to_json(value: Any) -> str:
    """Compact, key-sorted JSON of ``value`` after :func:`_jsonable`.

    Parameters
    ----------
    value : Any
        Anything; unknown objects are stringified.

    Returns
    -------
    str
    """
    try:  # plain JSON values (most are) need no walk, and encode the same either way
        return json.dumps(value, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError):
        return json.dumps(_jsonable(value), sort_keys=True, allow_nan=False)


def _result_dict(result: Any) -> dict[str, Any]:
    """The result record as a dict, whatever the pipeline handed to ``end``."""
    if result is None:
        return {"sequence": None, "status": "error", "reason": "end() called without a result",
                "target": None, "stars": []}
    if hasattr(result, "to_dict"):
        return result.to_dict()
    return dict(result)


class _Writer:
    """Writes pipeline stages into one open :class:`rerun.RecordingStream`.

    Parameters
    ----------
    rec : rerun.RecordingStream
        The stream, already connected to its file sink.
    times : ndarray, shape (C,)
        Frame times in seconds (the ``time`` timeline).
    path : Path
        The temporary file the stream writes (renamed into place when complete).
    """

    def __init__(self, rec: rr.RecordingStream, times: np.ndarray, path: Path) -> None:
        self.rec = rec
        self.path = path
        self.times = np.asarray(times, dtype=float)
        self.n_log = 0
        self.fit_count: dict[int, int] = {}
        #: Per-frame integer denominators of the noise stage (C_i of Eq. 4), or None.
        self.scale: np.ndarray | None = None

    # -- helpers ------------------------------------------------------------------------------
    def _indexes(self, frames: np.ndarray | None = None) -> list[rr.TimeColumn]:
        """Index columns ``frame`` and ``time`` for the given frame numbers (all by default)."""
        idx = np.arange(self.times.size) if frames is None else np.asarray(frames)
        return [rr.TimeColumn("frame", sequence=idx),
                rr.TimeColumn("time", duration=self.times[idx])]

    def cube_image(self, entity: str, cube: np.ndarray) -> None:
        """Send a whole cube as an ``Image`` column in one call (much cheaper than C logs)."""
        cube = np.ascontiguousarray(cube)
        n, h, w = cube.shape
        fmt = rr.components.ImageFormat(width=w, height=h, color_model="L",
                                        channel_datatype=_RAW_FORMAT_DTYPES[cube.dtype])
        self.rec.send_columns(entity, indexes=self._indexes(),
                              columns=rr.Image.columns(buffer=_blob_column(cube),
                                                       format=[fmt] * n))

    def cube_depth(self, entity: str, cube: np.ndarray, value_range: tuple[float, float],
                   colormap: str = "Viridis", scale: np.ndarray | None = None) -> None:
        """Send a float cube as a ``DepthImage`` column with a fixed colormap and range.

        A DepthImage, not an Image, because the viewer auto-stretches Images to their min..max
        and one hot pixel then hides the faint structure an analyst is looking for.

        Storage: with ``scale`` (one positive integer per frame, e.g. the C_i of Eq. 4), the
        cube goes as uint16 ``rint(cube * scale_i)`` with ``meter = scale_i`` when that is
        within 2**-11 counts of the cube everywhere (:func:`scaled_uint16`): the Eq. 4 mask
        is exactly such a ratio of integer sums, and so are the denoised and segmented
        frames to float32 rounding. Half the bytes of float32, and mostly incompressible
        integers, which Rerun's LZ4 passes ~5x faster than float32 noise. Otherwise the most
        compact dtype that holds it within 2**-11 counts (:func:`compact_exact`). The reader
        divides integer depth buffers by their ``meter`` (the viewer shows ``value / meter``
        on hover), and the colormap range is scaled with it.
        """
        n, h, w = cube.shape
        enc = scaled_uint16(cube, scale) if scale is not None else None
        if enc is not None:
            buf = enc
            meter = np.asarray(scale, np.float32).reshape(-1)
            lo, hi = value_range
            ranges = np.column_stack([lo * meter, hi * meter]).astype(np.float64)
        else:
            buf = compact_exact(np.asarray(cube))
            # Integer buffers need meter = 1: the viewer's default for them is 1000.
            meter = np.ones(n, np.float32) if buf.dtype.kind in "iu" else None
            ranges = np.tile(np.asarray(value_range, np.float64), (n, 1))
        fmt = rr.components.ImageFormat(width=w, height=h,
                                        channel_datatype=_RAW_FORMAT_DTYPES[buf.dtype])
        self.rec.send_columns(
            entity, indexes=self._indexes(),
            columns=rr.DepthImage.columns(buffer=_blob_column(buf), format=[fmt] * n,
                                          meter=meter, colormap=[colormap] * n,
                                          depth_range=ranges))

    def scalars(self, entity: str, values: np.ndarray) -> None:
        """Send one scalar per frame (NaN frames left out, so the plot shows gaps)."""
        values = np.asarray(values, dtype=float)
        keep = np.flatnonzero(np.isfinite(values))
        if keep.size:
            self.rec.send_columns(entity, indexes=self._indexes(keep),
                                  columns=rr.Scalars.columns(scalars=values[keep]))

    def points(self, entity: str, x: np.ndarray, y: np.ndarray, color: tuple[int, int, int],
               radius: float, **values: Any) -> None:
        """Send one point per frame at giirs position (x, y) (NaN frames left out).

        ``values`` are per-frame arrays stored beside each point as AnyValues (e.g. flux).
        """
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        keep = np.flatnonzero(np.isfinite(x) & np.isfinite(y))
        if not keep.size:
            return
        cols = rr.Points2D.columns(positions=xy_to_uv(x[keep], y[keep]),
                                   colors=[color] * keep.size, radii=[radius] * keep.size)
        if values:
            cols = [*cols, *rr.AnyValues.columns(
                **{k: np.asarray(v, float)[keep] for k, v in values.items()})]
        self.rec.send_columns(entity, indexes=self._indexes(keep), columns=cols)

    # -- stages --------------------------------------------------------------------------------
    def raw(self, frames: np.ndarray, **_: Any) -> None:
        """Stage ``raw``: the cube as read, lossless, its own dtype."""
        frames = np.asarray(frames)
        if frames.dtype not in _RAW_FORMAT_DTYPES:  # e.g. big-endian from FITS
            frames = frames.astype(frames.dtype.newbyteorder("="))
        self.cube_image("frames/raw", frames)

    def noise(self, mask: np.ndarray | None = None, denoised: np.ndarray | None = None,
              **extra: Any) -> None:
        """Stage ``noise``: fixed-noise mask and denoised cube, each with a robust range."""
        cube = mask if mask is not None else denoised
        if cube is not None:
            self.scale = frame_scale(np.shape(cube)[0], extra.get("n_s"), extra.get("method"))
        if mask is not None:
            self.cube_depth("frames/noise_mask", mask, feat.robust_range(mask, 0.5, 99.5),
                            scale=self.scale)
        if denoised is not None:
            self.cube_depth("frames/denoised", denoised, feat.robust_range(denoised, 1, 99.99),
                            colormap="Inferno", scale=self.scale)
        info = {k: extra[k] for k in ("n_s", "method") if k in extra}
        if info:
            self.rec.log("frames/noise_mask/info", rr.AnyValues(**_jsonable(info)), static=True)

    def segment(self, segmented: np.ndarray | None = None, thresholds: Any = None,
                **_: Any) -> None:
        """Stage ``segment``: the segmented cube (mostly zeros, compresses well) and Eq. 7."""
        if segmented is not None:
            hi = float(np.max(segmented)) if np.size(segmented) else 1.0
            scale = self.scale if self.scale is not None and \
                self.scale.size == np.shape(segmented)[0] else None
            self.cube_depth("frames/segmented", segmented, (0.0, max(hi, 1.0)),
                            colormap="Inferno", scale=scale)
        if thresholds is not None:
            self.scalars("frames/thresholds", thresholds)

    def fusion(self, fused: np.ndarray, **_: Any) -> None:
        """Stage ``fusion``: the Eq. 8 image, static (one per sequence, on its own path)."""
        fused = compact_exact(np.asarray(fused))
        self.rec.log("fused", rr.DepthImage(fused, colormap="Inferno",
                                            depth_range=feat.robust_range(fused, 1, 99.99)),
                     static=True)

    def detect(self, candidates: Iterable[Any] = (), **extra: Any) -> None:
        """Stage ``detect``: every candidate line labelled by its score, accepted ones apart."""
        cands = list(candidates)
        if cands:
            strips = [xy_to_uv([c.x0, c.x1], [c.y0, c.y1]) for c in cands]
            labels = [f"{float(c.score):.3g}" for c in cands]  # reasons: AnyValues, log
            colors = [(60, 255, 60) if c.accepted else (150, 150, 150) for c in cands]
            self.rec.log("fused/candidates",
                         rr.LineStrips2D(strips, labels=labels, colors=colors, radii=0.3),
                         rr.AnyValues(**_candidate_columns(cands)), static=True)
            acc = [s for s, c in zip(strips, cands, strict=True) if c.accepted]
            if acc:
                self.rec.log("fused/trajectories",
                             rr.LineStrips2D(acc, colors=(60, 255, 60), radii=0.8), static=True)
        info = {k: extra[k] for k in ("expected_length", "expected_velocity") if k in extra}
        if info:
            self.rec.log("fused/candidates/info", rr.AnyValues(**_jsonable(info)), static=True)

    def centroid(self, star: int, x_com: Any, y_com: Any, flux: Any = None,
                 **_: Any) -> None:
        """Stage ``centroid``: per-frame centre of mass of one star (and its flux)."""
        color = _STAR_COLORS[int(star) % len(_STAR_COLORS)]
        extra = {} if flux is None else {"flux": flux}
        self.points(f"stars/{star}/com", x_com, y_com, color, 0.5, **extra)

    def fit(self, star: int, x_fit: Any, y_fit: Any, residual_x: Any = None,
            residual_y: Any = None, method: str = "fit", **params: Any) -> None:
        """Stage ``fit``: the last call per star is the final fit (``stars/<k>/fit``).

        Each method also keeps its own positions at ``stars/<k>/fit_<method>``; the final
        path, the line and the residuals are simply re-logged by a later fit (a static line
        is replaced, temporal rows at the same frame are superseded in the viewer).
        """
        star = int(star)
        self.fit_count[star] = self.fit_count.get(star, 0) + 1
        color = _STAR_COLORS[star % len(_STAR_COLORS)]
        self.points(f"stars/{star}/fit_{method}", x_fit, y_fit, (255, 255, 255), 0.25)
        self.points(f"stars/{star}/fit", x_fit, y_fit, (255, 255, 255), 0.35)
        if residual_x is not None:
            self.scalars(f"stars/{star}/residual/x", residual_x)
        if residual_y is not None:
            self.scalars(f"stars/{star}/residual/y", residual_y)
        xf, yf = np.asarray(x_fit, float), np.asarray(y_fit, float)
        ok = np.isfinite(xf) & np.isfinite(yf)
        if ok.sum() >= 2:
            first, last = np.flatnonzero(ok)[[0, -1]]
            line = xy_to_uv(xf[[first, last]], yf[[first, last]])
            fitp = {k: params[k] for k in ("x0", "vx", "y0", "vy", "t_ref") if k in params}
            self.rec.log(f"stars/{star}/line",
                         rr.LineStrips2D([line], colors=color, radii=0.25),
                         rr.AnyValues(method=method, fit=to_json(fitp)), static=True)

    def stack(self, stack: np.ndarray | None = None, **_: Any) -> None:
        """Stage ``stack`` (the co-moving detector's stacked image), static, if 2-D."""
        if stack is not None and np.ndim(stack) == 2:
            img = compact_exact(np.asarray(stack))
            self.rec.log("stack", rr.DepthImage(img, colormap="Inferno",
                                                depth_range=feat.robust_range(img, 1, 99.99)),
                         static=True)

    def recognise(self, identifications: Any = (), reason: str = "", **_: Any) -> None:
        """Stage ``recognise``: identifications as markdown and JSON (static, own path)."""
        ids = _jsonable(list(identifications))
        lines = ["# Identification", "", f"reason: {reason or '-'}", ""]
        lines += [f"- {json.dumps(i)}" for i in ids]
        self.rec.log("identification",
                     rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN),
                     rr.AnyValues(identifications=json.dumps(ids), reason=str(reason)),
                     static=True)

    def stage(self, name: str, payload: dict[str, Any]) -> None:
        """Dispatch a stage to its method; unknown stages are ignored (contract)."""
        method: Callable[..., None] | None = getattr(self, name, None) if name in _STAGES else None
        if method is not None:
            method(**payload)

    def log(self, message: str, level: str) -> None:
        """One decision, as a TextLog row on ``step`` (its number) and ``frame`` 0."""
        self.logs([(str(message), str(level))])

    def logs(self, messages: list[tuple[str, str]]) -> None:
        """Decisions as TextLog rows, numbered on from those already sent (:func:`log_chunk`)."""
        chunk = log_chunk(messages, self.n_log)
        if chunk is not None:
            rr.send_chunks(chunk, recording=self.rec)
            self.n_log += len(messages)

    def summary(self, record: dict[str, Any], features: dict[str, Any], policy: str) -> None:
        """The result record (markdown + key-values) and the anomaly features, all static."""
        rr.send_chunks(summary_chunks(record, features, policy), recording=self.rec)


#: Arrow types of the key-value components, as ``rr.AnyValues`` infers them.
_VALUE_TYPES = {bool: pa.list_(pa.bool_()), int: pa.list_(pa.int64()),
                float: pa.list_(pa.float64()), str: pa.list_(pa.string())}
_TEXT = pa.list_(pa.string())
_INT64 = pa.int64()


def _static_chunk(entity: str, values: dict[str, Any],
                  components: dict[Any, pa.Array] | None = None) -> Chunk:
    """One static row at ``entity``: key-values stored as ``rr.AnyValues`` stores them.

    Built straight from Arrow arrays (~7 µs a value, against ~15-20 µs through ``AnyValues``,
    whose per-value type sniffing was a third of a summary-only recording). Every key becomes
    a component named after it holding a one-element batch, with the Arrow type ``AnyValues``
    would give it; None values are left out, as ``AnyValues`` leaves them out. Unlike
    ``AnyValues``, an empty string is kept.

    Parameters
    ----------
    entity : str
        Entity path.
    values : dict
        Keys to scalars (bool, int, float, str) or None; anything else is stored as JSON.
    components : dict, optional
        Further ready columns (descriptor to a one-row Arrow list array).

    Returns
    -------
    rerun.chunk.Chunk
    """
    columns = dict(components or {})
    for key, value in values.items():
        if value is None:
            continue
        if isinstance(value, np.generic):
            value = value.item()
        arrow_type = _VALUE_TYPES.get(type(value))
        if arrow_type is None:
            value, arrow_type = to_json(value), _TEXT
        columns[rr_bindings.ComponentDescriptor(key)] = pa.array([[value]], arrow_type)
    return Chunk(rr_bindings.ChunkInternal.from_columns(entity, {}, columns))


def _text_column(text: str) -> pa.Array:
    return pa.array([[text]], _TEXT)


def property_chunks(seq_id: str, properties: dict[str, Any]) -> list[Chunk]:
    """The recording name and the ``sequence`` properties, as Rerun's own calls store them.

    ``rec.send_recording_name(seq_id)`` and ``rec.send_property("sequence", AnyValues(...))``
    write the same components (``property:RecordingInfo:name``, ``property:sequence:<key>``).

    Parameters
    ----------
    seq_id : str
    properties : dict
        :func:`sequence_properties`.

    Returns
    -------
    list of rerun.chunk.Chunk
    """
    name = {rr.archetypes.RecordingInfo.descriptor_name(): _text_column(seq_id)}
    return [_static_chunk("/__properties", {}, name),
            _static_chunk(rr_bindings.new_property_entity_path(["sequence"]), properties)]


def log_chunk(messages: list[tuple[str, str]], first_step: int = 0) -> Chunk | None:
    """The ``log`` TextLog rows of buffered decisions: timelines ``step`` and ``frame`` = 0.

    Parameters
    ----------
    messages : list of (message, level)
    first_step : int
        ``step`` of the first message (the number already logged).

    Returns
    -------
    rerun.chunk.Chunk or None
        None for no message.
    """
    n = len(messages)
    if not n:
        return None
    timelines = {"step": pa.array(np.arange(first_step, first_step + n), _INT64),
                 "frame": pa.array(np.zeros(n, np.int64), _INT64)}
    columns = {
        rr.TextLog.descriptor_text(): pa.array([[m] for m, _ in messages], _TEXT),
        rr.TextLog.descriptor_level(): pa.array([[lvl.upper()] for _, lvl in messages], _TEXT),
    }
    return Chunk(rr_bindings.ChunkInternal.from_columns("log", timelines, columns))


def summary_chunks(record: dict[str, Any], features: dict[str, Any], policy: str
                   ) -> list[Chunk]:
    """``summary`` (markdown report + key-values of the record) and ``summary/features``.

    Parameters
    ----------
    record : dict
        ``SequenceResult.to_dict()``.
    features : dict
        Anomaly features.
    policy : str
        The recorder's policy, stored beside the features.

    Returns
    -------
    list of rerun.chunk.Chunk
        Two static chunks.
    """
    values = summary_values(record)
    document = {
        rr.TextDocument.descriptor_text(): _text_column(
            summary_markdown(record, features, values)),
        rr.TextDocument.descriptor_media_type(): _text_column(str(rr.MediaType.MARKDOWN)),
    }
    return [_static_chunk("summary", values, document),
            _static_chunk("summary/features", _jsonable({**features, "policy": policy}))]


def _save_with_blueprint(rec: rr.RecordingStream, path: Path, blueprint: Any) -> None:
    """``rec.save(path, default_blueprint=blueprint)``, without leaking the blueprint stream.

    ``save`` logs the blueprint into a temporary blueprint stream whose memory sink is handed
    to the file sink, and never disconnects it: its two native threads then outlive it
    (:func:`_reap_streams` does not catch it). This does the same steps with the same Rerun
    calls (``rerun.blueprint.api.create_in_memory_blueprint``) and disconnects that stream
    once its messages are in the file sink. Falls back to ``save`` if those internals move.
    """
    try:
        from rerun.recording_stream import RecordingStream

        bp = blueprint.to_blueprint()
        stream = RecordingStream._from_native(rr_bindings.new_blueprint(
            application_id=APPLICATION_ID, make_default=False, make_thread_default=False,
            default_enabled=True))
        log_to_stream = bp._log_to_stream
    except (AttributeError, ImportError, TypeError):
        rec.save(path, default_blueprint=blueprint)
        return
    stream.set_time("blueprint", sequence=0)
    log_to_stream(stream)
    storage = stream.memory_recording().storage
    rr_bindings.save(path=str(path), default_blueprint=storage, recording=rec.to_native())
    stream.disconnect()


def _reap_streams() -> None:
    """Stop the threads of recording streams nobody references any more.

    A ``RecordingStream`` that was disconnected and dropped keeps its two to four native
    threads (batcher, file sink) alive until this sweep, which ``rr.init`` also runs: without
    it a run over N sequences accumulates 2-4 N idle threads that wake every flush tick
    (200 threads after 50 full recordings made every later sequence ~10 ms slower on one
    core). Only orphaned streams are touched; live ones, such as the user's, are left alone.
    """
    reap = getattr(rr_bindings, "flush_and_cleanup_orphaned_recordings", None)
    if reap is not None:
        reap()


def _blob_column(cube: np.ndarray) -> pa.Array:
    """The frames of a C-contiguous cube as an Arrow list-of-bytes array, without copying.

    ``rr.Image.columns(buffer=ndarray)`` copies the cube twice (``np.array`` then
    ``flatten``); handing it a ready Arrow array of the component's type skips both.
    """
    cube = np.ascontiguousarray(cube)
    n = cube.shape[0]
    frame_bytes = cube[0].nbytes if n else 0
    offsets = pa.array(np.arange(n + 1, dtype=np.int32) * frame_bytes, type=pa.int32())
    inner = pa.array(cube.reshape(-1).view(np.uint8))
    return pa.ListArray.from_arrays(offsets, inner,
                                    type=rr.components.ImageBufferBatch._ARROW_DATATYPE)


#: Grid of the float cubes on disk, counts: 2**-10, so the read-back error is at most
#: 2**-11 = 4.9e-4 counts (goal: 1e-3). Rounding zeroes the low mantissa bits that are pure
#: arithmetic noise in a mean of integer frames, and the chunks then compress ~5 % better.
FLOAT_QUANTUM: float = 2.0**-10


def compact_exact(cube: np.ndarray, quantum: float | None = FLOAT_QUANTUM) -> np.ndarray:
    """The cube in the most compact form that keeps it within ``quantum / 2`` counts.

    Integer-valued cubes within the 16-bit range become int16/uint16 (exact, half the bytes
    and half the encoding time; read back as float32). Other float cubes become float32
    rounded to multiples of ``quantum`` when all values are below 2**13 counts (where such
    multiples are exact in float32), else plain float32. float16 is never used: it would
    miss the 1e-3-count goal above ~2 counts.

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


def frame_scale(n_frames: int, n_s: Any, method: Any) -> np.ndarray | None:
    """The per-frame integer denominators of a fixed-noise mask, or None when unknown.

    Eq. 4 divides a sum of ``C_i`` integer frames by ``C_i`` (:func:`giirs.noise.exclusion_counts`);
    Eq. 1 divides the sum of all C frames by C. So ``mask_i * C_i`` is an integer, and so is
    ``(raw_i - mask_i) * C_i`` (denoised, segmented) up to float32 rounding.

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


#: Largest read-back error :func:`scaled_uint16` accepts, counts (the float grid's too).
MAX_ERROR: float = 2.0**-11


def scaled_uint16(cube: np.ndarray, scale: np.ndarray, tol: float = MAX_ERROR
                  ) -> np.ndarray | None:
    """``rint(cube_i * scale_i)`` as uint16 when that holds the cube within ``tol``, else None.

    The check uses exactly what the reader computes, ``float32(k) / float32(scale_i)``, so a
    returned cube reads back within ``tol`` (the Eq. 4 mask reads back bit-exact). None when a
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
    # Frame by frame, so that every pass runs on ~340 kB held in cache: on whole cubes the
    # same passes cost ~3x more (each one streams 8 MB through memory). There is no range
    # test: a negative, NaN or too large value casts to some wrong uint16 (hence errstate),
    # which the final comparison of the decoded frame with the cube rejects.
    k = np.empty(cube.shape[1:], np.float32)
    with np.errstate(invalid="ignore", over="ignore"):
        for i, s in enumerate(scale):
            frame = cube[i]
            np.multiply(frame, s, out=k, casting="same_kind")
            np.rint(k, out=k)
            out[i] = k
            np.divide(out[i], s, out=k, dtype=np.float32)  # the reader's decoding
            np.subtract(k, frame, out=k, casting="same_kind")
            if not max(-float(k.min()), float(k.max())) <= tol:  # False for NaN
                return None
    return out


def _integer_valued(cube: np.ndarray, lo: float, hi: float) -> bool:
    """Whether every value is an integer that fits int16 (lo < 0) or uint16 (lo >= 0).

    A sparse sample is tested first, so the full comparison only runs on cubes that are
    likely integer-valued (a mean of frames never is, and pays ~0.1 ms instead of ~5 ms).
    """
    info = np.iinfo(np.int16 if lo < 0 else np.uint16)
    if not (info.min <= lo and hi <= info.max):  # False for NaN
        return False
    sample = cube.reshape(-1)[::101]
    if not np.array_equal(sample, np.rint(sample)):
        return False
    return bool(np.array_equal(cube, np.rint(cube)))


_STAGES = frozenset({"raw", "noise", "segment", "fusion", "stack", "detect", "centroid", "fit",
                     "recognise"})


def _candidate_columns(cands: list[Any]) -> dict[str, Any]:
    """Per-instance key-values of the candidate lines (one entry per line)."""
    return {
        "score": np.array([float(c.score) for c in cands]),
        "accepted": np.array([bool(c.accepted) for c in cands]),
        "reason": [str(getattr(c, "reason", "")) for c in cands],
        "support": np.array([int(getattr(c, "support", 0)) for c in cands], dtype=np.int64),
        "velocity": np.array([float(getattr(c, "velocity", np.nan)) for c in cands]),
    }


def summary_values(record: dict[str, Any]) -> dict[str, Any]:
    """Flat key-values of a result record; nested values JSON-encoded (AnyValues pitfall).

    Parameters
    ----------
    record : dict
        ``SequenceResult.to_dict()``.

    Returns
    -------
    dict
        ``sequence``, ``status``, ``reason``, ``target`` (-1 for none), ``identification``,
        ``centroid`` and ``navigation`` (JSON), ``n_stars`` and ``record`` (the whole record as
        JSON, which is what :meth:`viz.readers.Recording.result` parses).
    """
    stars = record.get("stars") or []
    target = record.get("target")
    tstar = stars[target] if target is not None and 0 <= target < len(stars) else None
    ident = [{"star": k, "catalog_id": s.get("catalog_id"), "magnitude": s.get("magnitude"),
              "confidence": s.get("confidence")} for k, s in enumerate(stars)]
    centroid = None if tstar is None else {**(tstar.get("fit") or {}),
                                           "residual_rms": tstar.get("residual_rms")}
    nav = {k: v for k, v in record.items() if "nav" in k or "offset" in k}
    if tstar is not None:
        nav.update({k: v for k, v in tstar.items() if "nav" in k or "offset" in k})
    return {
        "sequence": str(record.get("sequence")),
        "status": str(record.get("status")),
        "reason": str(record.get("reason") or ""),
        "target": -1 if target is None else int(target),
        "n_stars": len(stars),
        "identification": to_json(ident),
        "centroid": to_json(centroid),
        "navigation": to_json(nav or None),
        # SequenceResult.to_dict() is already JSON-clean: skip the _jsonable walk (~1 ms).
        "record": json.dumps(record, sort_keys=True, default=str),
    }


def summary_markdown(record: dict[str, Any], features: dict[str, Any],
                     values: dict[str, Any] | None = None) -> str:
    """A short markdown report of one sequence for the viewer's text panel.

    Parameters
    ----------
    record : dict
        ``SequenceResult.to_dict()``.
    features : dict
        The anomaly features (:meth:`viz.features.FeatureAccumulator.result`).
    values : dict, optional
        :func:`summary_values` of ``record``, when already computed.

    Returns
    -------
    str
    """
    vals = values if values is not None else summary_values(record)
    lines = [f"# {vals['sequence']}: **{vals['status']}**", ""]
    if vals["reason"]:
        lines += [f"> {vals['reason']}", ""]
    lines += [f"- target star: {record.get('target')}", f"- stars: {vals['n_stars']}"]
    for k, s in enumerate(record.get("stars") or []):
        fit = s.get("fit") or {}
        lines.append(
            f"  - star {k}: {s.get('catalog_id') or 'unidentified'}, x0 = {_fmt(fit.get('x0'))}, "
            f"y0 = {_fmt(fit.get('y0'))} at t_ref = {_fmt(fit.get('t_ref'))} s, residual RMS = "
            f"{_fmt(s.get('residual_rms'))} px")
    if vals["navigation"] != "null":
        lines.append(f"- navigation: `{vals['navigation']}`")
    lines += ["", "## Features", ""]
    lines += [f"- {k}: {_fmt(v)}" for k, v in sorted(features.items())]
    return "\n".join(lines)


def _fmt(value: Any) -> str:
    """Numbers to 4 significant digits, the rest as str."""
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


class RerunRecorder:
    """Writes a sequence's intermediates to ``<out_dir>/<seqid>.rrd`` (giirs recorder hook).

    Parameters
    ----------
    out_dir : path-like
        Folder of the recordings (created if missing).
    policy : {"full", "failures", "summary"}
        ``full``: every intermediate, streamed to the temporary file as it comes (a crash
        leaves a footerless ``.tmp`` that ``rerun rrd merge`` or ``RrdReader.stream()`` can
        still salvage). ``failures``: payloads are kept by reference and written at ``end()``
        in full when the sequence is not ok or looks anomalous (:func:`viz.features.anomalies`),
        else only the summary. ``summary``: result record, features and log only.
    failures_mode : {"buffer", "replay"}
        How ``failures`` gets the intermediates of a sequence it decides to keep. ``"buffer"``
        (default): the pipeline sends every stage and the recorder keeps references.
        ``"replay"``: the recorder reports ``enabled = False``, so the pipeline runs as fast
        as unrecorded, and only a sequence found failing or anomalous at ``end()`` is run
        through ``giirs.pipeline.process`` once more with a ``full`` recorder (the pipeline is
        deterministic). Cheaper when failures are rare; the anomaly test then sees only what
        the result and the sequence tell (no segmented-pixel count, no rejected candidates).
    blueprint : bool
        Save the default layout (:func:`viz.blueprint.default_blueprint`) in every file that
        holds the intermediates (summary-only files never carry one).

    Notes
    -----
    Every file goes to a temporary of its writer (:func:`tmp_path_for`) and is renamed to
    ``<seqid>.rrd`` after ``disconnect()`` wrote the footer, so readers never meet a
    half-written recording.
    """

    enabled = True

    def __init__(self, out_dir: str | os.PathLike[str], policy: str = "full", *,
                 blueprint: bool = True, failures_mode: str = "buffer") -> None:
        if policy not in ("full", "failures", "summary"):
            raise ValueError(f"policy must be one of full, failures, summary; got {policy!r}")
        if failures_mode not in ("buffer", "replay"):
            raise ValueError(f"failures_mode must be buffer or replay, got {failures_mode!r}")
        self.out_dir = Path(out_dir)
        self.policy = policy
        self.replay = policy == "failures" and failures_mode == "replay"
        # The summary needs no intermediates: telling the pipeline so (enabled = False) spares
        # it the full-frame masks, segmentation and fusion it only computes for a recorder.
        # begin(), log() and end() are still called.
        self.enabled = policy != "summary" and not self.replay
        self.blueprint = blueprint
        self.path: Path | None = None  # final path, set by end()
        self._reset()

    def _reset(self) -> None:
        self._seq: Any = None
        self._config: Any = None
        self._props: dict[str, Any] = {}
        self._times = np.zeros(0)
        self._writer: _Writer | None = None
        self._buffer: list[tuple[str, dict[str, Any]]] = []
        self._messages: list[tuple[str, str]] = []
        self._features = feat.FeatureAccumulator()

    # -- hook ---------------------------------------------------------------------------------
    def begin(self, sequence: Any, config: Any) -> None:
        """Start a sequence: remember its metadata; ``full`` opens the temporary file now.

        Parameters
        ----------
        sequence : giirs.Sequence
            The sequence about to be processed.
        config : PipelineConfig or None
            The frozen pipeline configuration, stored as JSON in the recording properties.
        """
        self._reset()
        self._seq, self._config = sequence, config
        self._times = np.asarray(getattr(sequence, "times", np.zeros(0)), dtype=float)
        self._props = sequence_properties(sequence, config)
        self._features = feat.FeatureAccumulator(getattr(sequence, "target_xy", None))
        if not self.enabled:
            self._features.from_sequence(sequence)
        if self.policy == "full":
            self._writer = self._open()

    def stage(self, name: str, **payload: Any) -> None:
        """One pipeline stage (see ``giirs/recorder.py`` for names and payload keys)."""
        self._features.update(name, payload)
        if name == "raw" and "times" in payload:
            self._times = np.asarray(payload["times"], dtype=float)
        if self._writer is not None:
            self._writer.stage(name, payload)
        elif self.policy == "failures":
            # References only: the arrays are the pipeline's own and are not copied. Stages
            # are pure functions returning new arrays, so nothing mutates them later.
            self._buffer.append((name, payload))

    def log(self, message: str, level: str = "INFO") -> None:
        """One decision in plain words (streamed in ``full``, buffered otherwise)."""
        if self._writer is not None:
            self._writer.log(message, level)
        else:
            self._messages.append((str(message), str(level)))

    def end(self, result: Any) -> None:
        """Finish the sequence: write summary and features, finalise and rename the file.

        Parameters
        ----------
        result : giirs.result.SequenceResult or dict or None
            The final result (status ``"error"`` when the pipeline raised). None is recorded
            as an error.
        """
        record = _result_dict(result)
        features = self._features.result()
        _features_from_record(features, record)
        reasons = feat.anomalies(features)
        features["anomalous"] = bool(reasons)
        features["anomalies"] = "; ".join(reasons) or "none"  # AnyValues drops ""
        full = self.policy == "full" or (
            self.policy == "failures" and (record.get("status") != "ok" or bool(reasons)))
        features["recorded"] = "full" if full else "summary"
        if full and self.replay:
            self.path = self._replay_full(record)
            self._reset()
            return
        if not full:
            self.path = self._write_summary(record, features)
            self._reset()
            return
        writer = self._writer or self._open()
        if self._writer is None:
            for name, payload in self._buffer:
                writer.stage(name, payload)
        writer.logs(self._messages)
        writer.summary(record, features, self.policy)
        self.path = self._close(writer)
        del writer
        self._reset()
        _reap_streams()

    def _replay_full(self, record: dict[str, Any]) -> Path:
        """Run the pipeline again with a ``full`` recorder that keeps this run's record."""
        from giirs.pipeline import process

        inner = _ReplayRecorder(self.out_dir, record, blueprint=self.blueprint)
        process(self._seq, self._config, recorder=inner)
        assert inner.path is not None
        return inner.path

    # -- files --------------------------------------------------------------------------------
    @property
    def seq_id(self) -> str:
        """Identifier of the current sequence (``"sequence"`` when unknown)."""
        return str(getattr(self._seq, "seq_id", None) or "sequence")

    def _write_summary(self, record: dict[str, Any], features: dict[str, Any]) -> Path:
        """A summary-only file: properties, log and summary, written at once, no stream.

        The few chunks go through Rerun's own encoder (``LazyChunkStream.write_rrd``, with the
        footer) without a ``RecordingStream``: no batcher or file-sink threads to start, feed
        and join. In ``benchmarks/bench_recording.py`` a streamed summary file added 3.6-3.8 ms
        to a sequence, this one ~2 ms (half building the chunks, half encoding them). No
        blueprint either: the viewer's default layout of two text entities is fine.
        """
        chunks = property_chunks(self.seq_id, self._props)
        log = log_chunk(self._messages)
        if log is not None:
            chunks.append(log)
        chunks += summary_chunks(record, features, self.policy)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        tmp, final = tmp_path_for(self.out_dir, self.seq_id), final_path_for(self.out_dir,
                                                                             self.seq_id)
        try:
            LazyChunkStream.from_iter(chunks).write_rrd(
                tmp, application_id=APPLICATION_ID, recording_id=self.seq_id)
            os.replace(tmp, final)
        finally:
            tmp.unlink(missing_ok=True)
        return final

    def _open(self) -> _Writer:
        """Create the stream, point it at the temporary file, send properties."""
        from viz.blueprint import default_blueprint

        self.out_dir.mkdir(parents=True, exist_ok=True)
        tmp = tmp_path_for(self.out_dir, self.seq_id)
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=self.seq_id)
        rec.set_log_time_enabled(False)  # deterministic content, smaller files
        target = getattr(self._seq, "target_xy", None)
        target = None if target is None else (float(target[0]), float(target[1]))
        if self.blueprint:
            _save_with_blueprint(rec, tmp, default_blueprint(target))
        else:
            rec.save(tmp)
        rr.send_chunks(property_chunks(self.seq_id, self._props), recording=rec)
        return _Writer(rec, self._times, tmp)

    def _close(self, writer: _Writer) -> Path:
        """Finalise the footer, then atomically rename the temporary file into place."""
        writer.rec.flush()
        writer.rec.disconnect()
        final = final_path_for(self.out_dir, self.seq_id)
        os.replace(writer.path, final)
        return final


class _ReplayRecorder(RerunRecorder):
    """A ``full`` recorder for a replayed run: it stores the first run's result record."""

    def __init__(self, out_dir: Path, record: dict[str, Any], *, blueprint: bool) -> None:
        super().__init__(out_dir, "full", blueprint=blueprint)
        self._record = record

    def end(self, result: Any) -> None:
        """Finish as ``full`` does, with the record of the run that asked for the replay."""
        super().end(self._record)


def _features_from_record(features: dict[str, Any], record: dict[str, Any]) -> None:
    """Fill features that no stage payload gave from the result record (in place).

    The pipeline reports its saturated fraction, noise level and candidate count itself, and
    every star's residual RMS; they stand in when stages were not sent (``summary``, replay).
    """
    for key in ("saturated_fraction", "noise_sigma", "n_candidates"):
        if key not in features and isinstance(record.get(key), (int, float)):
            features[key] = record[key]
    rms = [s.get("residual_rms") for s in record.get("stars") or []]
    rms = [float(v) for v in rms if isinstance(v, (int, float)) and math.isfinite(v)]
    if rms and not math.isfinite(features.get("residual_rms", math.nan)):
        features["residual_rms"] = max(rms)


def sequence_properties(sequence: Any, config: Any) -> dict[str, Any]:
    """Recording properties of a sequence: id, line of sight, date, config JSON, version.

    Parameters
    ----------
    sequence : giirs.Sequence
    config : Any
        Pipeline configuration (dataclass, dict, None, ...), JSON-encoded.

    Returns
    -------
    dict
        Flat key-values for ``rr.AnyValues`` (read back as ``property:sequence:<key>``).
    """
    import giirs

    get = lambda name, default=None: getattr(sequence, name, default)  # noqa: E731
    target_hip = get("target_hip")
    return {
        "seq_id": str(get("seq_id", "sequence")),
        "los_ra": _finite_or_none(get("los_ra")),
        "los_dec": _finite_or_none(get("los_dec")),
        "date_obs": str(get("date_obs", "")),
        "n_frames": int(get("n_frames", 0) or 0),
        "frame_rate": _finite_or_none(get("frame_rate")),
        "target_hip": -1 if target_hip is None else int(target_hip),
        "target_xy": to_json(get("target_xy")),
        "source": str(get("source") or ""),
        "config": _config_json(config),
        "giirs_version": giirs.__version__,
        "rerun_version": rr.__version__,
    }


def _finite_or_none(value: Any) -> float | None:
    """``float(value)``, or None for None, NaN and infinities (left out of the key-values)."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


@functools.lru_cache(maxsize=16)
def _hashable_config_json(config: Any) -> str:
    return to_json(config)


def _config_json(config: Any) -> str:
    """:func:`to_json` of a configuration, remembered for frozen (hashable) ones.

    Every sequence of a batch carries the same configuration; encoding it (a dataclass walk)
    was a fifth of what a summary-only recording cost.
    """
    try:
        return _hashable_config_json(config)
    except TypeError:  # unhashable, e.g. a dict
        return to_json(config)


def make_recorder(policy: str, out_dir: str | os.PathLike[str], *,
                  failures_mode: str = "buffer") -> Any:
    """The recorder for a policy: what ``giirs process --record POLICY`` calls per sequence.

    Parameters
    ----------
    policy : {"full", "failures", "summary", "off"}
        What to record (see :class:`RerunRecorder`). ``"off"`` records nothing.
    out_dir : path-like
        Folder receiving ``<seqid>.rrd``.
    failures_mode : {"buffer", "replay"}
        For ``failures`` only: see :class:`RerunRecorder`.

    Returns
    -------
    giirs.recorder.Recorder
        :class:`RerunRecorder`, or :class:`giirs.recorder.NullRecorder` for ``"off"``.

    Raises
    ------
    ValueError
        For an unknown policy.
    """
    if policy == "off":
        from giirs.recorder import NullRecorder

        return NullRecorder()
    if policy not in POLICIES:
        raise ValueError(f"unknown recording policy {policy!r}; choose one of {POLICIES}")
    return RerunRecorder(out_dir, policy, failures_mode=failures_mode)
