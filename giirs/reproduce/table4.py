"""Paper Table 4: detection precision and recall versus the magnitude (sigma_n = 6).

Cases: the single-star subset at sigma_n = 6, M = 3.5, 4.0, ..., 7.0 and initial y
165 + {0.00 .. 0.99}; methods and metric as in :mod:`giirs.reproduce.table3`.
"""

from __future__ import annotations

from pathlib import Path

from giirs.reproduce import Reproduction
from giirs.reproduce.common import (
    DETECTION_METHODS,
    cache_dir_for,
    detection_rows,
    group_records,
    paper_columns,
    rows_to_frame,
    run_cases,
)
from giirs.simulate.subsets import PAPER_MAGNITUDES, PAPER_Y_FRACS, single_star_cases

__all__ = ["PAPER_TABLE4", "SIGMA_N", "run"]

#: Noise level of Table 4, counts.
SIGMA_N: float = 6.0
#: Paper Table 4 (percent), columns M = 3.5, 4.0, ..., 7.0.
PAPER_TABLE4: dict[str, dict[str, tuple[float, ...]]] = {
    "gpi": {"eps_p": (100.00, 100.00, 100.00, 96.46, 79.47, 66.67, 67.99, 64.34),
            "eps_r": (100.00,) * 8},
    "paper": {"eps_p": (100.00, 100.00, 100.00, 100.00, 100.00, 83.33, 89.89, 91.60),
              "eps_r": (100.00,) * 8},
}


def run(
    *,
    full: bool = False,
    seed: int = 0,
    out_dir: Path | None = None,
    progress: bool = True,
    y_step: int = 25,
    magnitudes: tuple[float, ...] = PAPER_MAGNITUDES,
    workers: int | None = None,
) -> Reproduction:
    """Reproduce Table 4.

    Parameters
    ----------
    full : bool
        All 100 y phases (800 sequences); otherwise every ``y_step``-th (default 25: 4 phases,
        32 sequences).
    seed, out_dir, progress, workers
        As in :func:`giirs.reproduce.table3.run`.
    y_step : int
        Subsampling of the y phases when not ``full``.
    magnitudes : tuple of float
        Magnitudes (the paper's eight by default).
    """
    step = 1 if full else y_step
    cases = single_star_cases(magnitudes, [SIGMA_N], PAPER_Y_FRACS, step=step, seed=seed)
    records = run_cases(cases, methods=DETECTION_METHODS, progress=progress, workers=workers,
                        cache_dir=cache_dir_for(out_dir))
    groups = group_records(records, "magnitude")
    paper = paper_columns(groups, PAPER_MAGNITUDES, PAPER_TABLE4)
    rows = detection_rows(groups, DETECTION_METHODS, paper, lambda m: f"mag = {m:.1f}")
    table = rows_to_frame(rows)
    n_y = len(PAPER_Y_FRACS[::step])
    phases = "all" if step == 1 else f"every {step}th"
    notes = (
        f"sigma_n = {SIGMA_N:g}, {n_y} initial y phases per column ({phases} of 0.00..0.99), "
        f"{len(cases)} sequences of 24 frames, seed {seed}. Metric and methods as in Table 3 "
        "(per-frame detections, 1.5 px one-to-one match; GPI k = 3)."
    )
    return Reproduction("table4", "Table 4: detection precision / recall vs magnitude "
                        "(sigma_n = 6)", table, notes)
