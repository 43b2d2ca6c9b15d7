"""The S-curve of the GIIRS pipeline's centre of mass (Eq. 12), and its correction.

Along y a GIIRS track keeps one sub-pixel phase for the whole sequence (the paper's Fig. 15),
so the centre of mass's pixel-frequency error does not average out in the Eq. 13-14 line fit:
the paper's COM + LSF y carries it whole (0.034 px mean at sigma_n = 0 for the pixel-integrated
Gaussian of sigma 0.3 px). Along x the spot drifts 0.43 px per frame and the line fit averages
most of it. This module calibrates the chapter's sine model (2.41, ``giirs.starsensor.scurve``)
for both axes the way the chapter's laboratory does, but on simulated sequences: stars at known
sub-pixel phases (``giirs.simulate``), measured by the pipeline itself, one calibration cell per
magnitude and noise level, and corrects the paper's COM + LSF with it (y: the line's y, which
keeps the sequence's one phase; x: optionally each frame's centre of mass).

The noise matters as well as the PSF: Eq. 5 clips the denoised frames at 0, and the clipped
noise in the 3 x 3 region pulls the centre of mass further towards the region's central pixel,
where the pixel-phase error already points, so the S-curve deepens as sigma_n grows and the
star fades (at M 6, sigma_n 6 its amplitude is 0.09 px against 0.054 px without noise).
Hence a grid over (magnitude, sigma_n).

The calibration runs ``PipelineConfig(refine="lsf")`` (the co-moving detector), whose Eq. 12
values are those of ``PipelineConfig.paper()`` wherever both report a frame (same region, same
arithmetic), at a sixth of the cost.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
from collections.abc import Sequence

import numpy as np

from giirs import instrument
from giirs.evaluate import nearest_star
from giirs.fit import LineFit, fit_track_lsf
from giirs.parallel import parallel_map
from giirs.starsensor.scurve import ScurveCalibration, fit_sine, pixel_phase
from giirs.truth import Truth

__all__ = [
    "CALIBRATION_SEED_OFFSET",
    "CaseErrors",
    "target_errors",
    "calibrate_giirs",
    "correct_paper_track",
    "flux_magnitude",
]

#: Added to the base seed of the calibration's cases, so that they never share noise with the
#: tables' cases (whose seeds are the base seed itself).
CALIBRATION_SEED_OFFSET: int = 7919


def matched_star(result, truth: Truth):
    """The reported star that is the truth's first star (:func:`giirs.evaluate.nearest_star`)."""
    star = truth.stars[0]
    return nearest_star(result.stars, np.stack([star.x, star.y], axis=1))


def _truth_at(truth: Truth, t: float) -> tuple[float, float]:
    """The first star's true (x, y) at time ``t`` (its straight track fitted to the frames)."""
    times = np.asarray(truth.times)
    star = truth.stars[0]
    return (float(np.polyval(np.polyfit(times, star.x, 1), t)),
            float(np.polyval(np.polyfit(times, star.y, 1), t)))


@dataclasses.dataclass(frozen=True)
class CaseErrors:
    """Measured and true positions of one simulated sequence's star.

    Attributes
    ----------
    frames : ndarray, shape (k, 4)
        Per reported frame: x_com, y_com (Eq. 12) and the true x, y, pixels.
    line_y, true_y : float
        The Eq. 13-14 line's y at its t_ref and the true y then, pixels (NaN if no line).
    """

    frames: np.ndarray
    line_y: float
    true_y: float


def target_errors(case) -> CaseErrors:
    """Simulate one single-star case and measure its Eq. 12 centres and Eq. 13-14 line.

    Parameters
    ----------
    case : giirs.simulate.SingleStarCase

    Returns
    -------
    CaseErrors
        Empty frames and NaN line when the pipeline does not report the star.
    """
    from giirs.pipeline import PipelineConfig, process
    from giirs.simulate import simulate_single_star

    sequence, truth = simulate_single_star(case)
    star = matched_star(process(sequence, PipelineConfig(refine="lsf")), truth)
    if star is None:
        return CaseErrors(np.zeros((0, 4)), float("nan"), float("nan"))
    rows = np.array([(f.x_com, f.y_com, truth.stars[0].x[f.i], truth.stars[0].y[f.i])
                     for f in star.frames if f.x_com is not None and f.y_com is not None],
                    dtype=float).reshape(-1, 4)
    return CaseErrors(rows, float(star.fit.y0), _truth_at(truth, star.fit.t_ref)[1])


