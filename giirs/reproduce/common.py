"""Shared evaluation runner of the detection and centroiding reproductions (Tables 3, 4, 6, 7,
Fig. 15 and the limiting magnitude).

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
(:func:`centroid_table_rows`).

Cases run in parallel over ``workers`` processes (2 when there are >= 200 cases); each case has
its own seed, and results are collected in case order, so the numbers do not depend on the
number of workers. With ``cache_dir`` the records are kept in a pickle keyed by the case and a
hash of the package's source, so the tables that share the paper's grid simulate it once.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import hashlib
import os
import pickle
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from giirs import instrument
from giirs.evaluate import (
    CentroidErrors,
    DetectionCounts,
    centroid_errors,
    count_detections,
    crlb_errors,
    trajectory_crlb,
)
from giirs.geometry import on_detector
from giirs.gpi import GpiConfig, detect_gpi
from giirs.pipeline import PipelineConfig, process
from giirs.result import SequenceResult
from giirs.sequence import Sequence as GiirsSequence
from giirs.simulate import SingleStarCase, simulate_single_star
from giirs.truth import Truth

__all__ = [
    "DETECTION_METHODS",
    "ESTIMATORS",
    "SceneRecord",
    "evaluate_scene",
    "evaluate_case",
    "run_cases",
    "run_parallel",
    "detection_counts",
    "centroid_summary",
    "crlb_summary",
    "pct",
    "group_records",
    "detection_rows",
    "centroid_rows",
    "rows_to_frame",
    "cache_dir_for",
    "CentroidSummary",
]

#: Detection methods evaluated by :func:`evaluate_scene`.
DETECTION_METHODS: tuple[str, ...] = ("gpi", "gpi_seg", "paper", "ours")
#: Per-frame position estimators of the target star.
ESTIMATORS: tuple[str, ...] = ("com", "lsf", "psf", "com_ours")
#: A reported star is the target when its median distance to the true track is below this.
TARGET_MATCH_PX: float = 1.5
#: Cases at or above which :func:`run_cases` uses two processes by default.
PARALLEL_MIN_CASES: int = 200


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


def pct(value: float) -> float:
    """A fraction as a percentage (NaN stays NaN)."""
    return 100.0 * value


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


def _match_target(result: SequenceResult, true_xy: np.ndarray):
    """The reported star nearest the true track (median over its frames), or None."""
    best, best_d = None, TARGET_MATCH_PX
    for star in result.stars:
        fit, _ = _star_arrays(star, len(true_xy))
        d = np.hypot(*(fit - true_xy).T)
        d = d[np.isfinite(d)]
        if d.size and float(np.median(d)) <= best_d:
            best, best_d = star, float(np.median(d))
    return best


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
        star = _match_target(result, true_xy) if has_target else None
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


def run_parallel(
    fn: Callable,
    items: Sequence,
    *,
    progress: bool = True,
    workers: int | None = None,
    desc: str = "cases",
) -> list:
    """``[fn(item) for item in items]``, over ``workers`` processes when there are many.

    ``fn`` must be a picklable module-level callable. Results come back in item order, so they
    do not depend on the number of workers. Default workers: 2 for >= 200 items, else 1.
    """
    items = list(items)
    if workers is None:
        workers = 2 if len(items) >= PARALLEL_MIN_CASES else 1
    bar = tqdm(total=len(items), desc=desc, disable=not progress, leave=False)
    out = []
    try:
        if workers <= 1:
            for item in items:
                out.append(fn(item))
                bar.update()
        else:
            with concurrent.futures.ProcessPoolExecutor(max_workers=workers) as pool:
                for rec in pool.map(fn, items, chunksize=4):
                    out.append(rec)
                    bar.update()
    finally:
        bar.close()
    return out


#: Bump when the content of a :class:`SceneRecord` changes (the cache key holds it).
RECORD_VERSION: int = 1


@functools.lru_cache(maxsize=1)
def _source_hash() -> str:
    """Hash of the package's source as imported, so a cached record is stale once any module
    outside ``giirs.reproduce`` changes (the reproduction modules only read the records; this
    module's :data:`RECORD_VERSION` covers the record's content)."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha1(str(RECORD_VERSION).encode())
    for path in sorted(root.rglob("*.py")):
        if "reproduce" in path.relative_to(root).parts:
            continue
        h.update(path.read_bytes())
    return h.hexdigest()[:12]


_source_hash()  # at import: the hash of the code this process runs


