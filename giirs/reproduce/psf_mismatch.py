"""``giirs reproduce psf-mismatch``: centroid errors when the PSF is not the fit's 0.3 px
Gaussian (issue 11, item 6), beside the bound of the true PSF, known and of unknown width.

Cases: single stars of the paper's subset geometry (:func:`giirs.simulate.simulate_single_star`)
rendered with each true PSF of :data:`TRUE_PSFS` (Gaussians of sigma 0.20 .. 0.45 px, a rotated
ellipse, a Moffat core + halo and an obstructed Airy pattern, :mod:`giirs.simulate.psf_families`),
at magnitudes M = 4, 5.5, 7 and sigma_n = 0, 2, 6, 10, with random initial y phases. Every
sequence is run through each method of :data:`METHODS`:

* ``fixed``: the trajectory PSF fit with the width held at 0.3 px (the pipeline before issue 11);
* ``estimate``: the fit with the width estimated per sequence;
* ``calibrated``: the fit with a PSF calibration built, without truth, from other simulated
  sequences of the same true PSF (:data:`CALIBRATION_MAGNITUDES`, other seeds);
* ``paper``: the paper's COM + LSF (``PipelineConfig.paper()``, Eq. 12-14).

``estimate`` and ``calibrated`` need the PSF-estimation branch (``PsfFitConfig.psf_mode``,
``giirs.psf_calibration``); where it is absent their columns stay empty and the notes say so.
eps_o is DESIGN.md section 4's mean Euclidean error over the frames a method reports; the bounds
are E|e| of an efficient unbiased estimator (:mod:`giirs.reproduce.psf_bound`) with the true PSF
known (``CRLB``) or its scale a nuisance parameter (``CRLB PSF free``). The table, the goals
and the figure are made in :mod:`giirs.reproduce.psf_mismatch_table`.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.util
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from giirs import instrument
from giirs.evaluate import nearest_star
from giirs.fit import PsfFitConfig
from giirs.parallel import parallel_map
from giirs.pipeline import PipelineConfig, process
from giirs.reproduce import Reproduction, cache
from giirs.reproduce.common import cache_dir_for
from giirs.reproduce.psf_bound import position_bounds, unit_information
from giirs.simulate.psf_families import (
    AiryPsf,
    EllipticalPsf,
    GaussianPsf,
    MoffatPsf,
    PsfFamily,
    parse_psf_spec,
)
from giirs.simulate.subsets import SingleStarCase, simulate_single_star, single_star_x0

__all__ = ["TRUE_PSFS", "CIRCULAR", "METHODS", "MismatchCase", "MismatchRecord", "cases",
           "available_methods", "method_config", "evaluate_case", "run_cases", "run"]

#: The true PSFs of the table (issue 11, item 6). The non-Gaussian ones have about the core
#: width of the 0.3 px Gaussian: Moffat FWHM 0.70 px, Airy 0.69 px (R0 = 0.87 px, a 35 %
#: central obstruction), the ellipse 0.35 x 0.25 px at 30 degrees.
TRUE_PSFS: tuple[PsfFamily, ...] = (
    GaussianPsf(0.20), GaussianPsf(0.25), GaussianPsf(0.30), GaussianPsf(0.35), GaussianPsf(0.45),
    EllipticalPsf(0.35, 0.25, 30.0), MoffatPsf(0.69, 3.0), AiryPsf(0.87, 0.35),
)
#: The circularly symmetric ones (the per-sequence estimate's goal).
CIRCULAR: tuple[str, ...] = tuple(p.spec for p in TRUE_PSFS if not isinstance(p, EllipticalPsf))
#: Methods, in table order.
METHODS: tuple[str, ...] = ("fixed", "estimate", "calibrated", "paper")
#: Grid of the full run and of the default sample.
FULL_MAGNITUDES: tuple[float, ...] = (4.0, 5.5, 7.0)
FULL_SIGMAS: tuple[float, ...] = (0.0, 2.0, 6.0, 10.0)
FULL_PHASES = 12
SMALL_MAGNITUDES: tuple[float, ...] = (4.0, 5.5)
SMALL_SIGMAS: tuple[float, ...] = (0.0, 2.0, 6.0)
SMALL_PHASES = 1
#: The exact 0.3 px Gaussian gets this many y phases with --full, the others' among them: its
#: goal (<= 1.1x the bound) has a 10 % margin, less than the sampling error of a cell of 12
#: sequences (~20 %), and 60 a cell bring that of the mean over its 9 cells to ~3 %.
EXACT_PHASES_FULL = 60
#: The exact PSF (the fit's default model), whose cells get the extra phases.
EXACT_PSF = GaussianPsf(0.30).spec
#: The calibration of a PSF is built from these magnitudes and noise levels, so many y
#: phases per (M, sigma_n) with --full (fewer by default), on seeds of their own.
CALIBRATION_MAGNITUDES: tuple[float, ...] = (4.0, 5.5)
CALIBRATION_SIGMAS: tuple[float, ...] = (2.0,)
CALIBRATION_PHASES_FULL, CALIBRATION_PHASES_SMALL = 12, 6
#: Second seed words: the evaluated cases, their y phases and the calibration sequences draw
#: from streams of their own.
CASE_STREAM, PHASE_STREAM, CALIBRATION_STREAM, EXACT_PHASE_STREAM = 1101, 1102, 1103, 1104
#: Version of :class:`MismatchRecord` data (part of the cache's identity).
RECORD_VERSION = 1


@dataclasses.dataclass(frozen=True)
class MismatchCase:
    """One simulated sequence: true PSF (its spec), magnitude, noise, initial y phase."""

    index: int  # seeds the noise: the same for every PSF (paired comparisons)
    psf: str
    magnitude: float
    sigma_n: float
    y_frac: float
    seed: int = 0

    def single_star(self) -> SingleStarCase:
        """The paper-subset case that renders it (the noise seeded by [seed, stream, index])."""
        return SingleStarCase(self.index, self.magnitude, self.sigma_n, self.y_frac,
                              self.seed * 10_000 + CASE_STREAM)


def cases(full: bool = False, seed: int = 0, *, psfs: Sequence[PsfFamily] = TRUE_PSFS,
          magnitudes: Sequence[float] | None = None, sigmas: Sequence[float] | None = None,
          phases: int | None = None, exact_phases: int | None = None) -> list[MismatchCase]:
    """The grid: every PSF x magnitude x sigma_n with ``phases`` random initial y phases.

    The phases are the same for every PSF and noise level of a magnitude, and the noise of a
    (magnitude, sigma_n, phase) the same for every PSF (its index is a hash of the three), so
    that the PSFs compare on the same draws and a subset of the grid renders the same cases.
    The exact 0.3 px Gaussian (:data:`EXACT_PSF`) has ``exact_phases`` phases (default
    :data:`EXACT_PHASES_FULL` with ``full``, else ``phases``): the shared ones and more,
    drawn from the other values on a stream of their own.
    """
    magnitudes = magnitudes or (FULL_MAGNITUDES if full else SMALL_MAGNITUDES)
    sigmas = sigmas or (FULL_SIGMAS if full else SMALL_SIGMAS)
    phases = phases or (FULL_PHASES if full else SMALL_PHASES)
    exact_phases = max(exact_phases or (EXACT_PHASES_FULL if full else phases), phases)
    if exact_phases > 100:
        raise ValueError(f"at most 100 y phases (steps of 0.01 px), got {exact_phases}")
    rng = np.random.default_rng([seed, PHASE_STREAM])
    shared = {m: np.sort(rng.choice(100, phases, replace=False)) for m in magnitudes}
    extra_rng = np.random.default_rng([seed, EXACT_PHASE_STREAM])
    exact = {m: np.sort(np.r_[shared[m], extra_rng.choice(np.setdiff1d(np.arange(100), shared[m]),
                                                          exact_phases - phases, replace=False)])
             for m in magnitudes}
    out = []
    for p in psfs:
        for m in magnitudes:
            for y in np.round((exact if p.spec == EXACT_PSF else shared)[m] / 100.0, 2):
                for s in sigmas:
                    index = zlib.crc32(f"{m:g}/{s:g}/{y:.2f}".encode()) % 1_000_000_007
                    out.append(MismatchCase(index, p.spec, float(m), float(s), float(y), seed))
    return out


def available_methods() -> tuple[str, ...]:
    """The methods this installation can run (``estimate`` and ``calibrated`` need the fit's
    PSF estimation and ``giirs.psf_calibration``)."""
    fields = {f.name for f in dataclasses.fields(PsfFitConfig)}
    out = ["fixed"]
    if "psf_mode" in fields:
        out.append("estimate")
        if importlib.util.find_spec("giirs.psf_calibration") is not None:
            out.append("calibrated")
    return (*out, "paper")


def method_config(method: str, calibration: Any = None) -> PipelineConfig:
    """The pipeline configuration of a method (``calibration``: a ``PsfCalibration``)."""
    has_mode = "psf_mode" in {f.name for f in dataclasses.fields(PsfFitConfig)}
    if method == "paper":
        return PipelineConfig.paper()
    if method == "fixed":
        return PipelineConfig(psf=dataclasses.replace(PsfFitConfig(), psf_mode="fixed")) \
            if has_mode else PipelineConfig()
    if method == "estimate":
        return PipelineConfig(psf=dataclasses.replace(PsfFitConfig(), psf_mode="estimate"))
    if method == "calibrated":
        if calibration is None:
            raise ValueError("the calibrated method needs a calibration")
        return calibration.apply(PipelineConfig())
    raise ValueError(f"unknown method {method!r}; choose from {METHODS}")


def calibration_sequences(psf: PsfFamily, *, full: bool, seed: int) -> list:
    """Simulated sequences of one true PSF for its calibration (no truth is used)."""
    n = CALIBRATION_PHASES_FULL if full else CALIBRATION_PHASES_SMALL
    rng = np.random.default_rng([seed, CALIBRATION_STREAM])
    out = []
    for m in CALIBRATION_MAGNITUDES:
        for s in CALIBRATION_SIGMAS:
            for y in rng.choice(100, n, replace=False) / 100.0:
                case = SingleStarCase(len(out), m, s, float(y),
                                      seed * 10_000 + CALIBRATION_STREAM)
                out.append(simulate_single_star(case, psf=psf)[0])
    return out


def build_calibrations(specs: Sequence[str], *, full: bool, seed: int) -> dict[str, Any]:
    """One calibration per true PSF, from :func:`calibration_sequences`."""
    from giirs.psf_calibration import build_calibration

    return {spec: build_calibration(calibration_sequences(parse_psf_spec(spec), full=full,
                                                          seed=seed))
            for spec in specs}


@dataclasses.dataclass
class MismatchRecord:
    """What the table needs from one case: per method the (C, 2) estimates of the target (NaN
    where not reported), its misfit flag (1, 0, NaN when the record has none), status and
    estimated PSF width; the true track; the (C, 2) bounds with the PSF known and free."""

    key: dict
    true_xy: np.ndarray
    estimates: dict[str, np.ndarray]
    flagged: dict[str, float]
    status: dict[str, str]
    width: dict[str, float]
    crlb: np.ndarray
    crlb_free: np.ndarray

    def to_json(self) -> dict[str, Any]:
        enc = cache.encode_array
        return {"key": self.key, "true_xy": enc(self.true_xy),
                "estimates": {m: enc(a) for m, a in self.estimates.items()},
                "flagged": {m: _nan_to_none(v) for m, v in self.flagged.items()},
                "status": self.status,
                "width": {m: _nan_to_none(v) for m, v in self.width.items()},
                "crlb": enc(self.crlb), "crlb_free": enc(self.crlb_free)}

    @classmethod
    def from_json(cls, doc: Any) -> MismatchRecord:
        dec = cache.decode_array
        num = lambda v: float("nan") if v is None else float(v)  # noqa: E731
        return cls(key=dict(doc["key"]), true_xy=dec(doc["true_xy"]),
                   estimates={str(m): dec(a) for m, a in doc["estimates"].items()},
                   flagged={str(m): num(v) for m, v in doc["flagged"].items()},
                   status={str(m): str(v) for m, v in doc["status"].items()},
                   width={str(m): num(v) for m, v in doc["width"].items()},
                   crlb=dec(doc["crlb"]), crlb_free=dec(doc["crlb_free"]))


def _nan_to_none(v: float) -> float | None:
    return None if v != v else float(v)


@functools.lru_cache(maxsize=64)
def _information(spec: str, y0: float, energy: float, exposure: float) -> np.ndarray:
    """Unit-variance Fisher information of the subset's true track (shared by every sigma_n)."""
    times = np.arange(instrument.N_FRAMES) / instrument.FRAME_RATE_HZ
    vx = float(instrument.drift_velocity(0.0))
    x_mid = single_star_x0() + vx * float(times.mean())
    return unit_information(parse_psf_spec(spec), x_mid, y0, times, energy, vx=vx,
                            exposure=exposure)


