"""PSF calibration from many sequences, without ground truth.

One sequence cannot tell the PSF's y width from its y position well: the track keeps one
sub-pixel y phase, and at most phases a wider PSF and a shifted centre change the pixels alike
(docs/psf.md). Over a day or a month of sequences the stars fall at every y phase, and at
phases near a pixel's centre or edge the y width is orthogonal to the position. So each
sequence's fit with both widths free (``PsfFitConfig(psf_mode="estimate_xy")``) gives the widths
with their covariance, and the information-weighted mean over all of them,

    sigma = (sum_k C_k^-1)^-1 sum_k C_k^-1 sigma_k,

is the pooled estimate (one Gauss-Newton step of the joint maximum likelihood in which the
widths are common and every trajectory its own): the effective PSF of the instrument, in the
sense of Anderson & King (PASP 112, 2000) restricted to a parametric family. Two families are
fitted to every sequence, the Gaussian with x and y widths and the circular core + halo
(``psf_mode="core_halo"``: core width, halo width, halo fraction, pooled in log / logit); the
core + halo is taken when its fits save more than ``HALO_CHI2_PER_SEQUENCE`` of chi-square in
the median sequence. The Gaussian's pooled y width, one step towards the joint likelihood's
maximum from estimates that are far from Gaussian (one y phase each), is then taken to that
maximum by refitting every star with the widths held (:mod:`giirs.width_profile`), and the
Gaussian is circular (:func:`circular_width`) unless its two widths differ by more than
``CIRCULAR_TEST_CHI2``. An ellipse's tilt (the x-y correlation) and then both widths are
taken to the held fits' summed chi-square minimum (:func:`giirs.width_profile.profile_tilted`),
the tilt kept beyond two standard errors; a circular radial profile of any shape
(:mod:`giirs.radial_profile`) replaces an untilted model when the Bayesian criterion prefers
it. Fits that did not stand (no PSF fit, non-finite widths, a singular covariance) are left
out. The PSF fit of ``giirs process --psf FILE`` then holds the result: a tilted Gaussian or
a radial profile as its effective PSF (:class:`giirs.epsf.HeldPsf`).

The file is JSON with ``format_version``, the model and its parameters, and what it was built
from (inputs, their count, the date, the giirs version, the pipeline configuration);
:meth:`PsfCalibration.load` checks every value, since the file comes from outside.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from scipy.special import expit  # the logistic function, without exp overflow warnings

from giirs.calibration_pass import (
    SequenceFits,
    calibration_configs,
    fit_files,
    fit_sequence,
    release_files,
)
from giirs.epsf import MAX_RADIAL_WEIGHT, HeldPsf
from giirs.radial_profile import RADIAL_WIDTHS_PX, fit_radial_profile, start_weights
from giirs.width_profile import (
    MAX_CORRELATION,
    StarSample,
    circular_width,
    pool_widths,
    profile_tilted,
    profile_y_width,
    summed_chi2,
)

# pool_widths, circular_width and StarSample live in giirs.width_profile (re-exported here)
__all__ = ["FORMAT_VERSION", "PsfCalibration", "PsfCalibrationError", "build_calibration",
           "calibrate_files", "pool_calibration",
           "pool_widths", "circular_width", "StarSample", "CIRCULAR_TEST_CHI2",
           "MIN_SEQUENCES"]

#: Version of the calibration file format; :meth:`PsfCalibration.load` refuses others.
FORMAT_VERSION = 1
#: Models a calibration file may name: x and y Gaussian widths (and their correlation); a
#: circular core + halo; a circular radial profile (a sum of Gaussians, giirs.radial_profile).
MODELS = ("gaussian", "core_halo", "radial")
#: The core + halo is the calibrated model when its fits lower the chi-square below the
#: Gaussian fits' by more than this in the median sequence: the Bayesian criterion, ln(2000),
#: of its one more parameter in each sequence's ~2000 pixel values (the median, not the mean:
#: one Gaussian fit gone astray saved 6500 against a median of 0.2 for a 0.25 px Gaussian).
HALO_CHI2_PER_SEQUENCE = 7.6
#: The calibrated Gaussian is circular, one width from both axes' information, unless its x
#: and y widths differ by more than this chi-square (two standard errors, the model choice of
#: a sequence's width, ``giirs.fit.WIDTH_TEST_CHI2``): the y width alone is known several
#: times worse than the x width (one y phase a sequence), and a y width off by its error
#: biases the y position of every bright star.
CIRCULAR_TEST_CHI2 = 4.0
#: The calibrated Gaussian is tilted (correlated x and y, held as its effective PSF) when the
#: correlation is more than two standard errors from 0 (its Wald statistic above this), as
#: for the circular test.
CORRELATION_TEST_CHI2 = 4.0
#: Fewest stars a radial profile is fitted to: its 11 free weights need many y phases.
MIN_RADIAL_STARS = 10
#: The profiles (y width, tilt, radial profile) refit at most this many stars, a uniform
#: sample of all (the pooled widths use every star): each profile refits its stars 5-30 times,
#: and a month of stars would take hours and hold gigabytes of regions; 600 stars pin the
#: profiles ~5x better than the 24 on which docs/psf_mismatch.md meets its sigma_n = 0 goal.
MAX_PROFILE_STARS = 600
#: Fewest usable fits a calibration is built from: fewer cannot cover the y phases.
MIN_SEQUENCES = 3
#: Plausible PSF widths, pixels: beyond them the file is taken as corrupt, not as a PSF.
SIGMA_RANGE_PX = (0.02, 5.0)


class PsfCalibrationError(ValueError):
    """A calibration file or its contents are not usable (names the file and the problem)."""


@dataclasses.dataclass(frozen=True)
class PsfCalibration:
    """The calibrated PSF and what it was built from.

    Attributes
    ----------
    sigma_x, sigma_y : float
        Gaussian widths along x (drift) and y, pixels.
    sigma_x_err, sigma_y_err : float
        Their standard errors from the pooled information, pixels.
    n_sequences : int
        Fits pooled.
    inputs : tuple of str
        Names of the sequences (file names or SEQIDs).
    created : str
        ISO 8601 UTC time the calibration was built.
    giirs_version : str
    config : dict
        The pipeline configuration of the per-sequence fits (``PipelineConfig.to_dict()``).
    model : str
        ``"gaussian"``: a pixel-integrated Gaussian, smeared along x by the drift;
        ``"core_halo"``: (1 - w) G(sigma_x) + w G(halo_sigma), circular (sigma_y = sigma_x);
        ``"radial"``: sum_j w_j G(s_j), circular (the Gaussian widths then only correct the
        fit's seed).
    halo_sigma, halo_weight : float
        The core + halo's halo width (px) and energy fraction (NaN, 0 for a Gaussian).
    correlation, correlation_err : float
        A Gaussian's x-y correlation coefficient (an ellipse at an angle: 0 when the axes
        are x and y) and its standard error (NaN when not measured).
    smear_px : float
        The drift along x during an exposure of the stars it was built from, pixels: a
        correlated Gaussian is held as its effective PSF (:class:`giirs.epsf.HeldPsf`),
        into which this smear is integrated (NaN when not measured).
    radial_widths, radial_weights : tuple of float
        A radial profile's Gaussians s_j (px) and weights w_j (summing to 1).
    """

    sigma_x: float
    sigma_y: float
    sigma_x_err: float
    sigma_y_err: float
    n_sequences: int
    inputs: tuple[str, ...] = ()
    created: str = ""
    giirs_version: str = ""
    config: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    model: str = "gaussian"
    halo_sigma: float = float("nan")
    halo_weight: float = 0.0
    correlation: float = 0.0
    correlation_err: float = float("nan")
    smear_px: float = float("nan")
    radial_widths: tuple[float, ...] = ()
    radial_weights: tuple[float, ...] = ()

    @property
    def n_parameters(self) -> int:
        """Shape parameters of the model (the Bayesian criterion's count)."""
        if self.model == "radial":
            return len(self.radial_weights) - 1
        if self.model == "core_halo":
            return 3
        return (1 if self.sigma_x == self.sigma_y else 2) + (self.correlation != 0.0)

    def profile(self) -> Any:
        """The circular profile f(r) per px^2 of a Gaussian (its geometric-mean width), a
        core + halo or a radial profile."""
        def gauss(r: np.ndarray, s: float) -> np.ndarray:
            return np.exp(-0.5 * (r / s) ** 2) / (2 * np.pi * s * s)

        if self.model == "radial":
            return lambda r: sum(w * gauss(r, s) for w, s in
                                 zip(self.radial_weights, self.radial_widths, strict=True))
        if self.model == "core_halo":
            return lambda r: ((1 - self.halo_weight) * gauss(r, self.sigma_x)
                              + self.halo_weight * gauss(r, self.halo_sigma))
        return lambda r: gauss(r, math.sqrt(self.sigma_x * self.sigma_y))

    def describe(self) -> str:
        """One line: the model and its parameters."""
        text = (f"{self.model}, sigma_x = {self.sigma_x:.4f} +- {self.sigma_x_err:.4f} px, "
                f"sigma_y = {self.sigma_y:.4f} +- {self.sigma_y_err:.4f} px")
        if self.model == "core_halo":
            text += f", halo {self.halo_sigma:.4f} px holding {self.halo_weight:.3f}"
        if self.correlation != 0.0:
            text += f", x-y correlation {self.correlation:.4f} +- {self.correlation_err:.4f}"
        if self.model == "radial":
            text += (f", {len(self.radial_weights)} Gaussians of "
                     f"{self.radial_widths[0]:g}-{self.radial_widths[-1]:g} px")
        return text

    def apply(self, config: Any = None) -> Any:
        """The pipeline configuration (default ``PipelineConfig()``) with this PSF in the
        trajectory fit.

        A core + halo is held (``psf_mode="fixed"``), and so are a tilted Gaussian and a
        radial profile, as their effective PSFs (``PsfFitConfig.epsf``). An untilted Gaussian's
        widths (``sigma_psf`` =
        sigma_x, ``sigma_y_psf`` = sigma_y) are the centre of a prior as wide as their standard
        error (``psf_mode="estimate"``, ``sigma_prior_px``): one scale of the calibrated
        shape is fitted with the trajectory (its prior the larger relative error of the two
        widths) and kept only when the data ask for it (the Wald test,
        ``PsfFitConfig.width_test_chi2``), so that a star whose own data pin its width
        far tighter than the calibration did (a bright star with little noise) is not
        flagged as a misfit for the calibration's own error; every other star holds the
        calibrated widths as before.
        """
        from giirs.pipeline import PipelineConfig

        config = PipelineConfig() if config is None else config
        if self.model == "radial":
            epsf = HeldPsf("radial", self.smear_px, widths=self.radial_widths,
                           weights=self.radial_weights)
            psf = dataclasses.replace(config.psf, psf_mode="fixed", sigma_psf=self.sigma_x,
                                      sigma_y_psf=self.sigma_y, sigma_prior_px=None,
                                      halo_test_chi2=None, halo_sigma_px=None, halo_weight=0.0,
                                      epsf=epsf)
        elif self.model == "gaussian" and self.correlation != 0.0:
            # the ellipse's tilt is not in the separable Gaussian: its effective PSF is held
            epsf = HeldPsf("gaussian", self.smear_px, self.sigma_x, self.sigma_y,
                           self.correlation)
            psf = dataclasses.replace(config.psf, psf_mode="fixed", sigma_psf=self.sigma_x,
                                      sigma_y_psf=self.sigma_y, sigma_prior_px=None,
                                      halo_test_chi2=None, halo_sigma_px=None, halo_weight=0.0,
                                      epsf=epsf)
        elif self.model == "core_halo":
            psf = dataclasses.replace(config.psf, psf_mode="fixed", sigma_psf=self.sigma_x,
                                      sigma_y_psf=self.sigma_y, halo_sigma_px=self.halo_sigma,
                                      halo_weight=self.halo_weight)
        else:
            # the one fitted scale's error: the larger relative error of the two widths
            relative = max(self.sigma_x_err / self.sigma_x, self.sigma_y_err / self.sigma_y)
            prior = self.sigma_x * relative if math.isfinite(relative) and relative > 0 else None
            psf = dataclasses.replace(config.psf, psf_mode="estimate" if prior else "fixed",
                                      sigma_psf=self.sigma_x, sigma_y_psf=self.sigma_y,
                                      sigma_prior_px=prior, halo_test_chi2=None,
                                      halo_sigma_px=None, halo_weight=0.0)
        return dataclasses.replace(config, psf=psf)

    def to_dict(self) -> dict[str, Any]:
        return {
            "format_version": FORMAT_VERSION,
            "model": self.model,
            "parameters": {"sigma_x": self.sigma_x, "sigma_y": self.sigma_y,
                           "sigma_x_err": self.sigma_x_err, "sigma_y_err": self.sigma_y_err,
                           **({"halo_sigma": self.halo_sigma, "halo_weight": self.halo_weight}
                              if self.model == "core_halo" else {}),
                           **({"radial_widths": list(self.radial_widths),
                               "radial_weights": list(self.radial_weights),
                               "smear_px": self.smear_px} if self.model == "radial" else {}),
                           **({"correlation": self.correlation,
                               "correlation_err": _finite_or_none(self.correlation_err),
                               "smear_px": self.smear_px} if self.correlation != 0.0 else {})},
            "built_from": {"n_sequences": self.n_sequences, "inputs": list(self.inputs),
                           "created": self.created, "giirs_version": self.giirs_version,
                           "config": dict(self.config)},
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the calibration as indented JSON, atomically (giirs.outputs)."""
        from giirs.outputs import write_text

        return write_text(path, json.dumps(self.to_dict(), indent=2, sort_keys=False) + "\n")

    @classmethod
    def from_dict(cls, doc: Any, source: str = "calibration") -> PsfCalibration:
        """The calibration a :meth:`to_dict` document describes, every value checked.

        Raises
        ------
        PsfCalibrationError
            Naming ``source`` and the key that is missing or wrong.
        """
        def fail(what: str) -> PsfCalibrationError:
            return PsfCalibrationError(f"{source}: {what}")

        if not isinstance(doc, Mapping):
            raise fail(f"must be a JSON object, got {type(doc).__name__}")
        version = doc.get("format_version")
        if version != FORMAT_VERSION:
            raise fail(f"format_version must be {FORMAT_VERSION}, got {version!r}")
        if doc.get("model") not in MODELS:
            raise fail(f"model must be one of {MODELS}, got {doc.get('model')!r}")
        params, built = doc.get("parameters"), doc.get("built_from")
        if not isinstance(params, Mapping) or not isinstance(built, Mapping):
            raise fail("needs the objects 'parameters' and 'built_from'")

        def number(key: str, lo: float, hi: float) -> float:
            v = params.get(key)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise fail(f"parameters.{key} must be a finite number, got {v!r}")
            if not lo <= v <= hi:
                raise fail(f"parameters.{key} = {v} is outside {lo}..{hi}")
            return float(v)

        n = built.get("n_sequences")
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise fail(f"built_from.n_sequences must be a positive integer, got {n!r}")
        inputs = built.get("inputs", [])
        if not isinstance(inputs, list) or not all(isinstance(i, str) for i in inputs):
            raise fail("built_from.inputs must be a list of names")
        config = built.get("config", {})
        if not isinstance(config, Mapping):
            raise fail("built_from.config must be an object")
        halo = doc["model"] == "core_halo"
        calibration = cls(
            number("sigma_x", *SIGMA_RANGE_PX), number("sigma_y", *SIGMA_RANGE_PX),
            number("sigma_x_err", 0.0, SIGMA_RANGE_PX[1]),
            number("sigma_y_err", 0.0, SIGMA_RANGE_PX[1]), n, tuple(inputs),
            str(built.get("created", "")), str(built.get("giirs_version", "")), dict(config),
            str(doc["model"]), number("halo_sigma", *SIGMA_RANGE_PX) if halo else float("nan"),
            number("halo_weight", 1e-6, 1.0 - 1e-6) if halo else 0.0,
            *_correlation_from(params, number, fail))
        if doc["model"] == "radial":
            smear, widths, weights = _radial_from(params, number, fail)
            calibration = dataclasses.replace(calibration, smear_px=smear,
                                              radial_widths=widths, radial_weights=weights)
        return calibration

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> PsfCalibration:
        """Read and check a calibration file.

        Raises
        ------
        PsfCalibrationError
            For a file that cannot be read, is not JSON, or has a bad version or value.
        """
        try:
            doc = json.loads(Path(path).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise PsfCalibrationError(f"{path}: cannot read a JSON calibration ({exc})") from None
        return cls.from_dict(doc, str(path))


def _finite_or_none(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _correlation_from(params: Mapping[str, Any], number: Any, fail: Any
                      ) -> tuple[float, float, float]:
    """(correlation, its error, smear) of a calibration file's parameters (0, NaN, NaN when
    it has none)."""
    if "correlation" not in params:
        return 0.0, float("nan"), float("nan")
    rho = number("correlation", -MAX_CORRELATION, MAX_CORRELATION)
    smear = number("smear_px", 0.0, SIGMA_RANGE_PX[1])
    err = params.get("correlation_err")
    err = float("nan") if err is None else number("correlation_err", 0.0, 1.0)
    if rho == 0.0:
        raise fail("parameters.correlation = 0 is the axis-aligned Gaussian: leave it out")
    return rho, err, smear


def _radial_from(params: Mapping[str, Any], number: Any, fail: Any
                 ) -> tuple[float, tuple[float, ...], tuple[float, ...]]:
    """(smear, widths, weights) of a radial profile in a calibration file's parameters."""
    widths, weights = params.get("radial_widths"), params.get("radial_weights")
    for key, values in (("radial_widths", widths), ("radial_weights", weights)):
        if not isinstance(values, list) or not 2 <= len(values) <= 30 or any(
                isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v)
                for v in values):
            raise fail(f"parameters.{key} must be a list of 2-30 finite numbers")
    if len(widths) != len(weights):
        raise fail("parameters.radial_widths and radial_weights must have one entry each")
    if not all(SIGMA_RANGE_PX[0] <= v <= SIGMA_RANGE_PX[1] for v in widths):
        raise fail(f"parameters.radial_widths must be within {SIGMA_RANGE_PX} px")
    if max(abs(v) for v in weights) > MAX_RADIAL_WEIGHT or abs(sum(weights) - 1.0) > 1e-6:
        raise fail(f"parameters.radial_weights must sum to 1, each within "
                   f"+-{MAX_RADIAL_WEIGHT:g}")
    return (number("smear_px", 0.0, SIGMA_RANGE_PX[1]), tuple(float(v) for v in widths),
            tuple(float(v) for v in weights))