def _case_key(case: SingleStarCase) -> tuple:
    return (case.index, case.magnitude, case.sigma_n, case.y_frac, case.seed)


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
        Keep the records in ``cache_dir/records_<hash>.pkl`` and reuse them.
    """
    methods = tuple(methods)
    cache: dict = {}
    path = None
    if cache_dir is not None:
        # GIIRS_RECORD_CACHE_KEY pins the key, so that a series of reproductions shares one set
        # of records even if the source changes between them (the notes must then say so).
        key = os.environ.get("GIIRS_RECORD_CACHE_KEY") or _source_hash()
        path = Path(cache_dir) / f"records_{key}.pkl"
        if path.exists():
            try:
                cache = pickle.loads(path.read_bytes())
            except Exception:  # a truncated cache is recomputed, never trusted
                cache = {}
    todo = [c for c in cases
            if _case_key(c) not in cache or not _covers(cache[_case_key(c)], methods)]
    new = run_parallel(_CaseJob(methods), todo, progress=progress, workers=workers)
    for case, rec in zip(todo, new, strict=True):
        cache[_case_key(case)] = rec
    if path is not None and new:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_bytes(pickle.dumps(cache, protocol=pickle.HIGHEST_PROTOCOL))
        tmp.replace(path)
    return [cache[_case_key(c)] for c in cases]


def detection_counts(records: Iterable[SceneRecord], method: str) -> DetectionCounts:
    """TP / FP / FN of ``method`` summed over all frames of all records (DESIGN.md section 4)."""
    total = DetectionCounts()
    for rec in records:
        total += count_detections(rec.detections[method], rec.truth)
    return total


@dataclasses.dataclass(frozen=True)
class CentroidSummary:
    """Centroid errors over the frames where the estimator reports the target, and misses."""

    errors: CentroidErrors
    frames_missed: int
    frames_total: int
    sequences_missed: int
    sequences_total: int


def centroid_summary(records: Sequence[SceneRecord], estimator: str) -> CentroidSummary:
    """eps_x, eps_y, eps_o of ``estimator`` pooled over records, with missed frames/sequences.

    Only frames whose true position is on the detector count; an estimator misses a frame when
    it gives no finite position there, and a sequence when it misses all of its frames.
    """
    est, tru = [], []
    missed = total = seq_missed = 0
    for rec in records:
        on = np.all(np.isfinite(rec.true_xy), axis=1)
        e = rec.estimates[estimator][on]
        ok = np.all(np.isfinite(e), axis=1)
        est.append(e[ok])
        tru.append(rec.true_xy[on][ok])
        total += int(on.sum())
        missed += int((~ok).sum())
        seq_missed += int(not ok.any())
    err = centroid_errors(np.concatenate(est) if est else np.zeros((0, 2)),
                          np.concatenate(tru) if tru else np.zeros((0, 2)))
    return CentroidSummary(err, missed, total, seq_missed, len(records))


def crlb_summary(records: Sequence[SceneRecord]) -> CentroidErrors:
    """The eps an efficient unbiased estimator would reach on all frames of the records."""
    s = np.concatenate([r.crlb for r in records]) if records else np.zeros((0, 2))
    s = s[np.all(np.isfinite(s), axis=1)]
    return crlb_errors(s[:, 0], s[:, 1])


def paper_columns(groups: Mapping[float, Any], axis: Sequence[float],
                  table: Mapping[str, Mapping[str, Sequence[float]]]
                  ) -> dict[str, dict[str, list[float]]]:
    """The paper's figures for the columns of a run: ``table[method][metric]`` indexed by
    ``axis`` (e.g. the paper's sigma_n values), picked at the group keys of the run.

    Returns an empty dict when some group is not a column of the paper (a custom grid): the
    tables then show our figures only.
    """
    if not set(groups) <= set(axis):
        return {}
    pos = [list(axis).index(key) for key in groups]
    return {method: {metric: [values[p] for p in pos] for metric, values in metrics.items()}
            for method, metrics in table.items()}


def group_records(records: Sequence[SceneRecord], field: str) -> dict[float, list[SceneRecord]]:
    """Records grouped by a case field (``"sigma_n"``, ``"magnitude"``, ``"y_frac"``), sorted."""
    out: dict[float, list[SceneRecord]] = {}
    for rec in records:
        out.setdefault(float(rec.key[field]), []).append(rec)
    return dict(sorted(out.items()))


#: Row labels of the methods in the tables.
METHOD_LABELS: dict[str, str] = {
    "gpi": "GPI",
    "gpi_seg": "GPI on Eq. 6 frames",
    "paper": "Paper's method",
    "ours": "Ours (stack + PSF fit)",
    "com": "COM",
    "lsf": "Paper's method (COM + LSF)",
    "psf": "Ours (PSF fit)",
    "com_ours": "COM on our tracks",
}


def detection_rows(
    groups: dict[float, list[SceneRecord]],
    methods: Sequence[str],
    paper: dict[str, dict[str, Sequence[float]]],
    column: Callable[[float], str],
) -> dict[str, dict[str, float]]:
    """Rows ``"<method> eps_p (paper)"``, ``"... (ours)"`` etc. of a detection table, in %.

    ``paper[method]["eps_p"|"eps_r"]`` holds the paper's numbers in the order of ``groups``.
    """
    rows: dict[str, dict[str, float]] = {}
    for method in methods:
        label = METHOD_LABELS[method]
        counts = {g: detection_counts(recs, method) for g, recs in groups.items()}
        for ind in ("eps_p", "eps_r"):
            if method in paper:
                rows[f"{label} {ind} (paper)"] = {
                    column(g): v for g, v in zip(groups, paper[method][ind], strict=False)}
            tag = " (ours)" if method in paper else ""
            rows[f"{label} {ind}{tag}"] = {
                column(g): pct(c.precision if ind == "eps_p" else c.recall)
                for g, c in counts.items()}
        rows[f"{label} FP per frame"] = {
            column(g): c.fp / max(sum(len(r.truth) for r in groups[g]), 1)
            for g, c in counts.items()}
    rows["sequences"] = {column(g): float(len(recs)) for g, recs in groups.items()}
    return rows


def centroid_rows(
    groups: dict[float, list[SceneRecord]],
    paper: dict[str, dict[str, Sequence[float]]],
    column: Callable[[float], str],
    estimators: Sequence[str] = ("com", "lsf", "psf", "com_ours"),
) -> dict[str, dict[str, float]]:
    """Rows of a centroiding table (eps_x, eps_y, eps_o per estimator, CRLB, ratio, misses)."""
    rows: dict[str, dict[str, float]] = {}
    summaries = {e: {g: centroid_summary(recs, e) for g, recs in groups.items()}
                 for e in estimators}
    bounds = {g: crlb_summary(recs) for g, recs in groups.items()}
    for est in estimators:
        label = METHOD_LABELS[est]
        for ind in ("eps_x", "eps_y", "eps_o"):
            if est in paper:
                rows[f"{label} {ind} (paper)"] = {
                    column(g): v for g, v in zip(groups, paper[est][ind], strict=False)}
            tag = " (ours)" if est in paper else ""
            rows[f"{label} {ind}{tag}"] = {
                column(g): getattr(s.errors, ind) for g, s in summaries[est].items()}
    for ind in ("eps_x", "eps_y", "eps_o"):
        rows[f"CRLB {ind}"] = {column(g): getattr(b, ind) for g, b in bounds.items()}
    if "psf" in estimators:
        rows["Ours eps_o / CRLB eps_o"] = {
            column(g): summaries["psf"][g].errors.eps_o / bounds[g].eps_o for g in groups}
    if "lsf" in estimators:
        rows["Paper's method eps_o / CRLB eps_o"] = {
            column(g): summaries["lsf"][g].errors.eps_o / bounds[g].eps_o for g in groups}
    for est in estimators:
        label = METHOD_LABELS[est]
        rows[f"{label}: frames missed"] = {
            column(g): float(s.frames_missed) for g, s in summaries[est].items()}
        rows[f"{label}: sequences missed"] = {
            column(g): float(s.sequences_missed) for g, s in summaries[est].items()}
    rows["frames"] = {column(g): float(summaries[estimators[0]][g].frames_total) for g in groups}
    rows["sequences"] = {column(g): float(len(recs)) for g, recs in groups.items()}
    return rows


def _is_count_row(name: str) -> bool:
    return name in ("sequences", "frames") or name.endswith("missed")


def rows_to_frame(rows: dict[str, dict[str, float]], index_name: str = "row"):
    """A DataFrame with one row per entry of ``rows`` (columns in first-seen order); count rows
    (sequences, frames, misses) hold integers so that the markdown shows them as such."""
    import pandas as pd

    table = pd.DataFrame.from_dict(rows, orient="index").astype(object)
    for name in table.index:
        if _is_count_row(name):
            table.loc[name] = [int(v) if v == v else v for v in table.loc[name]]
    table.index.name = index_name
    return table


def cache_dir_for(out_dir: Path | None) -> Path | None:
    """Where :func:`run_cases` keeps its records for reproductions written to ``out_dir``."""
    return None if out_dir is None else Path(out_dir) / ".cache"
