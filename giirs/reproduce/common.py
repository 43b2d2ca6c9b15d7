"""Evaluating simulated sequences for the detection and centroiding reproductions (Tables 3, 4,
6, 7, Fig. 15 and the limiting magnitude).

One simulated sequence goes through every method and gives a :class:`SceneRecord`:

``detections[method]``
    Per frame, the (n, 2) positions the method reports (DESIGN.md section 4: each reported star
    position in a frame is a detection). ``"ours"``: every ``frames[*]`` (x, y) of every star of
    ``process(seq, PipelineConfig())``; ``"paper"``: the same from ``PipelineConfig.paper()``;
    ``"gpi"``: :func:`giirs.gpi.detect_gpi` (Eq. 5 frames); ``"gpi_seg"``: GPI on the Eq. 6
    segmented frames (a variant).
``truth``
    Per frame, the (m, 2) true positions of the stars on the detector.
``estimates[name]``
    For the target star (the truth's first star) as matched in a method's output, the (C, 2)
    per-frame estimates, NaN in the frames where the method does not report it: ``"com"``
    (the paper pipeline's ``x_com, y_com``, Eq. 12), ``"lsf"`` (the paper pipeline's ``x, y``,
    Eq. 13-14), ``"psf"`` (our pipeline's ``x, y``: the trajectory PSF fit), ``"com_ours"``
    (Eq. 12 on our pipeline's tracks; present even where the paper's detector misses).
``crlb``
    (C, 2) Cramer-Rao bounds of the standard deviation of x and y of the target at each frame
    (:func:`giirs.evaluate.trajectory_crlb` with the simulated per-frame energy, i.e. Eq. 19
    times the lens-hood shading, sigma_n, the simulator's exposure and the true track).

A method "reports the target" in a frame when it gives a finite estimate there; centroid errors
are averaged over those frames only, and the frames and sequences missed are counted beside
(:func:`giirs.reproduce.tables.centroid_summary`).

Cases run in parallel over ``workers`` processes (2 when there are >= 200 cases); each case has
its own seed, and results are collected in case order, so the numbers do not depend on the
number of workers. With ``cache_dir`` the records are kept in a JSON file keyed by a hash of the
package's source (:mod:`giirs.reproduce.cache`), so the tables that share the paper's grid
simulate it once. The tables are made from the records in :mod:`giirs.reproduce.tables`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from giirs import instrument
from giirs.evaluate import nearest_star, trajectory_crlb
from giirs.geometry import on_detector
from giirs.gpi import GpiConfig, detect_gpi
from giirs.parallel import parallel_map
from giirs.pipeline import PipelineConfig, process
from giirs.reproduce import cache
from giirs.result import SequenceResult
from giirs.sequence import Sequence as GiirsSequence
from giirs.simulate import SingleStarCase, simulate_single_star
from giirs.truth import Truth

__all__ = [
    "DETECTION_METHODS",
    "ESTIMATORS",
    "RECORD_VERSION",
    "SceneRecord",
    "evaluate_scene",
    "evaluate_case",
    "run_cases",
    "cache_dir_for",
]

#: Detection methods evaluated by :func:`evaluate_scene`.
DETECTION_METHODS: tuple[str, ...] = ("gpi", "gpi_seg", "paper", "ours")
#: Per-frame position estimators of the target star.
ESTIMATORS: tuple[str, ...] = ("com", "lsf", "psf", "com_ours")
#: Cases at or above which :func:`run_cases` uses two processes by default.
PARALLEL_MIN_CASES: int = 200


#: Version of the content of a :class:`SceneRecord` and of its JSON data; bump when either
#: changes (it is part of the cache key, and a cache of another version is recomputed).
RECORD_VERSION: int = 2


@dataclasses.dataclass
class SceneRecord:
    """Everything the tables need from one simulated sequence (see the module docstring)."""

    key: dict
    truth: list[np.ndarray]
    detections: dict[str, list[np.ndarray]]
    estimates: dict[str, np.ndarray]
    crlb: np.ndarray
    true_xy: np.ndarray
    status: dict[str, str]
    n_stars: dict[str, int] = dataclasses.field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The record as JSON data (arrays by :func:`giirs.reproduce.cache.encode_array`)."""
        return {
            "key": self.key,
            "truth": _encode_frames(self.truth),
            "detections": {m: _encode_frames(f) for m, f in self.detections.items()},
            "estimates": {e: cache.encode_array(a) for e, a in self.estimates.items()},
            "crlb": cache.encode_array(self.crlb),
            "true_xy": cache.encode_array(self.true_xy),
            "status": self.status,
            "n_stars": self.n_stars,
        }

    @classmethod
    def from_json(cls, doc: Any) -> SceneRecord:
        """The record of :meth:`to_json` data.

        Raises
        ------
        ValueError
            When ``doc`` is not such data (the caller then recomputes the case).
        """
        if not isinstance(doc, dict):
            raise ValueError("a record is not an object")
        key, status, n_stars = doc["key"], doc["status"], doc["n_stars"]
        if not (isinstance(key, dict) and all(isinstance(v, int | float | str)
                                              for v in key.values())):
            raise ValueError("bad record key")
        if not all(isinstance(v, str) for v in status.values()):
            raise ValueError("bad record status")
        if not all(isinstance(v, int) for v in n_stars.values()):
            raise ValueError("bad star counts")
        return cls(
            key=key,
            truth=_decode_frames(doc["truth"]),
            detections={str(m): _decode_frames(f) for m, f in doc["detections"].items()},
            estimates={str(e): cache.decode_array(a) for e, a in doc["estimates"].items()},
            crlb=cache.decode_array(doc["crlb"]),
            true_xy=cache.decode_array(doc["true_xy"]),
            status=dict(status),
            n_stars=dict(n_stars),
        )


