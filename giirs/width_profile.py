"""The joint likelihood of a PSF's shape over many stars: pooled widths and held fits' profiles.

A calibration (:mod:`giirs.psf_calibration`) pools every star's own width estimate by its
information (:func:`pool_widths`, :func:`circular_width`), one Gauss-Newton step of the joint
likelihood in which the widths are common: exact when each estimate is Gaussian about the
truth. A y width from one sequence is not
(the track keeps one sub-pixel y phase, and at most phases the y width and the y position
change the pixels alike), and for a narrow PSF the pooled y width lands several standard
errors from the joint likelihood's maximum (0.2048 +- 0.0011 px for a 0.20 px Gaussian,
docs/psf_mismatch.md). Here that maximum is found directly: every star's region is fitted
again with the widths held, and the chi-square summed over the stars is minimised over the y
width by parabolas through three widths a standard error apart, moved until the minimum lies
between them (:func:`profile_y_width`); a tilted ellipse's correlation and widths likewise
(:func:`profile_tilted`), on a uniform sample of the stars (:class:`StarSample`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence as Seq
from typing import Any

import numpy as np

from giirs import instrument
from giirs.fit import LineFit, PsfFitConfig, fit_track_psf
from giirs.geometry import on_detector
from giirs.noise_stats import temporal_noise_sigma
from giirs.tracks import roi_for_track

__all__ = ["StarRegion", "star_region", "summed_chi2", "profile_y_width", "parabola_minimum",
           "pool_widths", "circular_width", "StarSample", "SAMPLE_SEED",
           "profile_tilted", "CORRELATION_STEP", "MAX_CORRELATION", "WIDTH_STEP_PX",
           "TILT_ROUNDS",
           "PROFILE_MAX_MOVES", "PROFILE_STEP_TOLERANCE"]

#: Parabolas tried before the profile gives up (its minimum not between its three widths):
#: the pooled width then stands.
PROFILE_MAX_MOVES = 6
#: The held fits of the profile iterate until their steps are below this fraction of a
#: standard error (the pipeline's 0.05 leaves a chi-square error of up to ~0.25 a star, which
#: summed over the stars would blur a parabola whose unit is one).
PROFILE_STEP_TOLERANCE = 1e-3
#: Seed of the profiles' star sample (:class:`StarSample`: a calibration is reproducible from
#: its inputs).
SAMPLE_SEED = 20001
#: First step of the correlation's profile: a few standard errors of it for a day's stars.
CORRELATION_STEP = 0.05
#: Correlations beyond this are not searched: the ellipse would be a line.
MAX_CORRELATION = 0.9
#: First step of a tilted Gaussian's widths in their profiles, pixels: the axis-aligned widths
#: of an ellipse at an angle are a few thousandths of a pixel off.
WIDTH_STEP_PX = 0.002
#: Rounds of the widths' and the correlation's profiles in turn (the second moves them by a
#: tenth of the first's steps on the test ellipse, docs/psf_mismatch.md).
TILT_ROUNDS = 2


@dataclasses.dataclass(frozen=True, eq=False)
class StarRegion:
    """What one star's held fit needs, cut from its sequence (the sequence can go).

    Attributes
    ----------
    cube : ndarray, shape (C, h, w)
        Raw frames of the star's region, counts.
    origin : (int, int)
        Detector (x, y) of ``cube[:, 0, 0]``.
    times : ndarray, shape (C,)
        Frame times, seconds.
    init : LineFit
        Starting trajectory (the star's fit in the calibration's first pass).
    frames : ndarray of bool, shape (C,)
        Frames in which the track is on the detector.
    noise_sigma : float
        Per-pixel noise of the sequence, counts (:func:`giirs.noise_stats.temporal_noise_sigma`).
    exposure : float
        Exposure time, seconds (the frame period: what the pipeline takes when the fit's
        configuration leaves it open).
    """

    cube: np.ndarray
    origin: tuple[int, int]
    times: np.ndarray
    init: LineFit
    frames: np.ndarray
    noise_sigma: float
    exposure: float


def star_region(sequence, fit, noise_sigma: float | None = None) -> StarRegion:
    """The region of a fitted star's track in ``sequence`` (a ``giirs.sequence.Sequence``;
    ``fit`` a ``giirs.result.TrajectoryFit``), as the pipeline cuts it for its PSF fit."""
    times = np.asarray(sequence.times, float)
    x, y = fit.at(times)
    shape = sequence.frames.shape[1:]
    roi = roi_for_track(x, y, shape)
    init = LineFit.unmeasured(fit, times.size)
    if noise_sigma is None:
        noise_sigma = temporal_noise_sigma(sequence.frames)
    return StarRegion(np.array(roi.cut(sequence.frames)), roi.origin, times, init,
                      on_detector(x, y, shape), max(float(noise_sigma), instrument.ROUNDING_SIGMA),
                      1.0 / float(sequence.frame_rate))


def summed_chi2(regions: Seq[StarRegion], psf: PsfFitConfig,
                saturation: float | None = None) -> float:
    """Chi-square of every region's fit with the widths of ``psf`` held, summed (noise units);
    NaN when a fit fails."""
    held = dataclasses.replace(psf, psf_mode="fixed", width_test_chi2=None, halo_test_chi2=None,
                               outlier_chi2=math.inf, step_tolerance=PROFILE_STEP_TOLERANCE)
    total = 0.0
    for r in regions:
        try:
            fit = fit_track_psf(r.cube, r.times, r.init, origin=r.origin,
                                noise_sigma=r.noise_sigma,
                                config=held if held.exposure is not None
                                else dataclasses.replace(held, exposure=r.exposure),
                                frames_mask=r.frames, saturation=saturation)
        except (ValueError, np.linalg.LinAlgError):
            return float("nan")
        if not (fit.success and math.isfinite(fit.chi2)):
            return float("nan")
        total += float(fit.chi2)
    return total


def parabola_minimum(chi2, centre: float, step: float, lower: float = -math.inf,
                     upper: float = math.inf) -> tuple[float, float] | None:
    """Where a chi-square function of one parameter is least, by parabolas through three
    values ``step`` apart, moved (at most two steps at a time) until the minimum lies between
    them.

    Returns
    -------
    (float, float) or None
        The minimum and sqrt(2 / curvature), where the chi-square has grown by one; None when
        no parabola has its minimum between its three values within :data:`PROFILE_MAX_MOVES`
        moves, or a value would leave (lower, upper).
    """
    for _ in range(PROFILE_MAX_MOVES):
        if centre - step <= lower or centre + step >= upper:
            return None
        a, b, c = chi2(centre - step), chi2(centre), chi2(centre + step)
        second = a - 2.0 * b + c
        if not (math.isfinite(second) and second > 0):
            return None
        vertex = 0.5 * step * (a - c) / second  # offset of the parabola's minimum
        if abs(vertex) <= step:
            return centre + vertex, step * math.sqrt(2.0 / second)
        centre += math.copysign(2.0 * step, vertex)
    return None


def profile_y_width(regions: Seq[StarRegion], psf: PsfFitConfig, sigma_y: float, error: float,
                    saturation: float | None = None) -> tuple[float, float] | None:
    """The y width where the summed chi-square of the held fits is least, and its error.

    Parameters
    ----------
    regions : sequence of StarRegion
    psf : PsfFitConfig
        The fit; its ``sigma_psf`` (the x width) is held throughout.
    sigma_y, error : float
        The pooled y width and its standard error, pixels: the first parabola's middle and
        step.
    saturation : float, optional

    Returns
    -------
    (float, float) or None
        The minimum and sqrt(2 / curvature), the width where the chi-square has grown by
        one, pixels; None when no parabola through three widths has its minimum between them
        within :data:`PROFILE_MAX_MOVES` (the pooled width then stands).
    """
    if not regions or not (error > 0 and sigma_y > 2 * error):
        return None
    memo: dict[float, float] = {}

    def chi2(s: float) -> float:
        if s not in memo:
            memo[s] = summed_chi2(regions, dataclasses.replace(psf, sigma_y_psf=s), saturation)
        return memo[s]

    return parabola_minimum(chi2, sigma_y, error, lower=0.0)


def profile_tilted(regions: Seq[StarRegion], psf: PsfFitConfig, sigma_x: float,
                   sigma_y: float, smear_px: float, saturation: float | None = None,
                   width_step: float = WIDTH_STEP_PX) -> dict[str, float] | None:
    """A tilted Gaussian PSF (correlated x and y: an ellipse at an angle) where the summed
    chi-square of the held fits is least, each fit holding the Gaussian's effective PSF
    (:class:`giirs.epsf.HeldPsf`).

    An axis-aligned Gaussian leaves an ellipse's tilt out: the y profile then depends on the
    x phase, which the drift samples within every sequence, so the tilt is known from the
    data where a free y profile is not. The correlation is found first, with the widths the
    axis-aligned pooling gave; then the x width, the y width and the correlation in turn
    (:func:`parabola_minimum` of each, the others held), ``TILT_ROUNDS`` times, since the
    axis-aligned widths are those of a wrong model.

    Returns
    -------
    dict or None
        ``sigma_x``, ``sigma_y``, ``correlation`` and their standard errors (``*_err``,
        each with the others held), and ``chi2_saved`` against the axis-aligned Gaussian of
        the starting widths; None when the first profile of the correlation finds no minimum.
    """
    from giirs.epsf import HeldPsf

    if not regions:
        return None
    memo: dict[tuple[float, float, float], float] = {}

    def chi2(sx: float, sy: float, rho: float) -> float:
        key = (float(sx), float(sy), float(rho))
        if key not in memo:
            tilted = HeldPsf("gaussian", float(smear_px), *key)
            held = dataclasses.replace(psf, psf_mode="fixed", epsf=tilted)
            memo[key] = summed_chi2(regions, held, saturation)
        return memo[key]

    p = {"sigma_x": float(sigma_x), "sigma_y": float(sigma_y), "correlation": 0.0}
    errors: dict[str, float] = {}
    order = ["correlation"] + ["sigma_x", "sigma_y", "correlation"] * TILT_ROUNDS
    for k, name in enumerate(order):
        def along(value: float, name: str = name) -> float:
            return chi2(**{"sx": p["sigma_x"], "sy": p["sigma_y"], "rho": p["correlation"],
                           **{{"sigma_x": "sx", "sigma_y": "sy", "correlation": "rho"}[name]:
                              value}})

        limits = (-MAX_CORRELATION, MAX_CORRELATION) if name == "correlation" else (0.0, np.inf)
        step = CORRELATION_STEP if name == "correlation" else width_step
        found = parabola_minimum(along, p[name], step, *limits)
        if found is None:
            if k == 0:
                return None
            continue
        p[name], errors[name] = found
    saved = chi2(float(sigma_x), float(sigma_y), 0.0) - chi2(p["sigma_x"], p["sigma_y"],
                                                              p["correlation"])
    return {**p, **{f"{n}_err": errors.get(n, float("nan")) for n in p}, "chi2_saved": saved}


def pool_widths(widths: np.ndarray, covariances: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Information-weighted mean of per-sequence width estimates.

    Parameters
    ----------
    widths : ndarray, shape (K, 2)
        (sigma_x, sigma_y) of each fit, pixels.
    covariances : ndarray, shape (K, 2, 2)
        Their covariances, pixels^2.

    Returns
    -------
    mean : ndarray, shape (2,)
    covariance : ndarray, shape (2, 2)
        (sum_k C_k^-1)^-1, the covariance of the mean.
    """
    info = np.linalg.inv(covariances)
    total = info.sum(axis=0)
    cov = np.linalg.inv(total)
    return cov @ np.einsum("kij,kj->i", info, widths), cov


