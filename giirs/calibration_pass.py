"""The PSF calibration's first pass: every sequence's stars fitted with free PSF shapes.

Each sequence is run through the pipeline twice, with both Gaussian widths free
(``psf_mode="estimate_xy"``) and as a circular core + halo (``"core_halo"``), and what the
pooling of :mod:`giirs.psf_calibration` needs is kept: each usable star's widths and their
covariance, its trajectory (to cut its region again for the profiles), the core + halo's
shape and the chi-square it saved, and the cube's noise. This is most of a calibration's time
(two pipeline fits a sequence) and independent from sequence to sequence, so
:func:`fit_files` runs it over files in worker processes; the results come back in file
order, so a calibration does not depend on the number of workers. Nothing large crosses
between processes: a worker reads its own file, and a star's region (for the profiles, at
most ``MAX_PROFILE_STARS`` of them) is cut again from the file when the sample keeps it.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

from giirs.noise_stats import temporal_noise_sigma
from giirs.parallel import parallel_imap
from giirs.width_profile import StarRegion, star_region

__all__ = ["SequenceFits", "calibration_configs", "fit_files", "fit_sequence", "release_files"]


def calibration_configs(config: Any) -> tuple[Any, Any]:
    """The pipeline configurations of the two fits: (x and y widths free, core + halo).

    Neither lets the model choice hold a width or refit a halo, and neither holds a
    calibration already applied to ``config``.
    """
    def variant(mode: str) -> Any:
        return dataclasses.replace(config, psf=dataclasses.replace(
            config.psf, psf_mode=mode, width_test_chi2=None, halo_test_chi2=None,
            sigma_y_psf=None, halo_sigma_px=None, halo_weight=0.0))

    return variant("estimate_xy"), variant("core_halo")


@dataclasses.dataclass(frozen=True)
class SequenceFits:
    """What the calibration keeps of one sequence.

    Attributes
    ----------
    name : str
        The sequence's SEQID (or its file name, for the file's calibration).
    widths : tuple of (ndarray (2,), ndarray (2, 2))
        Each usable star's fitted (sigma_x, sigma_y), pixels, and their covariance.
    fits : tuple of giirs.result.TrajectoryFit
        The same stars' trajectories (their regions are cut again from ``source``).
    shapes : tuple of (ndarray (3,), ndarray (3, 3), float)
        Each usable core + halo fit's (log core, log halo, logit fraction), their covariance,
        and the chi-square it saved against the Gaussian fit of the same star.
    noise : float
        The cube's temporal pixel noise, counts (NaN when no star was usable).
    source : giirs.sequence.Sequence or str
        The sequence itself, or the path it is read from again.
    skipped : str
        Why the file gave nothing ("" when it was read).
    """

    name: str
    widths: tuple[tuple[np.ndarray, np.ndarray], ...] = ()
    fits: tuple[Any, ...] = ()
    shapes: tuple[tuple[np.ndarray, np.ndarray, float], ...] = ()
    noise: float = float("nan")
    source: Any = None
    skipped: str = ""

    def region(self, k: int) -> StarRegion:
        """The region of usable star ``k``, as the pipeline cut it for its PSF fit."""
        sequence = self.source
        if isinstance(sequence, (str, os.PathLike)):
            sequence = _read_again(os.fspath(sequence))
        return star_region(sequence, self.fits[k], self.noise)


@functools.lru_cache(maxsize=1)
def _read_again(path: str) -> Any:
    """A file read again for its stars' regions (one file at a time: a sequence's stars
    follow one another)."""
    from giirs.sequence import read_sequence

    return read_sequence(path)


def release_files() -> None:
    """Forget the file last read again for its regions (its cube)."""
    _read_again.cache_clear()


def fit_sequence(sequence: Any, config: Any = None, source: Any = None) -> SequenceFits:
    """Both fits of one sequence's stars (module docstring).

    Parameters
    ----------
    sequence : giirs.sequence.Sequence
    config : PipelineConfig, optional
        The pipeline (default ``PipelineConfig()``), before :func:`calibration_configs`.
    source : Sequence or str, optional
        Where the regions are cut again from (default ``sequence`` itself).

    Returns
    -------
    SequenceFits
    """
    from giirs.pipeline import PipelineConfig, process

    gauss_config, halo_config = calibration_configs(
        PipelineConfig() if config is None else config)
    gauss = process(sequence, gauss_config).stars
    halo = process(sequence, halo_config).stars
    widths, fits, shapes = [], [], []
    for star in gauss:
        got = _usable(star)
        if got is not None:
            widths.append(got)
            fits.append(star.fit)
    for g, h in zip(gauss, halo, strict=False):
        got = _usable_halo(h)
        if got is not None and g.extra.get("misfit") and h.extra.get("misfit"):
            shapes.append((*got, g.extra["misfit"]["chi2"] - h.extra["misfit"]["chi2"]))
    noise = temporal_noise_sigma(sequence.frames) if widths else float("nan")
    return SequenceFits(str(sequence.seq_id), tuple(widths), tuple(fits), tuple(shapes),
                        float(noise), sequence if source is None else source)


@dataclasses.dataclass(frozen=True)
class _FitFile:
    """:func:`fit_sequence` of a file, for a worker process (picklable)."""

    config: Any

    def __call__(self, path: str) -> SequenceFits:
        from giirs.sequence import SequenceError, read_sequence

        name = os.path.basename(path)
        try:
            sequence = read_sequence(path)
        except SequenceError as exc:
            return SequenceFits(name, skipped=str(exc))
        return dataclasses.replace(fit_sequence(sequence, self.config, source=path), name=name)


def fit_files(paths: Iterable[str | os.PathLike[str]], config: Any = None, *,
              workers: int | None = None, progress: bool = False) -> Iterator[SequenceFits]:
    """:func:`fit_sequence` of every file, in file order, over ``workers`` processes.

    Parameters
    ----------
    paths : iterable of path-like
        Sequence files (every worker must see them).
    config : PipelineConfig, optional
    workers : int, optional
        Processes (``giirs.parallel.parallel_imap``'s default when None).
    progress : bool
        A progress bar on standard error.

    Yields
    ------
    SequenceFits
        One per file; an unreadable file's has ``skipped`` set and nothing else.
    """
    yield from parallel_imap(_FitFile(config), [os.fspath(p) for p in paths], workers=workers,
                             progress=progress, desc="calibrate")


def _usable(star: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """A star's fitted x and y widths and their covariance, or None if the fit did not
    stand (no free-width fit, non-finite values, a covariance that is not positive)."""
    psf = star.extra.get("psf")
    if not psf or psf.get("mode") != "estimate_xy":
        return None
    try:
        w = np.array([psf["sigma"], psf["sigma_y"]], float)
        c = np.array(psf["covariance"], float)
    except (KeyError, TypeError, ValueError):
        return None
    if not (np.all(np.isfinite(w)) and c.shape == (2, 2) and np.all(np.isfinite(c))
            and np.linalg.det(c) > 0 and c[0, 0] > 0):
        return None
    return w, c


def _usable_halo(star: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """A core + halo fit's shape parameters and their covariance, or None (as :func:`_usable`)."""
    shape = (star.extra.get("psf") or {}).get("shape")
    if not shape:
        return None
    try:
        t = np.array(shape["params"], float)
        c = np.array(shape["covariance"], float)
    except (KeyError, TypeError, ValueError):
        return None
    if not (t.shape == (3,) and c.shape == (3, 3) and np.all(np.isfinite(t))
            and np.all(np.isfinite(c)) and np.all(np.linalg.eigvalsh(c) > 0)):
        return None
    return t, c
