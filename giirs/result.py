"""Result records (DESIGN.md section 3): what the pipeline returns and ``giirs process`` writes.

``SequenceResult.to_dict()`` gives exactly the JSON record of the design contract (plus extra
keys); ``SequenceResult.from_dict`` reads it back. Files are written atomically.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from giirs.outputs import safe_name, write_text

__all__ = ["STATUSES", "track_positions", "TrajectoryFit", "FramePosition", "StarResult",
           "SequenceResult"]

#: Allowed values of ``status``.
STATUSES: tuple[str, ...] = ("ok", "no_star", "not_recognised", "rejected", "error")


def _clean(value: Any) -> Any:
    """JSON-safe copy: numpy scalars to Python, NaN/inf to None."""
    kind = type(value)
    # Exact built-in types first: a record is ~200 such values and this walk runs per sequence.
    if kind is float:
        return value if math.isfinite(value) else None
    if kind is str or kind is int or kind is bool or value is None:
        return value
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def track_positions(
    x0: float, vx: float, y0: float, vy: float, t_ref: float, t: Any
) -> tuple[Any, Any]:
    """Positions on a straight track: x(t) = x0 + vx (t - t_ref), y(t) = y0 + vy (t - t_ref).

    The one evaluation of the trajectory of DESIGN.md section 3 (Eq. 13-14 and the PSF fit's
    track): :meth:`TrajectoryFit.at`, the fits that extend it and the detectors' predicted
    tracks all go through it.

    Parameters
    ----------
    x0, vx, y0, vy, t_ref : float
        Position at ``t_ref`` (pixels), velocity (pixels per second), reference time (seconds).
    t : float or array_like
        Times, seconds.

    Returns
    -------
    x, y : float or ndarray
        Positions, pixels, of the shape of ``t``.
    """
    dt = np.asarray(t, dtype=float) - t_ref
    return x0 + vx * dt, y0 + vy * dt


@dataclasses.dataclass(frozen=True)
class TrajectoryFit:
    """x(t) = x0 + vx (t - t_ref), y(t) = y0 + vy (t - t_ref); pixels and pixels per second.

    The fits of :mod:`giirs.fit` extend it with what they measured beside the trajectory.
    """

    x0: float
    vx: float
    y0: float
    vy: float
    t_ref: float

    def at(self, t: Any) -> tuple[Any, Any]:
        """Position (x, y) at time(s) ``t`` seconds (:func:`track_positions`)."""
        return track_positions(self.x0, self.vx, self.y0, self.vy, self.t_ref, t)

    def trajectory(self) -> TrajectoryFit:
        """The bare trajectory (x0, vx, y0, vy, t_ref), without what a fit adds to it."""
        return TrajectoryFit(self.x0, self.vx, self.y0, self.vy, self.t_ref)

    def to_dict(self) -> dict[str, float]:
        return _clean(self._fields())

    def _fields(self) -> dict[str, Any]:
        return {"x0": self.x0, "vx": self.vx, "y0": self.y0, "vy": self.vy, "t_ref": self.t_ref}


@dataclasses.dataclass(frozen=True)
class FramePosition:
    """One frame of a star: best position estimate (x, y) and raw centre of mass (Eq. 12)."""

    i: int
    t: float
    x: float
    y: float
    x_com: float | None
    y_com: float | None

    def to_dict(self) -> dict[str, Any]:
        return _clean(self._fields())

    def _fields(self) -> dict[str, Any]:
        return {"i": self.i, "t": self.t, "x": self.x, "y": self.y, "x_com": self.x_com,
                "y_com": self.y_com}


@dataclasses.dataclass(frozen=True)
class StarResult:
    """A detected and fitted star.

    ``extra`` holds method-specific keys (track score, COM/LSF fit beside the PSF fit, the
    identification's confidence, navigation offsets, ...), merged into the record.
    """

    fit: TrajectoryFit
    frames: tuple[FramePosition, ...]
    residual_rms: float
    flux: float
    catalog_id: str | None = None
    magnitude: float | None = None
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return _clean(self._fields())

    def _fields(self) -> dict[str, Any]:
        """The record before cleaning (cleaned once, by the outermost ``to_dict``)."""
        record = {
            "catalog_id": self.catalog_id,
            "magnitude": self.magnitude,
            "fit": self.fit._fields(),
            "frames": [f._fields() for f in self.frames],
            "residual_rms": self.residual_rms,
            "flux": self.flux,
        }
        record.update(self.extra)
        return record

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> StarResult:
        known = {"catalog_id", "magnitude", "fit", "frames", "residual_rms", "flux"}
        return cls(
            fit=TrajectoryFit(**d["fit"]),
            frames=tuple(FramePosition(**f) for f in d["frames"]),
            residual_rms=_num(d.get("residual_rms")),
            flux=_num(d.get("flux")),
            catalog_id=d.get("catalog_id"),
            magnitude=d.get("magnitude"),
            extra={k: v for k, v in d.items() if k not in known},
        )


def _num(value: Any) -> float:
    return float("nan") if value is None else float(value)


@dataclasses.dataclass(frozen=True)
class SequenceResult:
    """The result of one sequence (DESIGN.md section 3)."""

    sequence: str
    status: str
    reason: str = ""
    target: int | None = None
    stars: tuple[StarResult, ...] = ()
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, got {self.status!r}")
        if self.target is not None and not 0 <= self.target < len(self.stars):
            raise ValueError(f"target {self.target} is not an index into {len(self.stars)} stars")

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def target_star(self) -> StarResult | None:
        return None if self.target is None else self.stars[self.target]

    def to_dict(self) -> dict[str, Any]:
        record = {
            "sequence": self.sequence,
            "status": self.status,
            "reason": self.reason,
            "target": self.target,
            "stars": [s._fields() for s in self.stars],
        }
        record.update(self.extra)
        return _clean(record)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SequenceResult:
        known = {"sequence", "status", "reason", "target", "stars"}
        return cls(
            sequence=d["sequence"],
            status=d["status"],
            reason=d.get("reason", ""),
            target=d.get("target"),
            stars=tuple(StarResult.from_dict(s) for s in d.get("stars", [])),
            extra={k: v for k, v in d.items() if k not in known},
        )

    def to_json(self, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False)

    def write(self, directory: str | os.PathLike[str]) -> Path:
        """Write ``<directory>/<sequence>.result.json`` atomically; return its path."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        return write_text(directory / f"{safe_name(self.sequence)}.result.json",
                          self.to_json() + "\n")

    @classmethod
    def read(cls, path: str | os.PathLike[str]) -> SequenceResult:
        with open(path) as fh:
            return cls.from_dict(json.load(fh))