def circular_width(mean: np.ndarray, covariance: np.ndarray) -> tuple[float, float, float]:
    """The one width of a circular PSF from pooled (sigma_x, sigma_y), and the test of it.

    The generalised least-squares mean s = (1^T C^-1 m) / (1^T C^-1 1), with its standard
    error (1^T C^-1 1)^-1/2: the maximum likelihood of the pooled fits with the widths equal.

    Parameters
    ----------
    mean : ndarray, shape (2,)
        Pooled (sigma_x, sigma_y), pixels (:func:`pool_widths`).
    covariance : ndarray, shape (2, 2)
        Their covariance, pixels^2.

    Returns
    -------
    sigma, error : float
        The circular width and its standard error, pixels.
    z2 : float
        (sigma_x - sigma_y)^2 over its variance: chi-square with one degree of freedom if the
        PSF is circular.
    """
    info = np.linalg.inv(covariance)
    weight = float(info.sum())
    sigma = float(info.sum(axis=0) @ mean) / weight
    diff = float(mean[0] - mean[1])
    var_diff = float(covariance[0, 0] + covariance[1, 1] - 2.0 * covariance[0, 1])
    return sigma, float(np.sqrt(1.0 / weight)), diff * diff / var_diff


class StarSample:
    """A uniform random sample of at most ``size`` items from a stream of unknown length
    (reservoir sampling, Vitter's algorithm R, seeded by :data:`SAMPLE_SEED`); an item is
    made (``offer(make)``) only when it is kept, the last kept replacing a random one."""

    def __init__(self, size: int) -> None:
        self.size, self.items, self.seen = size, [], 0
        self._rng = np.random.default_rng(SAMPLE_SEED)

    def offer(self, make: Any) -> None:
        self.seen += 1
        if len(self.items) < self.size:
            self.items.append(make())
            return
        j = int(self._rng.integers(self.seen))
        if j < self.size:
            self.items[j] = make()
