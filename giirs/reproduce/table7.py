"""Paper Table 7: centroiding error versus the magnitude (all noise levels pooled).

The same cases, estimators and metric as :mod:`giirs.reproduce.table6`, grouped by magnitude
(each column pools every sigma_n and y phase of its magnitude).
"""

from __future__ import annotations

from pathlib import Path

from giirs.reproduce import Reproduction
from giirs.reproduce.common import (
    cache_dir_for,
    centroid_rows,
    group_records,
    paper_columns,
    rows_to_frame,
    run_cases,
)
from giirs.reproduce.table6 import CENTROID_METHODS, CENTROID_NOTES, centroid_cases
from giirs.simulate.subsets import PAPER_MAGNITUDES, PAPER_SIGMAS

__all__ = ["PAPER_TABLE7", "run"]

#: Paper Table 7, columns M = 3.5, 4.0, ..., 7.0.
PAPER_TABLE7: dict[str, dict[str, tuple[float, ...]]] = {
    "com": {"eps_x": (0.0817, 0.0810, 0.0812, 0.0796, 0.0781, 0.0811, 0.0830, 0.1159),
            "eps_y": (0.0529, 0.0549, 0.0577, 0.0605, 0.0686, 0.0806, 0.1015, 0.1884),
            "eps_o": (0.1022, 0.1029, 0.1050, 0.1059, 0.1114, 0.1240, 0.1444, 0.2406)},
    "lsf": {"eps_x": (0.0155, 0.0178, 0.0255, 0.0258, 0.0313, 0.0391, 0.0588, 0.0852),
            "eps_y": (0.0529, 0.0546, 0.0572, 0.0598, 0.0670, 0.0777, 0.0900, 0.1740),
            "eps_o": (0.0560, 0.0587, 0.0657, 0.0682, 0.0771, 0.0914, 0.1107, 0.2041)},
}


def run(
    *,
    full: bool = False,
    seed: int = 0,
    out_dir: Path | None = None,
    progress: bool = True,
    per_cell: int = 1,
    magnitudes: tuple[float, ...] = PAPER_MAGNITUDES,
    sigmas: tuple[float, ...] = PAPER_SIGMAS,
    workers: int | None = None,
) -> Reproduction:
    """Reproduce Table 7 (parameters as :func:`giirs.reproduce.table6.run`)."""
    cases = centroid_cases(full, seed, per_cell, magnitudes, sigmas)
    records = run_cases(cases, methods=CENTROID_METHODS, progress=progress, workers=workers,
                        cache_dir=cache_dir_for(out_dir))
    groups = group_records(records, "magnitude")
    paper = paper_columns(groups, PAPER_MAGNITUDES, PAPER_TABLE7)
    table = rows_to_frame(centroid_rows(groups, paper, lambda m: f"mag = {m:.1f}"))
    what = "the full grid" if full else f"{per_cell} random y phase(s) per (M, sigma_n) cell"
    notes = (f"{len(cases)} sequences ({what}; sigma_n {sigmas[0]:g}..{sigmas[-1]:g} pooled per "
             f"column), seed {seed}. " + CENTROID_NOTES)
    return Reproduction("table7", "Table 7: centroiding error vs magnitude (pixels)", table,
                        notes)
