"""From evaluated records to table rows: detection counts, centroid errors, the paper beside ours.

Records (:class:`giirs.reproduce.common.SceneRecord`) are grouped by a case field
(:func:`group_records`); per group, :func:`detection_rows` gives precision, recall and false
positives per frame of each detection method, :func:`centroid_rows` eps_x, eps_y and eps_o of
each estimator with the Cramer-Rao bound beside. Where the paper has a figure for a group
(:func:`paper_columns`), the row ``"<method> <metric> (paper)"`` stands above ours
(``"... (ours)"``). :func:`rows_to_frame` makes the table.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from giirs.evaluate import (
    CentroidErrors,
    DetectionCounts,
    centroid_errors,
    count_detections,
    crlb_errors,
)
from giirs.reproduce.common import DETECTION_METHODS, ESTIMATORS, SceneRecord

__all__ = [
    "METHOD_LABELS",
    "CentroidSummary",
    "pct",
    "detection_counts",
    "centroid_summary",
    "crlb_summary",
    "group_records",
    "paper_columns",
    "detection_rows",
    "centroid_rows",
    "rows_to_frame",
]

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
    "lsf_scurve": "Paper's method + S-curve",
}
#: Metrics of the detection and centroiding tables.
DETECTION_METRICS: tuple[str, ...] = ("eps_p", "eps_r")
CENTROID_METRICS: tuple[str, ...] = ("eps_x", "eps_y", "eps_o")

Groups = Mapping[float, Sequence[SceneRecord]]
Paper = Mapping[str, Mapping[str, Sequence[float]]]


def pct(value: float) -> float:
    """A fraction as a percentage (NaN stays NaN)."""
    return 100.0 * value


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


def group_records(records: Iterable[SceneRecord], field: str) -> dict[float, list[SceneRecord]]:
    """Records grouped by a case field (``"sigma_n"``, ``"magnitude"``, ``"y_frac"``), sorted."""
    out: dict[float, list[SceneRecord]] = {}
    for rec in records:
        out.setdefault(float(rec.key[field]), []).append(rec)
    return dict(sorted(out.items()))


def paper_columns(groups: Mapping[float, Any], axis: Sequence[float], table: Paper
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


def _beside_paper(
    rows: dict[str, dict[str, float]], name: str, ours: Mapping[float, float],
    paper: Sequence[float] | None, column: Callable[[float], str],
) -> None:
    """Rows ``"<name> (paper)"`` and ``"<name> (ours)"``, or ``"<name>"`` alone when the paper
    has no figures for it (``paper`` None)."""
    if paper is not None:
        rows[f"{name} (paper)"] = {column(g): v for g, v in zip(ours, paper, strict=False)}
    rows[name + (" (ours)" if paper is not None else "")] = {
        column(g): v for g, v in ours.items()}


def detection_rows(
    groups: Groups, paper: Paper, column: Callable[[float], str],
    methods: Sequence[str] = DETECTION_METHODS,
) -> dict[str, dict[str, float]]:
    """Rows ``"<method> eps_p (paper)"``, ``"... (ours)"`` etc. of a detection table, in %.

    Parameters
    ----------
    groups : mapping
        Group key (a column) -> its records.
    paper : mapping
        ``paper[method]["eps_p"|"eps_r"]``: the paper's numbers in the order of ``groups``
        (:func:`paper_columns`).
    column : callable
        Column name of a group key.
    methods : sequence of str
        Detection methods of the records.
    """
    rows: dict[str, dict[str, float]] = {}
    for method in methods:
        label = METHOD_LABELS[method]
        counts = {g: detection_counts(recs, method) for g, recs in groups.items()}
        for ind in DETECTION_METRICS:
            ours = {g: pct(c.precision if ind == "eps_p" else c.recall) for g, c in counts.items()}
            _beside_paper(rows, f"{label} {ind}", ours,
                          paper[method][ind] if method in paper else None, column)
        rows[f"{label} FP per frame"] = {
            column(g): c.fp / max(sum(len(r.truth) for r in groups[g]), 1)
            for g, c in counts.items()}
    rows["sequences"] = {column(g): float(len(recs)) for g, recs in groups.items()}
    return rows


def centroid_rows(
    groups: Groups, paper: Paper, column: Callable[[float], str],
    estimators: Sequence[str] = ESTIMATORS,
) -> dict[str, dict[str, float]]:
    """Rows of a centroiding table (eps_x, eps_y, eps_o per estimator, CRLB, ratio, misses).

    Parameters as :func:`detection_rows`, with ``paper[estimator]["eps_x"|"eps_y"|"eps_o"]``.
    """
    rows: dict[str, dict[str, float]] = {}
    summaries = {e: {g: centroid_summary(recs, e) for g, recs in groups.items()}
                 for e in estimators}
    bounds = {g: crlb_summary(recs) for g, recs in groups.items()}
    for est in estimators:
        for ind in CENTROID_METRICS:
            ours = {g: getattr(s.errors, ind) for g, s in summaries[est].items()}
            _beside_paper(rows, f"{METHOD_LABELS[est]} {ind}", ours,
                          paper[est][ind] if est in paper else None, column)
    for ind in CENTROID_METRICS:
        rows[f"CRLB {ind}"] = {column(g): getattr(b, ind) for g, b in bounds.items()}
    for est, name in (("psf", "Ours"), ("lsf", "Paper's method")):
        if est in estimators:
            rows[f"{name} eps_o / CRLB eps_o"] = {
                column(g): summaries[est][g].errors.eps_o / bounds[g].eps_o for g in groups}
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


def rows_to_frame(rows: dict[str, dict[str, float]], index_name: str = "row") -> pd.DataFrame:
    """A DataFrame with one row per entry of ``rows`` (columns in first-seen order); count rows
    (sequences, frames, misses) hold integers so that the markdown shows them as such."""
    table = pd.DataFrame.from_dict(rows, orient="index").astype(object)
    for name in table.index:
        if _is_count_row(name):
            table.loc[name] = [int(v) if v == v else v for v in table.loc[name]]
    table.index.name = index_name
    return table