def _star_fields(star: Any, n_frames: int) -> tuple[np.ndarray, float, float]:
    """(C, 2) per-frame positions, misfit flag and estimated width of a reported star."""
    xy = np.full((n_frames, 2), np.nan)
    for f in star.frames:
        xy[f.i] = (f.x, f.y)
    misfit = star.extra.get("misfit") or {}
    flag = misfit.get("flagged")
    width = (star.extra.get("psf") or {}).get("sigma")
    return xy, float("nan") if flag is None else float(bool(flag)), \
        float("nan") if width is None else float(width)


def evaluate_case(case: MismatchCase, methods: Sequence[str],
                  calibrations: dict[str, Any] | None = None) -> MismatchRecord:
    """Simulate one case and run every method on it."""
    sequence, truth = simulate_single_star(case.single_star(), psf=parse_psf_spec(case.psf))
    star = truth.stars[0]
    true_xy = np.stack([star.x, star.y], axis=1)
    n = sequence.n_frames
    estimates, flagged, status, width = {}, {}, {}, {}
    for method in methods:
        cal = (calibrations or {}).get(case.psf) if method == "calibrated" else None
        result = process(sequence, method_config(method, cal))
        status[method] = result.status
        found = nearest_star(result.stars, true_xy)
        if found is None:
            estimates[method] = np.full((n, 2), np.nan)
            flagged[method] = width[method] = float("nan")
            continue
        estimates[method], flagged[method], width[method] = _star_fields(found, n)
    # The subset's track runs through the unshaded middle: the energy is beta of Eq. 19.
    info = _information(case.psf, float(star.y[0]), float(star.energy),
                        float(truth.params["exposure_s"]))
    times = np.asarray(truth.times)
    crlb = np.stack(position_bounds(info, times, case.sigma_n), axis=1)
    crlb_free = np.stack(position_bounds(info, times, case.sigma_n, width="free"), axis=1)
    return MismatchRecord(dataclasses.asdict(case), true_xy, estimates, flagged, status, width,
                          crlb, crlb_free)