def build_calibration(sequences: Iterable[Any], config: Any = None, *,
                      names: Iterable[str] | None = None) -> PsfCalibration:
    """Calibrate the PSF widths from many sequences (no truth needed).

    Parameters
    ----------
    sequences : iterable of giirs.sequence.Sequence
        The sequences of a day or a month (any stars, any y phases).
    config : PipelineConfig, optional
        The pipeline (default ``PipelineConfig()``); its PSF fit is run twice on every
        sequence, with both Gaussian widths free (``psf_mode="estimate_xy"``) and as a core +
        halo (``"core_halo"``), and every star it fitted is pooled; the core + halo is the model
        when it lowers the chi-square by ``HALO_CHI2_PER_SEQUENCE`` in the median sequence.
    names : iterable of str, optional
        What to record as the inputs (default the SEQIDs).

    Returns
    -------
    PsfCalibration

    Raises
    ------
    ValueError
        If fewer than ``MIN_SEQUENCES`` fits could be pooled.
    """
    return pool_calibration((fit_sequence(seq, config) for seq in sequences), config,
                            names=names)


def calibrate_files(paths: Iterable[str | os.PathLike[str]], config: Any = None, *,
                    workers: int | None = None, progress: bool = False,
                    on_skip: Any = None) -> PsfCalibration:
    """:func:`build_calibration` of sequence files, their first pass over worker processes.

    Parameters
    ----------
    paths : iterable of path-like
        Sequence files; the calibration names them as its inputs.
    config : PipelineConfig, optional
    workers : int, optional
        Processes for the first pass (:func:`giirs.calibration_pass.fit_files`); the profiles
        that follow refit at most ``MAX_PROFILE_STARS`` stars in this process. The result
        does not depend on it.
    progress : bool
        A progress bar of the first pass on standard error.
    on_skip : callable, optional
        ``on_skip(message)`` for each unreadable file, which is left out.

    Returns
    -------
    PsfCalibration

    Raises
    ------
    ValueError
        If fewer than ``MIN_SEQUENCES`` fits could be pooled.
    """
    def read() -> Iterable[SequenceFits]:
        for fits in fit_files(paths, config, workers=workers, progress=progress):
            if fits.skipped:
                if on_skip is not None:
                    on_skip(fits.skipped)
                continue
            yield fits

    return pool_calibration(read(), config)


