"""The "paper's method + S-curve" rows of Tables 6 and 7 (chapter Section 2.5 applied to GIIRS).

Along y a GIIRS track keeps one sub-pixel phase for the whole sequence (Fig. 15), so the
centre of mass's pixel-frequency error survives the Eq. 13-14 line fit whole. The chapter's
remedy is a calibrated S-curve: :func:`giirs.starsensor.giirs_scurve.calibrate_giirs` fits the
sine model (2.41) of the line's y error on simulated sequences of its own seeds (never those of
the tables), and :func:`~giirs.starsensor.giirs_scurve.correct_paper_track` removes it.

Here that correction is applied to each record's Eq. 12 centres of the paper's pipeline (the
``"com"`` estimates, NaN in the frames it does not detect), with the case's catalogue magnitude
and noise level, and kept where the paper's method reports the star (the frames of its
``"lsf"`` estimate): the estimator ``"lsf_scurve"``. Using the simulated sigma_n rather than the
measured one makes no visible difference (the calibration is smooth in sigma_n; the pipeline's
estimate ``extra["noise_sigma"]`` gives the same eps_y to 1e-4 px).

The calibration covers the tables' magnitudes and noise levels and is kept as JSON in the
output folder's ``.cache`` (keyed by its grid, phases, seed and the package's source), so
Tables 6 and 7 compute it once.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from giirs import instrument
from giirs.reproduce import cache
from giirs.reproduce.common import RECORD_VERSION, SceneRecord
from giirs.starsensor.giirs_scurve import calibrate_giirs, correct_paper_track
from giirs.starsensor.scurve import CalibrationError, ScurveCalibration

__all__ = ["ESTIMATOR", "SCURVE_PHASES", "SCURVE_PHASES_FULL", "scurve_calibration",
           "add_scurve_estimates"]

#: Name of the corrected estimator in the records and tables.
ESTIMATOR: str = "lsf_scurve"
#: y phases per (magnitude, sigma_n) cell of the calibration: enough for the three parameters
#: of the sine (2.41) on the small samples, a few seconds of simulation per table.
SCURVE_PHASES: int = 8
#: y phases per cell on the full grid: the calibration's own scatter then stays well below the
#: residual error it leaves (chapter experiment, Section 2.5.3).
SCURVE_PHASES_FULL: int = 40


def _calibration_path(cache_dir: Path, magnitudes: Sequence[float], sigmas: Sequence[float],
                      phases: int, seed: int) -> Path:
    grid = json.dumps([list(magnitudes), list(sigmas), phases, seed,
                       cache.cache_key(RECORD_VERSION)])
    return cache_dir / f"scurve_{hashlib.sha1(grid.encode()).hexdigest()[:12]}.json"


def scurve_calibration(magnitudes: Sequence[float], sigmas: Sequence[float], *, full: bool,
                       seed: int, cache_dir: Path | None, workers: int | None
                       ) -> ScurveCalibration:
    """The S-curve calibration of the paper's COM + LSF for the tables' grid.

    Parameters
    ----------
    magnitudes, sigmas : sequence of float
        The cells the tables use (the calibration interpolates between its grid points only).
    full : bool
        :data:`SCURVE_PHASES_FULL` phases per cell instead of :data:`SCURVE_PHASES`.
    seed : int
        The tables' base seed (the calibration's cases use seeds apart from it).
    cache_dir : Path or None
        Where to keep and look for the calibration (None: compute it, keep nothing).
    workers : int or None
        Processes (None: 2).

    Returns
    -------
    ScurveCalibration
    """
    mags = sorted({float(m) for m in magnitudes})
    sigs = sorted({float(s) for s in sigmas})
    phases = SCURVE_PHASES_FULL if full else SCURVE_PHASES
    path = None if cache_dir is None else _calibration_path(Path(cache_dir), mags, sigs,
                                                            phases, seed)
    if path is not None and path.exists():
        try:
            return ScurveCalibration.read(path)
        except CalibrationError as exc:  # a damaged cache is recomputed, never trusted
            warnings.warn(f"{exc}; computing the S-curve calibration again", stacklevel=2)
    calibration = calibrate_giirs(mags, sigs, phases=phases, seed=seed,
                                  workers=2 if workers is None else workers)
    if path is not None:
        calibration.write(path)
    return calibration


def add_scurve_estimates(records: Sequence[SceneRecord], calibration: ScurveCalibration
                         ) -> list[SceneRecord]:
    """Copies of the records with the ``"lsf_scurve"`` estimate of the target added.

    Parameters
    ----------
    records : sequence of SceneRecord
        Single-star records evaluated with the paper's pipeline (``"com"`` and ``"lsf"``).
    calibration : ScurveCalibration
        From :func:`scurve_calibration`, covering the records' magnitudes and sigma_n.

    Returns
    -------
    list of SceneRecord
        ``estimates["lsf_scurve"]``: (C, 2), NaN where the paper's method does not report the
        star (or reports fewer frames than a line needs).
    """
    out = []
    for rec in records:
        com, lsf = rec.estimates["com"], rec.estimates["lsf"]
        corrected = np.full_like(lsf, np.nan)
        reported = np.all(np.isfinite(lsf), axis=1)
        if np.all(np.isfinite(com), axis=1).sum() >= 3:
            times = np.arange(len(com)) / instrument.FRAME_RATE_HZ
            line = correct_paper_track(times, com[:, 0], com[:, 1],
                                       magnitude=float(rec.key["magnitude"]),
                                       sigma_n=float(rec.key["sigma_n"]),
                                       calibration=calibration, axes=("y",))
            corrected[reported] = np.stack(line.at(times), axis=1)[reported]
        out.append(dataclasses.replace(rec, estimates={**rec.estimates, ESTIMATOR: corrected}))
    return out