@dataclasses.dataclass(frozen=True)
class _Job:
    methods: tuple[str, ...]
    calibrations: dict[str, Any] | None

    def __call__(self, case: MismatchCase) -> MismatchRecord:
        return evaluate_case(case, self.methods, self.calibrations)


def _case_key(key: dict[str, Any]) -> tuple:
    return tuple(key[f.name] for f in dataclasses.fields(MismatchCase))


def run_cases(all_cases: Sequence[MismatchCase], methods: Sequence[str], *, full: bool,
              seed: int, cache_dir: Path | None = None, progress: bool = False,
              workers: int | None = None) -> list[MismatchRecord]:
    """Evaluate the cases (reusing the records kept in ``cache_dir``), in case order."""
    methods = tuple(methods)
    known: dict[tuple, MismatchRecord] = {}
    path = key = None
    if cache_dir is not None:
        key = f"{cache.cache_key(RECORD_VERSION)}_{'full' if full else 'small'}{seed}"
        path = Path(cache_dir) / f"psf_mismatch_{key}.json"
        known = {_case_key(r.key): r for r in cache.read_cache(path, RECORD_VERSION, key,
                                                               MismatchRecord.from_json)}
    keys = [_case_key(dataclasses.asdict(c)) for c in all_cases]
    todo = [c for c, k in zip(all_cases, keys, strict=True)
            if k not in known or not set(methods) <= set(known[k].estimates)]
    calibrations = None
    if "calibrated" in methods and todo:
        calibrations = build_calibrations(sorted({c.psf for c in todo}), full=full, seed=seed)
    new = parallel_map(_Job(methods, calibrations), todo, progress=progress, workers=workers,
                       desc="psf-mismatch")
    for rec in new:
        known[_case_key(rec.key)] = rec
    if path is not None and new:
        cache.write_cache(path, RECORD_VERSION, key, (r.to_json() for r in known.values()))
    return [known[k] for k in keys]


