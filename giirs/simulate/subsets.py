"""The paper's simulated data sets (Section IV-B): the single-star and constellation subsets.

Single-star subset (IV-B-1): one star per sequence with the initial y from 165.00 to 165.99 in
steps of 0.01 px, sigma_n from 0 to 10 in steps of 2 and magnitude from 3.5 to 7.0 in steps of
0.5: 100 x 6 x 8 = 4800 sequences. :func:`single_star_cases` lists the cases (subsample with
``step`` or ``sample``), :func:`simulate_single_star` renders one.

Initial x: fixed (not drawn) at x0 = 128 - l / 2 with l = V_x C / f of Eq. 9, so the track
is centred on the frame and far from the shaded corners; along x the pixel phase still sweeps
all values, the spot moving 0.434 px per frame.

Each case has its own seed derived from (``seed``, case index) with ``numpy.random.SeedSequence``,
so a case renders identically whether the grid is run whole, subsampled or in parallel.

Constellation subset (IV-B-2): :func:`multi_star_scene` renders any list of stars (sky or
pixel positions) with the same noise model; the catalogue side (which stars) is not here.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from collections.abc import Sequence as SequenceABC
from typing import Any

import numpy as np

from giirs import instrument
from giirs.sequence import Sequence
from giirs.simulate.background import BackgroundConfig
from giirs.simulate.psf_families import PsfFamily
from giirs.simulate.scene import ApparentFn, PixelStar, SceneConfig, Star, simulate_scene
from giirs.simulate.straylight import StrayLightConfig
from giirs.truth import Truth

__all__ = [
    "PAPER_MAGNITUDES",
    "PAPER_SIGMAS",
    "PAPER_Y_FRACS",
    "SUBSET_DATE_OBS",
    "SingleStarCase",
    "single_star_cases",
    "single_star_x0",
    "simulate_single_star",
    "multi_star_scene",
]

#: Magnitudes of the single-star subset, 3.5 ... 7.0 step 0.5.
PAPER_MAGNITUDES: tuple[float, ...] = tuple(3.5 + 0.5 * k for k in range(8))
#: Noise levels sigma_n of the single-star subset, counts, 0 ... 10 step 2.
PAPER_SIGMAS: tuple[float, ...] = tuple(float(s) for s in range(0, 11, 2))
#: Fractional parts of the initial y, 0.00 ... 0.99 step 0.01.
PAPER_Y_FRACS: tuple[float, ...] = tuple(round(0.01 * k, 2) for k in range(100))
#: DATE-OBS of the subset's sequences (the paper's in-orbit test week).
SUBSET_DATE_OBS: str = "2017-04-12T04:00:00.000"


@dataclasses.dataclass(frozen=True)
class SingleStarCase:
    """One case of the single-star subset.

    Attributes
    ----------
    index : int
        Position in the full grid (magnitude-major, then sigma_n, then y fraction).
    magnitude : float
        M (Eq. 19).
    sigma_n : float
        Standard deviation of the white noise, counts.
    y_frac : float
        Fractional part of the initial y; y0 = 165 + y_frac.
    seed : int
        Base seed; the case's noise comes from SeedSequence([seed, index]).
    """

    index: int
    magnitude: float
    sigma_n: float
    y_frac: float
    seed: int = 0

    @property
    def y0(self) -> float:
        """Initial y, pixels."""
        return instrument.CENTER_XY[1] + self.y_frac

    @property
    def seq_id(self) -> str:
        """Sequence id, e.g. ``single_m5.0_s4_y0.37_2517``."""
        return (f"single_m{self.magnitude:.1f}_s{self.sigma_n:g}_y{self.y_frac:.2f}"
                f"_{self.index:04d}")

    def seed_sequence(self) -> np.random.SeedSequence:
        """Independent, reproducible seed of this case."""
        return np.random.SeedSequence([int(self.seed), int(self.index)])


def single_star_cases(
    magnitudes: Iterable[float] = PAPER_MAGNITUDES,
    sigmas: Iterable[float] = PAPER_SIGMAS,
    y_fracs: Iterable[float] = PAPER_Y_FRACS,
    *,
    step: int = 1,
    sample: int | None = None,
    seed: int = 0,
) -> list[SingleStarCase]:
    """Cases of the single-star subset (Section IV-B-1), optionally subsampled.

    Parameters
    ----------
    magnitudes, sigmas, y_fracs : iterables of float
        Grid axes (default: the paper's 8 x 6 x 100 grid).
    step : int
        Keep every ``step``-th y fraction (e.g. 10 keeps 0.00, 0.10, ..., 0.90).
    sample : int, optional
        Then keep a random subset of this many cases (drawn with ``seed``), in grid order.
    seed : int
        Base seed of the cases (and of ``sample``).

    Returns
    -------
    list of SingleStarCase
        Indices refer to the full grid of the given axes, so they are stable under ``step``
        and ``sample``.
    """
    if step < 1:
        raise ValueError(f"step must be >= 1, got {step}")
    mags, sigs, fracs = list(magnitudes), list(sigmas), list(y_fracs)
    cases = []
    for a, m in enumerate(mags):
        for b, s in enumerate(sigs):
            for c, y in enumerate(fracs):
                if c % step:
                    continue
                index = (a * len(sigs) + b) * len(fracs) + c
                cases.append(SingleStarCase(index, float(m), float(s), float(y), int(seed)))
    if sample is not None and sample < len(cases):
        keep = np.random.default_rng(seed).choice(len(cases), size=int(sample), replace=False)
        cases = [cases[k] for k in np.sort(keep)]
    return cases


def single_star_x0(los_dec: float = 0.0, n_frames: int = instrument.N_FRAMES) -> float:
    """Initial x of the subset, x0 = 128 - l / 2 with l of Eq. 9 (122.79 px at delta = 0)."""
    return instrument.CENTER_XY[0] - 0.5 * instrument.trajectory_length(los_dec, n_frames)


def simulate_single_star(
    case: SingleStarCase,
    *,
    background: BackgroundConfig | None = None,
    exposure: float | None = None,
    los_ra: float = 90.0,
    los_dec: float = 0.0,
    quantize: bool = True,
    psf_sigma: float = instrument.PSF_SIGMA_PX,
    psf: PsfFamily | None = None,
) -> tuple[Sequence, Truth]:
    """Render one single-star case into a sequence and its truth.

    Parameters
    ----------
    case : SingleStarCase
    background : BackgroundConfig, optional
        Fixed-noise model (default: :class:`BackgroundConfig` defaults); its ``sigma_n`` and
        ``quantize`` are replaced by the case's and ``quantize``.
    exposure : float, optional
        tau, seconds (default 1 / f).
    los_ra, los_dec : float
        Line of sight, degrees (only V_x(delta) and the header depend on them).
    quantize : bool
        uint16 frames (True) or float32.
    psf_sigma : float
        sigma_PSF, pixels.
    psf : PsfFamily, optional
        True PSF (:mod:`giirs.simulate.psf_families`); overrides ``psf_sigma``.

    Returns
    -------
    (Sequence, Truth)
    """
    bg = dataclasses.replace(background or BackgroundConfig(), sigma_n=case.sigma_n,
                             quantize=quantize)
    config = SceneConfig(los_ra=los_ra, los_dec=los_dec, date_obs=SUBSET_DATE_OBS,
                         seq_id=case.seq_id, exposure=exposure, psf_sigma=psf_sigma,
                         psf=psf, background=bg)
    star = PixelStar(single_star_x0(los_dec), case.y0, case.magnitude, id="S1")
    return simulate_scene([star], config, seed=case.seed_sequence(),
                          params={"case": dataclasses.asdict(case)})


def multi_star_scene(
    stars: SequenceABC[Star],
    *,
    los_ra: float = 90.0,
    los_dec: float = 0.0,
    sigma_n: float = 2.0,
    seed: int | np.random.SeedSequence = 0,
    date_obs: str = SUBSET_DATE_OBS,
    seq_id: str = "scene",
    exposure: float | None = None,
    background: BackgroundConfig | None = None,
    straylight: StrayLightConfig | None = None,
    apparent: ApparentFn | None = None,
    target: int | None = 0,
    target_hip: int | None = None,
    quantize: bool = True,
    **config_changes: Any,
) -> tuple[Sequence, Truth]:
    """Render a multi-star scene (the constellation subset, Section IV-B-2).

    Parameters
    ----------
    stars : sequence of SkyStar or PixelStar
        Sky stars are projected from the turning line of sight (Eq. 15-18); give
        ``catalog_id`` to carry catalogue names into the truth.
    los_ra, los_dec : float
        Line of sight at t = 0, degrees.
    sigma_n : float
        White-noise standard deviation, counts.
    seed : int or SeedSequence
        Seed of the per-frame noise.
    date_obs, seq_id : str
        Header values.
    exposure : float, optional
        tau, seconds (default 1 / f).
    background : BackgroundConfig, optional
        Fixed-noise model; ``sigma_n`` and ``quantize`` override its fields.
    straylight : StrayLightConfig, optional
        Midnight stray light.
    apparent : callable, optional
        Catalogue-to-apparent place transform for sky stars.
    target : int or None
        Index of the predicted star (``TARG_X``/``TARG_Y``).
    target_hip : int or None
        ``TARGHIP`` of the predicted star.
    quantize : bool
        uint16 (True) or float32 frames.
    **config_changes
        Further :class:`SceneConfig` fields (e.g. ``psf_sigma``, ``target_offset``).

    Returns
    -------
    (Sequence, Truth)
    """
    bg = dataclasses.replace(background or BackgroundConfig(), sigma_n=sigma_n,
                             quantize=quantize)
    config = SceneConfig(los_ra=los_ra, los_dec=los_dec, date_obs=date_obs, seq_id=seq_id,
                         exposure=exposure, background=bg,
                         straylight=straylight or StrayLightConfig(), target_hip=target_hip,
                         **config_changes)
    return simulate_scene(stars, config, seed=seed, apparent=apparent, target=target)