def _encode_frames(frames: Sequence[np.ndarray]) -> dict[str, Any]:
    """Per-frame (n, 2) position arrays as one encoded array and the count of each frame."""
    xy = np.concatenate([np.asarray(f, float).reshape(-1, 2) for f in frames]) if frames \
        else np.zeros((0, 2))
    return {"counts": [len(f) for f in frames], "xy": cache.encode_array(xy)}


def _decode_frames(doc: Any) -> list[np.ndarray]:
    """The per-frame arrays of :func:`_encode_frames`."""
    counts, xy = doc["counts"], cache.decode_array(doc["xy"])
    if not (isinstance(counts, list) and all(isinstance(n, int) and n >= 0 for n in counts)
            and xy.ndim == 2 and xy.shape[1] == 2 and sum(counts) == len(xy)):
        raise ValueError("per-frame positions do not match their counts")
    return np.split(xy, np.cumsum(counts)[:-1]) if counts else []


def _truth_positions(truth: Truth, shape: tuple[int, int]) -> list[np.ndarray]:
    """Per frame, the true (x, y) of every star whose centre lies on the detector."""
    out = []
    for k in range(len(truth.times)):
        pts = [(s.x[k], s.y[k]) for s in truth.stars if on_detector(s.x[k], s.y[k], shape)]
        out.append(np.asarray(pts, dtype=float).reshape(-1, 2))
    return out


def _frame_detections(result: SequenceResult, n_frames: int) -> list[np.ndarray]:
    """Per frame, the (x, y) of every reported star (every ``frames[*]`` entry)."""
    per: list[list[tuple[float, float]]] = [[] for _ in range(n_frames)]
    for star in result.stars:
        for f in star.frames:
            if np.isfinite(f.x) and np.isfinite(f.y):
                per[f.i].append((f.x, f.y))
    return [np.asarray(p, dtype=float).reshape(-1, 2) for p in per]