def run(*, full: bool = False, seed: int = 0, out_dir: Path | None = None,
        progress: bool = True, workers: int | None = None, **grid: Any) -> Reproduction:
    """Reproduce the PSF-mismatch table (see the module docstring).

    Parameters
    ----------
    full : bool
        The whole grid (8 PSFs x 3 magnitudes x 4 noise levels x 12 y phases, 60 for the
        exact 0.3 px Gaussian); by default 1 phase at M = 4, 5.5 and sigma_n = 0, 2, 6.
    seed : int
        Base seed of the cases, phases and calibration sequences.
    out_dir : Path, optional
        Output folder: the records are kept in its ``.cache`` and the figure written there.
    progress : bool
        Progress bar.
    workers : int, optional
        Processes (default: 2 for >= 200 cases).
    **grid
        Options of :func:`cases` (``psfs``, ``magnitudes``, ``sigmas``, ``phases``,
        ``exact_phases``) and
        ``methods`` (default: :func:`available_methods`).
    """
    from giirs.reproduce import psf_mismatch_table as tables

    methods = tuple(grid.pop("methods", None) or available_methods())
    sample = cases(full, seed, **grid)
    records = run_cases(sample, methods, full=full, seed=seed, cache_dir=cache_dir_for(out_dir),
                        progress=progress, workers=workers)
    return tables.reproduction(records, methods, full=full, seed=seed, n_cases=len(sample),
                               out_dir=out_dir)
