"""Ground truth of simulated sequences: the ``<name>.truth.json`` sidecar (DESIGN.md section 2).

Truth never goes inside a sequence file. A simulator writes, beside ``name.fits`` (or
``name.npz``), a JSON file ``name.truth.json`` holding, per star and frame, the true position at
the frame's mid-exposure time t_i, plus the star's id, magnitude, energy and, when the star was
given on the sky, its (apparent) right ascension and declination.

The JSON layout (version 1)::

    {
      "format": "giirs-truth", "version": 1,
      "sequence": "<seqid>",
      "times": [t_0, ...],                       # seconds, mid-exposure (DESIGN.md section 1)
      "stars": [
        {"id": "S1", "catalog_id": null, "magnitude": 5.0, "energy": 630.0,
         "x": [...], "y": [...], "flux": [...],  # px, px, counts recorded in the frame
         "ra": 123.4, "dec": 9.8},               # deg, null for stars given in pixels
        ...
      ],
      "params": {...}                            # simulation parameters (free form)
    }
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any

from giirs.outputs import write_text
from giirs.sequence import sequence_stem

__all__ = [
    "TRUTH_SUFFIX",
    "StarTruth",
    "Truth",
    "TruthError",
    "truth_path_for",
    "write_truth",
    "read_truth",
]

#: Suffix of a truth sidecar, appended to the sequence file's stem.
TRUTH_SUFFIX: str = ".truth.json"
_FORMAT = "giirs-truth"
_VERSION = 1


class TruthError(ValueError):
    """A truth sidecar is unreadable or inconsistent; the message names the file."""


@dataclasses.dataclass(frozen=True)
class StarTruth:
    """True track of one simulated star.

    Attributes
    ----------
    id : str
        Simulator's id of the star (``"S1"``, ``"S2"``, ...).
    magnitude : float
        Magnitude M used for the energy (Eq. 19).
    energy : float
        Energy beta of the unshaded spot per frame, counts (Eq. 19).
    x, y : tuple of float
        True position at each frame's mid-exposure time t_i, pixels (DESIGN.md section 1).
    flux : tuple of float
        Energy actually recorded in each frame, counts: beta times the lens-hood shading and
        minus what falls outside the detector (before noise, quantisation and saturation).
    ra, dec : float or None
        Apparent right ascension and declination, degrees, when the star was given on the sky.
    catalog_id : str or None
        Catalogue name (e.g. ``"HIP 12345"``) when the star came from a catalogue.
    """

    id: str
    magnitude: float
    energy: float
    x: tuple[float, ...]
    y: tuple[float, ...]
    flux: tuple[float, ...]
    ra: float | None = None
    dec: float | None = None
    catalog_id: str | None = None

    def __post_init__(self) -> None:
        for name in ("x", "y", "flux"):
            object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))
        if not len(self.x) == len(self.y) == len(self.flux):
            raise TruthError(
                f"star {self.id}: x, y and flux must have one value per frame "
                f"(got {len(self.x)}, {len(self.y)}, {len(self.flux)})"
            )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary of this star."""
        return {
            "id": self.id,
            "catalog_id": self.catalog_id,
            "magnitude": self.magnitude,
            "energy": self.energy,
            "x": list(self.x),
            "y": list(self.y),
            "flux": list(self.flux),
            "ra": self.ra,
            "dec": self.dec,
        }


