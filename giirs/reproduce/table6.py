"""Paper Table 6: centroiding error versus the noise level (all magnitudes pooled).

Cases: the single-star subset, M = 3.5 .. 7.0, sigma_n = 0 .. 10, initial y 165 + {0.00 ..
0.99}; each column pools every magnitude and y phase of its sigma_n, as the paper appears to.
eps_x = mean |x_est - x_true| over the frames where the estimator reports the target star,
eps_y likewise, eps_o the mean Euclidean error (DESIGN.md section 4). Estimators:

* COM -- Eq. 12 from the paper's pipeline (``PipelineConfig.paper()``, frames it detects);
* Paper's method -- its COM + LSF positions (Eq. 13-14), same pipeline;
* Ours -- the trajectory-constrained PSF fit of ``PipelineConfig()``;
* COM on our tracks -- Eq. 12 at our detector's tracks (available where the paper's detector
  misses, e.g. at sigma_n = 0);
* Paper's method + S-curve -- its COM + LSF with the calibrated pixel-phase (S-curve) error of
  y removed (chapter Section 2.5; :mod:`giirs.reproduce.scurve_estimates`);
* CRLB -- the Cramer-Rao bound of the same PSF, energy, noise and exposure
  (``giirs.evaluate.trajectory_crlb``) on all frames: E|e| of an efficient unbiased estimator.
"""

from __future__ import annotations

import functools

import numpy as np

from giirs.reproduce.common import ESTIMATORS, SceneRecord, cache_dir_for
from giirs.reproduce.scurve_estimates import ESTIMATOR as SCURVE
from giirs.reproduce.scurve_estimates import add_scurve_estimates, scurve_calibration
from giirs.reproduce.sweep import GroupedTable, Sample, Sweep, random_phases
from giirs.reproduce.tables import centroid_rows
from giirs.simulate.subsets import PAPER_MAGNITUDES, PAPER_SIGMAS, PAPER_Y_FRACS, single_star_cases

__all__ = ["PAPER_TABLE6", "CENTROID_METHODS", "CENTROID_NOTES", "SCURVE_NOTES", "SWEEP",
           "centroid_cases",
           "centroid_table_rows", "with_scurve", "sample", "run"]

#: Pipelines the centroiding tables run (GPI gives no centroid of the target).
CENTROID_METHODS: tuple[str, ...] = ("paper", "ours")
#: Paper Table 6, columns sigma_n = 0, 2, ..., 10.
PAPER_TABLE6: dict[str, dict[str, tuple[float, ...]]] = {
    "com": {"eps_x": (0.0820, 0.0786, 0.0807, 0.0897, 0.1029, 0.1188),
            "eps_y": (0.0325, 0.0440, 0.0714, 0.0988, 0.1266, 0.1573),
            "eps_o": (0.0929, 0.0973, 0.1189, 0.1473, 0.1796, 0.2165)},
    "lsf": {"eps_x": (0.0171, 0.0298, 0.0417, 0.0558, 0.0680, 0.0785),
            "eps_y": (0.0323, 0.0361, 0.0561, 0.0786, 0.1010, 0.1265),
            "eps_o": (0.0389, 0.0519, 0.0765, 0.1043, 0.1305, 0.1594)},
}
#: How the centroiding numbers are computed (shared by Tables 6, 7 and Fig. 15).
CENTROID_NOTES: str = (
    "eps over the frames where each estimator reports the target (its misses are counted in "
    "the 'frames/sequences missed' rows); COM and 'Paper's method' come from "
    "PipelineConfig.paper() (Eq. 12 and Eq. 13-14), 'Ours' from PipelineConfig() (trajectory "
    "PSF fit), 'COM on our tracks' is Eq. 12 at our detector's tracks. CRLB: Cramer-Rao bound of "
    "the pixel-integrated, exposure-smeared Gaussian PSF (sigma 0.3 px) on the true straight "
    "track with the simulated per-frame energy (Eq. 19 x shading, known), sigma_n and 1/12 "
    "count^2 of rounding, each pixel's fixed noise unknown (giirs.evaluate.trajectory_crlb "
    "defaults); eps_x = sqrt(2/pi) sigma_x, eps_o = E|e| of the 2-D Gaussian, "
    "averaged over all frames."
)
#: What the S-curve rows of Tables 6 and 7 are.
SCURVE_NOTES: str = (
    "'Paper's method + S-curve': its COM + LSF with the pixel-phase error of y removed by the "
    "chapter's sine model (2.41), calibrated per (M, sigma_n) on simulated sequences of other "
    "seeds (giirs.starsensor.giirs_scurve; 8 y phases per cell, 40 with --full), with the "
    "catalogue magnitude and sigma_n."
)

