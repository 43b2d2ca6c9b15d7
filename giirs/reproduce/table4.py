"""Paper Table 4: detection precision and recall versus the magnitude (sigma_n = 6).

Cases: the single-star subset at sigma_n = 6, M = 3.5, 4.0, ..., 7.0 and initial y
165 + {0.00 .. 0.99}; methods and metric as in :mod:`giirs.reproduce.table3`.
"""

from __future__ import annotations

from giirs.reproduce.common import DETECTION_METHODS
from giirs.reproduce.sweep import GroupedTable, Sample, Sweep, phase_sample
from giirs.reproduce.tables import detection_rows
from giirs.simulate.subsets import PAPER_MAGNITUDES

__all__ = ["PAPER_TABLE4", "SIGMA_N", "SWEEP", "sample", "run"]

#: Noise level of Table 4, counts.
SIGMA_N: float = 6.0
#: Paper Table 4 (percent), columns M = 3.5, 4.0, ..., 7.0.
PAPER_TABLE4: dict[str, dict[str, tuple[float, ...]]] = {
    "gpi": {"eps_p": (100.00, 100.00, 100.00, 96.46, 79.47, 66.67, 67.99, 64.34),
            "eps_r": (100.00,) * 8},
    "paper": {"eps_p": (100.00, 100.00, 100.00, 100.00, 100.00, 83.33, 89.89, 91.60),
              "eps_r": (100.00,) * 8},
}


def sample(full: bool, seed: int, *, y_step: int = 25,
           magnitudes: tuple[float, ...] = PAPER_MAGNITUDES) -> Sample:
    """The cases of Table 4: each magnitude at sigma_n = 6, all 100 y phases with ``full``
    (800 sequences).

    Parameters
    ----------
    full, seed
        As in :meth:`giirs.reproduce.sweep.Sweep.run`.
    y_step : int
        Every ``y_step``-th y phase when not ``full`` (default 25: 4 phases, 32 sequences).
    magnitudes : tuple of float
        Magnitudes (the paper's eight by default).
    """
    return phase_sample(magnitudes, [SIGMA_N], 1 if full else y_step, seed,
                        f"sigma_n = {SIGMA_N:g}")


SWEEP = Sweep(
    name="table4",
    title="Table 4: detection precision / recall vs magnitude (sigma_n = 6)",
    sample=sample,
    methods=DETECTION_METHODS,
    table=GroupedTable("magnitude", "mag = {:.1f}", detection_rows, PAPER_MAGNITUDES,
                       PAPER_TABLE4),
    notes="Metric and methods as in Table 3 (per-frame detections, 1.5 px one-to-one match; "
          "GPI k = 3).",
)
#: Reproduce Table 4 (:meth:`Sweep.run`; options of :func:`sample`).
run = SWEEP.run