def calibrate_giirs(
    magnitudes: Sequence[float] = (3.5, 4.0, 4.5, 5.0, 5.5, 6.0, 6.5, 7.0),
    sigmas: Sequence[float] = (0.0, 2.0, 4.0, 6.0, 8.0, 10.0),
    *,
    phases: int = 20,
    seed: int = 0,
    workers: int = 1,
) -> ScurveCalibration:
    """Calibrate the sine model (2.41) of the pipeline's errors on simulated GIIRS sequences.

    Each (magnitude, sigma_n) cell simulates ``phases`` single-star sequences with initial y
    phases (k + 1/2) / phases (``giirs.simulate.simulate_single_star``: the PSF of sigma 0.3 px
    smeared by the drift during the exposure, the simulator's fixed noise) and runs the
    pipeline. Axis ``"x"``: each frame's x_com - x against the phase of x_com (the 24 frames
    of a sequence sweep it). Axis ``"y"``: the Eq. 13-14 line's y - the true y at t_ref
    against the phase of the line's y (one per sequence): the y that is corrected. Both are
    against the measured phase (``reference="measured"``): with noise the error curve of
    Eq. 12 in the true phase reaches 2 pi |A| > 0.9 (0.15 px at M 7, sigma_n 10) and cannot be
    inverted, while the curve in the measured phase is the least-squares correction.

    Parameters
    ----------
    magnitudes, sigmas : sequences of float
        Grid (default: the paper's single-star subset, Section IV-B-1).
    phases : int
        y phases per cell.
    seed : int
        Base seed; the cases use ``seed + CALIBRATION_SEED_OFFSET``.
    workers : int
        Processes.

    Returns
    -------
    ScurveCalibration
        ``built_from`` records the grid, seeds, date and version.
    """
    from giirs import __version__
    from giirs.simulate import SingleStarCase

    mags, sigs = [float(m) for m in magnitudes], [float(s) for s in sigmas]
    cases = [SingleStarCase(index=(a * len(sigs) + b) * phases + k, magnitude=m, sigma_n=s,
                            y_frac=(k + 0.5) / phases, seed=seed + CALIBRATION_SEED_OFFSET)
             for a, m in enumerate(mags) for b, s in enumerate(sigs) for k in range(phases)]
    measured = parallel_map(target_errors, cases, workers=workers)
    fits: dict[str, list[list]] = {"x": [], "y": []}
    for a in range(len(mags)):
        rows_x, rows_y = [], []
        for b in range(len(sigs)):
            cell = measured[(a * len(sigs) + b) * phases:(a * len(sigs) + b + 1) * phases]
            frames = np.concatenate([c.frames for c in cell])
            line = np.array([(c.line_y, c.true_y) for c in cell])
            line = line[np.isfinite(line).all(axis=1)]
            if len(line) < 3:
                raise ValueError(f"cannot calibrate M = {mags[a]}, sigma_n = {sigs[b]}: the "
                                 f"pipeline reported the star in {len(line)} of {phases} "
                                 "sequences")
            rows_x.append(fit_sine(pixel_phase(frames[:, 0]), frames[:, 0] - frames[:, 2]))
            rows_y.append(fit_sine(pixel_phase(line[:, 0]), line[:, 0] - line[:, 1]))
        fits["x"].append(rows_x)
        fits["y"].append(rows_y)
    built = {
        "what": "giirs.pipeline on giirs.simulate single-star sequences; x: per-frame Eq. 12 "
                "x_com; y: the Eq. 13-14 line's y at t_ref",
        "psf_sigma_px": instrument.PSF_SIGMA_PX,
        "exposure_s": 1.0 / instrument.FRAME_RATE_HZ,
        "phases_per_cell": phases,
        "seed": seed + CALIBRATION_SEED_OFFSET,
        "created": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "giirs_version": __version__,
        "rms_error_px": {k: [[f.rms_error for f in row] for row in v] for k, v in fits.items()},
        "rms_residual_px": {k: [[f.rms_residual for f in row] for row in v]
                            for k, v in fits.items()},
    }
    return ScurveCalibration.from_fits(mags, sigs, fits, reference="measured", built_from=built)


def flux_magnitude(flux: np.ndarray | float) -> np.ndarray:
    """Magnitude of a spot from its measured energy, by Eq. 19 inverted (NaN for flux <= 0)."""
    flux = np.asarray(flux, dtype=float)
    return np.where(flux > 0, instrument.magnitude_from_energy(np.where(flux > 0, flux, 1.0)),
                    np.nan)


def correct_paper_track(
    times: np.ndarray,
    x_com: np.ndarray,
    y_com: np.ndarray,
    *,
    magnitude: float,
    sigma_n: float,
    calibration: ScurveCalibration,
    axes: tuple[str, ...] = ("x", "y"),
) -> LineFit:
    """The paper's COM + LSF (Eq. 12-14) with the calibrated S-curve removed.

    x: each frame's centre of mass is corrected, then the line is fitted (Eq. 13-14); y: the
    fitted line's y is corrected (the calibration's ``"y"`` is that of the line, see
    :func:`calibrate_giirs`).

    Parameters
    ----------
    times : ndarray, shape (C,)
        Frame times, seconds.
    x_com, y_com : ndarray, shape (C,)
        The paper pipeline's per-frame Eq. 12 positions (``frames[*].x_com, y_com``), NaN in
        the frames it does not report.
    magnitude : float
        The star's magnitude (catalogue, or :func:`flux_magnitude` of its flux).
    sigma_n : float
        The sequence's pixel noise, counts (``result.extra["noise_sigma"]``).
    calibration : ScurveCalibration
        From :func:`calibrate_giirs` (or ``ScurveCalibration.read``).
    axes : tuple of str
        The axes to correct.

    Returns
    -------
    giirs.fit.LineFit
        ``.at(times)`` gives the corrected per-frame positions.
    """
    x = np.asarray(x_com, float)
    if "x" in axes:
        x = calibration.correct(x, "x", magnitude, sigma_n)
    line = fit_track_lsf(np.asarray(times, float), x, np.asarray(y_com, float))
    if "y" not in axes:
        return line
    y0 = float(calibration.correct(line.y0, "y", magnitude, sigma_n))
    return dataclasses.replace(line, y0=y0, residual_y=line.residual_y - (y0 - line.y0))
