"""Paper Table 7: centroiding error versus the magnitude (all noise levels pooled).

The same cases, estimators and metric as :mod:`giirs.reproduce.table6`, grouped by magnitude
(each column pools every sigma_n and y phase of its magnitude).
"""

from __future__ import annotations

import functools

from giirs.reproduce.sweep import GroupedTable, Sweep
from giirs.reproduce.table6 import (
    CENTROID_METHODS,
    CENTROID_NOTES,
    SCURVE_NOTES,
    centroid_sample,
    centroid_table_rows,
    with_scurve,
)
from giirs.simulate.subsets import PAPER_MAGNITUDES

__all__ = ["PAPER_TABLE7", "SWEEP", "sample", "run"]

#: Paper Table 7, columns M = 3.5, 4.0, ..., 7.0.
PAPER_TABLE7: dict[str, dict[str, tuple[float, ...]]] = {
    "com": {"eps_x": (0.0817, 0.0810, 0.0812, 0.0796, 0.0781, 0.0811, 0.0830, 0.1159),
            "eps_y": (0.0529, 0.0549, 0.0577, 0.0605, 0.0686, 0.0806, 0.1015, 0.1884),
            "eps_o": (0.1022, 0.1029, 0.1050, 0.1059, 0.1114, 0.1240, 0.1444, 0.2406)},
    "lsf": {"eps_x": (0.0155, 0.0178, 0.0255, 0.0258, 0.0313, 0.0391, 0.0588, 0.0852),
            "eps_y": (0.0529, 0.0546, 0.0572, 0.0598, 0.0670, 0.0777, 0.0900, 0.1740),
            "eps_o": (0.0560, 0.0587, 0.0657, 0.0682, 0.0771, 0.0914, 0.1107, 0.2041)},
}



#: The cases of Table 7, those of Table 6: each column pools the noise levels (options of
#: :func:`giirs.reproduce.table6.centroid_sample`).
sample = functools.partial(centroid_sample, pooled="sigma_n")

SWEEP = Sweep(
    name="table7",
    title="Table 7: centroiding error vs magnitude (pixels)",
    sample=sample,
    methods=CENTROID_METHODS,
    table=GroupedTable("magnitude", "mag = {:.1f}", centroid_table_rows, PAPER_MAGNITUDES,
                       PAPER_TABLE7),
    notes=f"{CENTROID_NOTES} {SCURVE_NOTES}",
    estimates=with_scurve,
)
#: Reproduce Table 7 (:meth:`Sweep.run`; options of
#: :func:`giirs.reproduce.table6.centroid_sample`).
run = SWEEP.run