#: The estimators of Tables 6 and 7: every evaluated one, the S-curve corrected paper's method
#: beside the paper's.
TABLE_ESTIMATORS: tuple[str, ...] = ("com", "lsf", SCURVE, "psf", "com_ours")
assert set(ESTIMATORS) <= set(TABLE_ESTIMATORS)
centroid_table_rows = functools.partial(centroid_rows, estimators=TABLE_ESTIMATORS)


def with_scurve(records: list[SceneRecord], sample: Sample, *, full: bool, seed: int,
                out_dir, workers: int | None) -> list[SceneRecord]:
    """The records with the S-curve corrected paper's method (``Sweep.estimates`` hook)."""
    magnitudes = {float(c.magnitude) for c in sample.cases}
    sigmas = {float(c.sigma_n) for c in sample.cases}
    calibration = scurve_calibration(
        magnitudes, sigmas, full=full, seed=seed, workers=workers,
        cache_dir=None if out_dir is None else cache_dir_for(out_dir))
    return add_scurve_estimates(records, calibration)


#: Second seed word of the draw of the y phases: a stream of its own, apart from the cases'.
PHASE_STREAM: int = 615


def centroid_cases(full: bool, seed: int, per_cell: int | None = 1,
                   magnitudes=PAPER_MAGNITUDES, sigmas=PAPER_SIGMAS):
    """The single-star cases of the centroiding tables.

    ``full``: the whole grid. Otherwise ``per_cell`` random y phases (drawn with ``seed``) in
    every (magnitude, sigma_n) cell, so that every column pools the same mix of cells.
    """
    cases = single_star_cases(magnitudes, sigmas, PAPER_Y_FRACS, seed=seed)
    if full or per_cell is None:
        return cases
    return random_phases(cases, per_cell, np.random.default_rng([seed, PHASE_STREAM]))


def centroid_sample(full: bool, seed: int, *, pooled: str, per_cell: int = 1,
                    magnitudes: tuple[float, ...] = PAPER_MAGNITUDES,
                    sigmas: tuple[float, ...] = PAPER_SIGMAS) -> Sample:
    """The cases of Tables 6 and 7 (:func:`centroid_cases`) and their description.

    Parameters
    ----------
    full, seed
        As in :meth:`giirs.reproduce.sweep.Sweep.run`: the whole grid (4800 sequences) with
        ``full``; ``seed`` also draws the phases.
    pooled : str
        The case field each column pools: ``"magnitude"`` (Table 6) or ``"sigma_n"``
        (Table 7).
    per_cell : int
        Random y phases per (magnitude, sigma_n) cell when not ``full`` (default 1: 48 cases).
    magnitudes, sigmas : tuple of float
        Grid axes (the paper's by default).
    """
    cases = centroid_cases(full, seed, per_cell, magnitudes, sigmas)
    what = "the full grid" if full else f"{per_cell} random y phase(s) per (M, sigma_n) cell"
    if pooled == "magnitude":
        span = f"magnitudes {magnitudes[0]}..{magnitudes[-1]}"
    elif pooled == "sigma_n":
        span = f"sigma_n {sigmas[0]:g}..{sigmas[-1]:g}"
    else:
        raise ValueError(f"pooled must be 'magnitude' or 'sigma_n', got {pooled!r}")
    return Sample(cases, f"{len(cases)} sequences ({what}; {span} pooled per column)")


#: The cases of Table 6: each column pools the magnitudes (options of :func:`centroid_sample`).
sample = functools.partial(centroid_sample, pooled="magnitude")

SWEEP = Sweep(
    name="table6",
    title="Table 6: centroiding error vs sigma_n (pixels)",
    sample=sample,
    methods=CENTROID_METHODS,
    table=GroupedTable("sigma_n", "sigma_n = {:g}", centroid_table_rows, PAPER_SIGMAS,
                       PAPER_TABLE6),
    notes=f"{CENTROID_NOTES} {SCURVE_NOTES}",
    estimates=with_scurve,
)
#: Reproduce Table 6 (:meth:`Sweep.run`; options of :func:`centroid_sample`).
run = SWEEP.run