@dataclasses.dataclass(frozen=True)
class Truth:
    """Ground truth of one simulated sequence.

    Attributes
    ----------
    sequence : str
        Sequence id (the ``SEQID`` of the sequence file).
    times : tuple of float
        Frame times t_i (mid-exposure), seconds from the first frame.
    stars : tuple of StarTruth
        Every simulated star, whether or not it lands on the detector.
    params : dict
        Simulation parameters (seed, sigma_n, exposure, stray-light strength, ...), free form.
    """

    sequence: str
    times: tuple[float, ...]
    stars: tuple[StarTruth, ...] = ()
    params: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "times", tuple(float(t) for t in self.times))
        object.__setattr__(self, "stars", tuple(self.stars))
        for star in self.stars:
            if len(star.x) != len(self.times):
                raise TruthError(
                    f"{self.sequence}: star {star.id} has {len(star.x)} positions for "
                    f"{len(self.times)} frames"
                )

    def star(self, star_id: str) -> StarTruth:
        """The star of id ``star_id`` (KeyError if absent)."""
        for star in self.stars:
            if star.id == star_id:
                return star
        raise KeyError(star_id)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary (the sidecar's content)."""
        return {
            "format": _FORMAT,
            "version": _VERSION,
            "sequence": self.sequence,
            "times": list(self.times),
            "stars": [s.to_dict() for s in self.stars],
            "params": _jsonable(self.params),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "<truth>") -> Truth:
        """Build from a sidecar dictionary; raise :class:`TruthError` naming ``where``."""
        if not isinstance(data, dict) or data.get("format") != _FORMAT:
            raise TruthError(f"{where}: not a giirs truth sidecar (format != {_FORMAT!r})")
        if int(data.get("version", 0)) > _VERSION:
            raise TruthError(f"{where}: truth version {data['version']} is newer than {_VERSION}")
        try:
            stars = tuple(
                StarTruth(
                    id=str(s["id"]),
                    magnitude=float(s["magnitude"]),
                    energy=float(s["energy"]),
                    x=s["x"],
                    y=s["y"],
                    flux=s["flux"],
                    ra=None if s.get("ra") is None else float(s["ra"]),
                    dec=None if s.get("dec") is None else float(s["dec"]),
                    catalog_id=s.get("catalog_id"),
                )
                for s in data.get("stars", [])
            )
            return cls(
                sequence=str(data["sequence"]),
                times=data["times"],
                stars=stars,
                params=dict(data.get("params") or {}),
            )
        except TruthError as exc:
            raise TruthError(f"{where}: {exc}") from exc
        except (KeyError, TypeError, ValueError) as exc:
            raise TruthError(f"{where}: malformed truth sidecar ({exc!r})") from exc


def _jsonable(value: Any) -> Any:
    """Convert numpy scalars/arrays and tuples to plain JSON types (NaN/inf become null)."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if hasattr(value, "tolist"):  # numpy scalar or array
        return _jsonable(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def truth_path_for(sequence_path: str | os.PathLike[str]) -> Path:
    """Path of the truth sidecar of a sequence file: ``dir/name.fits`` -> ``dir/name.truth.json``.

    Parameters
    ----------
    sequence_path : path-like
        A sequence file (a name ending in one of ``giirs.sequence.SEQUENCE_SUFFIXES``).

    Returns
    -------
    Path
    """
    path = Path(sequence_path)
    return path.with_name(sequence_stem(path) + TRUTH_SUFFIX)


def write_truth(path: str | os.PathLike[str], truth: Truth) -> Path:
    """Write a truth sidecar atomically (temporary file in the same folder + ``os.replace``).

    The JSON has a fixed layout (``indent=1``, keys in a fixed order), so the same truth
    always gives the same bytes.

    Parameters
    ----------
    path : path-like
        Destination, normally ``truth_path_for(sequence_path)``.
    truth : Truth

    Returns
    -------
    Path
        The path written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_text(path, json.dumps(truth.to_dict(), indent=1, allow_nan=False) + "\n")


def read_truth(path: str | os.PathLike[str]) -> Truth:
    """Read a truth sidecar.

    Parameters
    ----------
    path : path-like
        The sidecar itself, or a sequence file (its sidecar is then found with
        :func:`truth_path_for`).

    Returns
    -------
    Truth

    Raises
    ------
    TruthError
        If the file is missing, is not JSON, or is not a valid giirs truth sidecar.
    """
    path = Path(path)
    if not path.name.endswith(TRUTH_SUFFIX):
        path = truth_path_for(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise TruthError(f"{path}: no such truth sidecar") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise TruthError(f"{path}: unreadable truth sidecar ({exc})") from exc
    return Truth.from_dict(data, str(path))