def _star_arrays(star, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(C, 2) fitted and centre-of-mass positions of a star, NaN where it is not reported."""
    fit = np.full((n_frames, 2), np.nan)
    com = np.full((n_frames, 2), np.nan)
    for f in star.frames:
        fit[f.i] = (f.x, f.y)
        if f.x_com is not None and f.y_com is not None:
            com[f.i] = (f.x_com, f.y_com)
    return fit, com


def _crlb(truth: Truth, sigma_n: float) -> np.ndarray:
    """(C, 2) CRLB standard deviations of the target's x and y at each frame."""
    star = truth.stars[0]
    t = np.asarray(truth.times)
    x, y = np.asarray(star.x), np.asarray(star.y)
    vx, x0 = np.polyfit(t - t.mean(), x, 1)
    vy, y0 = np.polyfit(t - t.mean(), y, 1)
    # The simulated per-frame energy already holds Eq. 19 times the lens-hood shading.
    energy = np.maximum(np.asarray(star.flux), 1e-9)
    exposure = float(truth.params.get("exposure_s", 1.0 / instrument.FRAME_RATE_HZ))
    sx, sy, _ = trajectory_crlb(x0, y0, t, energy, sigma_n, vx=vx, vy=vy, t_ref=float(t.mean()),
                                exposure=exposure)
    return np.stack([sx, sy], axis=1)


def evaluate_scene(
    sequence: GiirsSequence,
    truth: Truth,
    *,
    sigma_n: float,
    methods: Iterable[str] = DETECTION_METHODS,
    key: dict | None = None,
) -> SceneRecord:
    """Run the methods on one simulated sequence and collect its :class:`SceneRecord`.

    Parameters
    ----------
    sequence, truth : Sequence, Truth
        A simulated sequence; the truth's first star (if any) is the target.
    sigma_n : float
        The white-noise level the sequence was simulated with (for the CRLB).
    methods : iterable of str
        Subset of :data:`DETECTION_METHODS`.
    key : dict, optional
        Identification of the case, stored in the record.
    """
    methods = tuple(methods)
    n = sequence.n_frames
    shape = sequence.frames.shape[1:]
    truth_pos = _truth_positions(truth, shape)
    has_target = bool(truth.stars)
    true_xy = (np.stack([truth.stars[0].x, truth.stars[0].y], axis=1) if has_target
               else np.full((n, 2), np.nan))
    detections: dict[str, list[np.ndarray]] = {}
    estimates = {name: np.full((n, 2), np.nan) for name in ESTIMATORS}
    status: dict[str, str] = {}
    n_stars: dict[str, int] = {}
    n_s = instrument.frame_threshold(sequence.los_dec, instrument.SPOT_SIZE_PX,
                                     sequence.frame_rate)
    for method in methods:
        if method in ("gpi", "gpi_seg"):
            cfg = GpiConfig(segment_alpha=3.0 if method == "gpi_seg" else None)
            detections[method] = detect_gpi(sequence.frames, sequence.times, n_s, cfg)
            continue
        config = PipelineConfig() if method == "ours" else PipelineConfig.paper()
        result = process(sequence, config)
        status[method] = result.status
        n_stars[method] = len(result.stars)
        detections[method] = _frame_detections(result, n)
        star = nearest_star(result.stars, true_xy) if has_target else None
        if star is None:
            continue
        fit, com = _star_arrays(star, n)
        if method == "ours":
            estimates["psf"], estimates["com_ours"] = fit, com
        else:
            estimates["lsf"], estimates["com"] = fit, com
    crlb = _crlb(truth, sigma_n) if has_target else np.full((n, 2), np.nan)
    return SceneRecord(dict(key or {}), truth_pos, detections, estimates, crlb, true_xy, status,
                       n_stars)


def evaluate_case(case: SingleStarCase, methods: tuple[str, ...] = DETECTION_METHODS
                  ) -> SceneRecord:
    """Simulate one single-star case (:func:`simulate_single_star`) and evaluate it."""
    sequence, truth = simulate_single_star(case)
    key = dataclasses.asdict(case)
    return evaluate_scene(sequence, truth, sigma_n=case.sigma_n, methods=methods, key=key)


cache.source_hash(RECORD_VERSION)  # at import: the hash of the code this process runs


def _case_key(case: dict[str, Any]) -> tuple:
    """Identity of a single-star case (``dataclasses.asdict`` of a SingleStarCase)."""
    return tuple(case[name] for name in ("index", "magnitude", "sigma_n", "y_frac", "seed"))


def _covers(rec: SceneRecord, methods: tuple[str, ...]) -> bool:
    """A cached record serves a request when it was computed with all the methods asked."""
    return set(methods) <= set(rec.detections)


@dataclasses.dataclass(frozen=True)
class _CaseJob:
    methods: tuple[str, ...]

    def __call__(self, case: SingleStarCase) -> SceneRecord:
        return evaluate_case(case, self.methods)


def run_cases(
    cases: Sequence[SingleStarCase],
    *,
    methods: Iterable[str] = DETECTION_METHODS,
    progress: bool = True,
    workers: int | None = None,
    cache_dir: Path | None = None,
) -> list[SceneRecord]:
    """Evaluate single-star cases (see the module docstring); records in case order.

    Parameters
    ----------
    cases : sequence of SingleStarCase
    methods : iterable of str
        Detection methods to run (GPI is skipped by the centroiding tables).
    progress : bool
        Show a tqdm progress bar.
    workers : int, optional
        Processes (default: 2 for >= 200 cases, else 1).
    cache_dir : Path, optional
        Keep the records in ``cache_dir/records_<key>.json`` and reuse them
        (:mod:`giirs.reproduce.cache`; a damaged or outdated file is recomputed).
    """
    methods = tuple(methods)
    known: dict[tuple, SceneRecord] = {}
    path = key = None
    if cache_dir is not None:
        key = cache.cache_key(RECORD_VERSION)
        path = cache.cache_path(cache_dir, key)
        known = {_case_key(r.key): r
                 for r in cache.read_cache(path, RECORD_VERSION, key, SceneRecord.from_json)}
    keys = [_case_key(dataclasses.asdict(c)) for c in cases]
    todo = [c for c, k in zip(cases, keys, strict=True)
            if k not in known or not _covers(known[k], methods)]
    new = parallel_map(_CaseJob(methods), todo, progress=progress, workers=workers)
    for rec in new:
        known[_case_key(rec.key)] = rec
    if path is not None and new:
        cache.write_cache(path, RECORD_VERSION, key, (r.to_json() for r in known.values()))
    return [known[k] for k in keys]


def cache_dir_for(out_dir: Path | None) -> Path | None:
    """Where :func:`run_cases` keeps its records for reproductions written to ``out_dir``."""
    return None if out_dir is None else Path(out_dir) / ".cache"
