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

from giirs.reproduce.common import DETECTION_METHODS
from giirs.reproduce.sweep import GroupedTable, Sample, Sweep, phase_sample
from giirs.reproduce.tables import detection_rows
from giirs.simulate.subsets import PAPER_SIGMAS

__all__ = ["PAPER_TABLE3", "MAGNITUDE", "SWEEP", "sample", "run"]

#: Magnitude of the star in Table 3.
MAGNITUDE: float = 6.5
#: Paper Table 3 (percent), columns sigma_n = 0, 2, ..., 10.
PAPER_TABLE3: dict[str, dict[str, tuple[float, ...]]] = {
    "gpi": {"eps_p": (100.00, 87.17, 63.32, 67.29, 68.95, 68.39),
            "eps_r": (100.00, 100.00, 100.00, 100.00, 99.90, 98.92)},
    "paper": {"eps_p": (100.00, 87.84, 85.74, 86.20, 85.65, 85.64),
              "eps_r": (100.00, 100.00, 100.00, 100.00, 99.99, 99.87)},
}


def sample(full: bool, seed: int, *, y_step: int = 20,
           sigmas: tuple[float, ...] = PAPER_SIGMAS) -> Sample:
    """The cases of Table 3: M = 6.5 at each sigma_n, all 100 y phases with ``full``
    (600 sequences).

    Parameters
    ----------
    full, seed
        As in :meth:`giirs.reproduce.sweep.Sweep.run`.
    y_step : int
        Every ``y_step``-th y phase when not ``full`` (default 20: 5 phases, 30 sequences).
    sigmas : tuple of float
        Noise levels (the paper's six by default).
    """
    return phase_sample([MAGNITUDE], sigmas, 1 if full else y_step, seed, f"M = {MAGNITUDE}")


SWEEP = Sweep(
    name="table3",
    title="Table 3: detection precision / recall vs sigma_n (M = 6.5)",
    sample=sample,
    methods=DETECTION_METHODS,
    table=GroupedTable("sigma_n", "sigma_n = {:g}", detection_rows, PAPER_SIGMAS, PAPER_TABLE3),
    notes=(
        "eps_p = TP / (TP + FP), eps_r = TP / (TP + FN) over all frames (1.5 px match, "
        "one-to-one); 'FP per frame' is the mean number of false detections per frame. GPI: "
        "row/column sums of each Eq. 5 frame, peaks above mean + 3 std, every row-column pair "
        "a detection at its Eq. 12 centre of mass. 'GPI on Eq. 6 frames' projects the "
        "segmented frames instead. 'Paper's method' is our implementation of the paper's "
        "detector (PipelineConfig.paper()); 'Ours' the default pipeline."
    ),
)
#: Reproduce Table 3 (:meth:`Sweep.run`; options of :func:`sample`).
run = SWEEP.run