def pool_calibration(passes: Iterable[SequenceFits], config: Any = None, *,
                     names: Iterable[str] | None = None) -> PsfCalibration:
    """The calibration from the first pass of every sequence (:func:`build_calibration`);
    ``names`` are recorded as its inputs (default each pass's name: SEQIDs, or file names)."""
    from giirs import __version__
    from giirs.pipeline import PipelineConfig

    config = PipelineConfig() if config is None else config
    gauss_config, _ = calibration_configs(config)
    widths, covs, seen = [], [], []
    shapes, shape_covs, chi2_saved = [], [], []
    # a uniform sample of the usable stars' regions, for the profiles of the joint likelihood
    regions = StarSample(MAX_PROFILE_STARS)
    for fits in passes:
        seen.append(fits.name)
        for k, (w, c) in enumerate(fits.widths):
            widths.append(w)
            covs.append(c)
            regions.offer(lambda f=fits, k=k: f.region(k))
        for t, c, saved in fits.shapes:
            shapes.append(t)
            shape_covs.append(c)
            chi2_saved.append(saved)
    release_files()
    if len(widths) < MIN_SEQUENCES:
        raise ValueError(f"a PSF calibration needs at least {MIN_SEQUENCES} fitted stars, "
                         f"got {len(widths)} from {len(seen)} sequences")
    mean, cov = pool_widths(np.array(widths), np.array(covs))
    regions = regions.items
    created = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    common = dict(inputs=tuple(names) if names is not None else tuple(seen), created=created,
                  giirs_version=__version__, config=config.to_dict())
    if len(shapes) >= MIN_SEQUENCES and np.median(chi2_saved) > HALO_CHI2_PER_SEQUENCE:
        # pooled in the fit's own parameters (log widths, logit fraction), where each fit's
        # covariance is nearest to Gaussian
        theta, tcov = pool_widths(np.array(shapes), np.array(shape_covs))
        core, halo_s = float(np.exp(theta[0])), float(np.exp(theta[1]))
        w = float(expit(theta[2]))
        core_err = core * float(np.sqrt(tcov[0, 0]))
        parametric = PsfCalibration(core, core, core_err, core_err, len(shapes),
                                    model="core_halo", halo_sigma=halo_s, halo_weight=w,
                                    **common)
        return _radial_choice(parametric, regions, gauss_config.psf, config)
    # the y width where the joint likelihood is greatest (the pooling is one step towards it)
    profile = profile_y_width(regions, dataclasses.replace(gauss_config.psf, sigma_psf=mean[0]),
                              float(mean[1]), float(np.sqrt(cov[1, 1])), config.saturation)
    if profile is not None:
        mean = np.array([mean[0], profile[0]])
        cov = np.array([[cov[0, 0], 0.0], [0.0, profile[1] ** 2]])  # (the x width held)
    sigma, error, z2 = circular_width(mean, cov)
    if z2 < CIRCULAR_TEST_CHI2:
        pooled = (sigma, sigma, error, error)
    else:
        pooled = (float(mean[0]), float(mean[1]), float(np.sqrt(cov[0, 0])),
                  float(np.sqrt(cov[1, 1])))
    keys = ("sigma_x", "sigma_y", "sigma_x_err", "sigma_y_err")
    fields = dict(zip(keys, pooled, strict=True))
    fields.update(_tilt(regions, gauss_config.psf, pooled[0], pooled[1], config.saturation))
    parametric = PsfCalibration(n_sequences=len(widths), **fields, **common)
    if parametric.correlation != 0.0:  # a tilted ellipse: not circular, no radial profile
        return parametric
    return _radial_choice(parametric, regions, gauss_config.psf, config)


