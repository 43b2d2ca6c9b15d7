"""What each pipeline stage becomes in a recording: the entity paths and their Rerun types.

:class:`StageWriter` turns the recorder-hook stages of ``giirs/recorder.py`` into calls on one
open :class:`rerun.RecordingStream`. Each cube goes in a single ``send_columns`` call (one
row per frame) encoded by :mod:`viz.codecs`; overlays go through :func:`viz.coords.xy_to_uv`.

Entity paths (the table with types is in ``docs/viz.md``)::

    frames/raw              Image, the cube as read (dtype kept, uint16 usually)  per frame
    frames/noise_mask       DepthImage, fixed-noise mask (Eq. 4)                   per frame
    frames/denoised         DepthImage (Eq. 5)                                     per frame
    frames/segmented        DepthImage (Eq. 6), mostly zeros                       per frame
    frames/thresholds       Scalars (Eq. 7)                                        per frame
    fused                   DepthImage (Eq. 8)                                     static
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

Timelines: ``frame`` (sequence index) and ``time`` (seconds, a duration).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
import rerun as rr

from viz import features as feat
from viz.chunks import jsonable, log_chunk, summary_chunks, to_json
from viz.codecs import (
    blob_column,
    compact_exact,
    depth_encoding,
    frame_scale,
    image_format,
    native_byte_order,
)
from viz.coords import xy_to_uv

__all__ = ["StageWriter"]

_STAR_COLORS = [(255, 80, 80), (80, 200, 255), (120, 255, 120), (255, 200, 60), (220, 120, 255)]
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


class StageWriter:
    """Writes pipeline stages into one open :class:`rerun.RecordingStream`.

    Parameters
    ----------
    rec : rerun.RecordingStream
        The stream, already connected to its sink.
    times : ndarray, shape (C,)
        Frame times in seconds (the ``time`` timeline).
    """

    def __init__(self, rec: rr.RecordingStream, times: np.ndarray) -> None:
        self.rec = rec
        self.times = np.asarray(times, dtype=float)
        self.n_log = 0
        #: Per-frame integer denominators of the noise stage (C_i of Eq. 4), or None.
        self.scale: np.ndarray | None = None

    # -- helpers ------------------------------------------------------------------------------
    def _indexes(self, frames: np.ndarray | None = None) -> list[rr.TimeColumn]:
        """Index columns ``frame`` and ``time`` for the given frame numbers (all by default)."""
        idx = np.arange(self.times.size) if frames is None else np.asarray(frames)
        return [rr.TimeColumn("frame", sequence=idx),
                rr.TimeColumn("time", duration=self.times[idx])]

    def cube_image(self, entity: str, cube: np.ndarray) -> None:
        """Send a whole cube as an ``Image`` column in one call, one row per frame."""
        cube = np.ascontiguousarray(cube)
        fmt = image_format(cube, color_model="L")
        self.rec.send_columns(entity, indexes=self._indexes(),
                              columns=rr.Image.columns(buffer=blob_column(cube),
                                                       format=[fmt] * cube.shape[0]))

    def cube_depth(self, entity: str, cube: np.ndarray, value_range: tuple[float, float],
                   colormap: str = "Viridis", scale: np.ndarray | None = None) -> None:
        """Send a float cube as a ``DepthImage`` column with a fixed colormap and range.

        A DepthImage, not an Image, because the viewer auto-stretches Images to their min..max
        and one hot pixel then hides the faint structure an analyst is looking for. The
        values are stored as :func:`viz.codecs.depth_encoding` chooses (scaled integers
        with ``meter = scale_i`` when ``scale`` holds the cube).
        """
        buf, meter, ranges = depth_encoding(cube, value_range, scale)
        n = buf.shape[0]
        self.rec.send_columns(
            entity, indexes=self._indexes(),
            columns=rr.DepthImage.columns(buffer=blob_column(buf), format=[image_format(buf)] * n,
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

    def static_depth(self, entity: str, image: np.ndarray) -> None:
        """One static DepthImage (Inferno, robust range), stored by :func:`compact_exact`."""
        image = compact_exact(np.asarray(image))
        self.rec.log(entity, rr.DepthImage(image, colormap="Inferno",
                                           depth_range=feat.robust_range(image, 1, 99.99)),
                     static=True)

    # -- stages --------------------------------------------------------------------------------
    def raw(self, frames: np.ndarray, **_: Any) -> None:
        """Stage ``raw``: the cube as read, lossless, its own dtype."""
        self.cube_image("frames/raw", native_byte_order(frames))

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
            self.rec.log("frames/noise_mask/info", rr.AnyValues(**jsonable(info)), static=True)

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
        self.static_depth("fused", fused)

    def stack(self, stack: np.ndarray | None = None, **_: Any) -> None:
        """Stage ``stack`` (the co-moving detector's stacked image), static, if 2-D."""
        if stack is not None and np.ndim(stack) == 2:
            self.static_depth("stack", stack)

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
            self.rec.log("fused/candidates/info", rr.AnyValues(**jsonable(info)), static=True)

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

    def recognise(self, identifications: Any = (), reason: str = "", **_: Any) -> None:
        """Stage ``recognise``: identifications as markdown and JSON (static, own path)."""
        ids = jsonable(list(identifications))
        lines = ["# Identification", "", f"reason: {reason or '-'}", ""]
        lines += [f"- {json.dumps(i)}" for i in ids]
        self.rec.log("identification",
                     rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN),
                     rr.AnyValues(identifications=json.dumps(ids), reason=str(reason)),
                     static=True)

    # -- dispatch, log, summary -----------------------------------------------------------------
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
