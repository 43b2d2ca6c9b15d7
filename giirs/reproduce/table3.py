"""Paper Table 3: detection precision and recall versus the noise level (magnitude 6.5).

Cases: the single-star subset (Section IV-B-1) at M = 6.5, sigma_n = 0, 2, ..., 10, initial y
165 + {0.00 .. 0.99}. Per frame every reported position is a detection, a true positive within
1.5 px of the true position (DESIGN.md section 4); eps_p and eps_r pool the frames of all
sequences of a column. Methods: GPI per frame on the Eq. 5 frames (k = 3, ``giirs.gpi``), GPI on
the Eq. 6 segmented frames (a variant), the paper's method as implemented in
``PipelineConfig.paper()`` (line search in the Eq. 8 image; a frame reports the star when its
segmented image has signal in Phi_i) and ours (``PipelineConfig()``: co-moving stack detector,
the trajectory PSF fit reports every frame of an accepted track).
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
from giirs.simulate.subsets import PAPER_SIGMAS, PAPER_Y_FRACS, single_star_cases

__all__ = ["PAPER_TABLE3", "MAGNITUDE", "run"]

#: Magnitude of the star in Table 3.
MAGNITUDE: float = 6.5
#: Paper Table 3 (percent), columns sigma_n = 0, 2, ..., 10.
PAPER_TABLE3: dict[str, dict[str, tuple[float, ...]]] = {
    "gpi": {"eps_p": (100.00, 87.17, 63.32, 67.29, 68.95, 68.39),
            "eps_r": (100.00, 100.00, 100.00, 100.00, 99.90, 98.92)},
    "paper": {"eps_p": (100.00, 87.84, 85.74, 86.20, 85.65, 85.64),
              "eps_r": (100.00, 100.00, 100.00, 100.00, 99.99, 99.87)},
}


def run(
    *,
    full: bool = False,
    seed: int = 0,
    out_dir: Path | None = None,
    progress: bool = True,
    y_step: int = 20,
    sigmas: tuple[float, ...] = PAPER_SIGMAS,
    workers: int | None = None,
) -> Reproduction:
    """Reproduce Table 3.

    Parameters
    ----------
    full : bool
        All 100 y phases (600 sequences); otherwise every ``y_step``-th (default 20: 5 phases,
        30 sequences).
    seed : int
        Base seed of the cases.
    out_dir : Path, optional
        Output folder; its ``.cache`` keeps the evaluated cases for the other tables.
    progress : bool
        Progress bar.
    y_step : int
        Subsampling of the y phases when not ``full``.
    sigmas : tuple of float
        Noise levels (the paper's six by default).
    workers : int, optional
        Processes (default: 2 for >= 200 cases).
    """
    step = 1 if full else y_step
    cases = single_star_cases([MAGNITUDE], sigmas, PAPER_Y_FRACS, step=step, seed=seed)
    records = run_cases(cases, methods=DETECTION_METHODS, progress=progress, workers=workers,
                        cache_dir=cache_dir_for(out_dir))
    groups = group_records(records, "sigma_n")
    paper = paper_columns(groups, PAPER_SIGMAS, PAPER_TABLE3)
    rows = detection_rows(groups, DETECTION_METHODS, paper, lambda s: f"sigma_n = {s:g}")
    table = rows_to_frame(rows)
    n_y = len(PAPER_Y_FRACS[::step])
    phases = "all" if step == 1 else f"every {step}th"
    notes = (
        f"M = {MAGNITUDE}, {n_y} initial y phases per column ({phases} of 0.00..0.99), "
        f"{len(cases)} sequences of 24 frames, seed {seed}. eps_p = TP / (TP + FP), "
        "eps_r = TP / (TP + FN) over all frames (1.5 px match, one-to-one); 'FP per frame' "
        "is the mean number of false detections per frame. GPI: row/column sums of each "
        "Eq. 5 frame, peaks above mean + 3 std, every row-column pair a detection at its Eq. 12 "
        "centre of mass. 'GPI on Eq. 6 frames' projects the segmented frames instead. "
        "'Paper's method' is our implementation of the paper's detector "
        "(PipelineConfig.paper()); 'Ours' the default pipeline."
    )
    return Reproduction("table3", "Table 3: detection precision / recall vs sigma_n (M = 6.5)",
                        table, notes)