def _radial_choice(parametric: PsfCalibration, regions: list, psf: Any, config: Any
                   ) -> PsfCalibration:
    """The radial profile (:mod:`giirs.radial_profile`, started from the parametric
    calibration's profile) instead of the parametric calibration when the Bayesian criterion
    prefers it: the held fits' summed chi-square lower by more than ln(n) for each of its
    extra parameters (n the pixel values)."""
    if len(regions) < MIN_RADIAL_STARS:
        return parametric
    smear = _smear(regions, psf)
    found = fit_radial_profile(regions, psf, start_weights(parametric.profile()), smear,
                               config.saturation)
    if found is None:
        return parametric
    chi2 = summed_chi2(regions, parametric.apply(config).psf, config.saturation)
    extra = len(RADIAL_WIDTHS_PX) - 1 - parametric.n_parameters
    if not chi2 - found.chi2 > extra * math.log(found.n_values):
        return parametric
    return dataclasses.replace(parametric, model="radial", halo_sigma=float("nan"),
                               halo_weight=0.0, radial_widths=RADIAL_WIDTHS_PX,
                               radial_weights=tuple(float(w) for w in found.weights),
                               smear_px=smear)


def _smear(regions: list, psf: Any) -> float:
    """The stars' median drift along x during an exposure, pixels."""
    return float(np.median([abs(r.init.vx) * (psf.exposure or r.exposure) for r in regions]))


def _tilt(regions: list, psf: Any, sigma_x: float, sigma_y: float,
          saturation: float | None) -> dict[str, float]:
    """The tilted Gaussian where the held fits' chi-square is least
    (:func:`giirs.width_profile.profile_tilted`), with the smear its effective PSF holds;
    nothing when the correlation's Wald statistic (rho / its error)^2, the chi-square it saves,
    is below ``CORRELATION_TEST_CHI2`` (the widths' own refinement, which any PSF's axis-aligned
    pooling leaves room for, does not count for the tilt)."""
    smear = _smear(regions, psf)
    found = profile_tilted(regions, psf, sigma_x, sigma_y, smear, saturation)
    if found is None or not (found["correlation"] / found["correlation_err"]) ** 2 \
            > CORRELATION_TEST_CHI2:  # (a NaN error keeps the Gaussian axis-aligned)
        return {}
    out = {"correlation": found["correlation"], "correlation_err": found["correlation_err"],
           "smear_px": smear, "sigma_x": found["sigma_x"], "sigma_y": found["sigma_y"]}
    for axis in ("sigma_x", "sigma_y"):
        if math.isfinite(found[f"{axis}_err"]):
            out[f"{axis}_err"] = found[f"{axis}_err"]
    return out
