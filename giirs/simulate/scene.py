"""Render a star-sensing sequence: drifting stars on the fixed background (Section IV-A).

A star is given either on the sky (:class:`SkyStar`, apparent RA and Dec) or directly in pixels
(:class:`PixelStar`, position at t = 0). Sky stars are projected with Eq. 15-18 from the line of
sight, which turns eastwards in right ascension at the sidereal rate during the sequence
(:func:`giirs.projection.los_at`); pixel stars drift along +x at V_x(delta_p) of Eq. 2.

Timing convention: t_i = i / f is the *mid-exposure* time of frame i, the exposure spans
[t_i - tau/2, t_i + tau/2], and the spot is the exact pixel integral of a Gaussian PSF
(sigma_PSF = 0.3 px) averaged over the motion during the exposure (``giirs.psf``), or of any
PSF family of :mod:`giirs.simulate.psf_families` (``SceneConfig.psf``). The truth
is the position at t_i. Each frame receives the energy beta(M) of Eq. 19, shaded by the lens
hood, on the fixed background of :mod:`giirs.simulate.background` plus, optionally, the
midnight stray light of :mod:`giirs.simulate.straylight`.

Apparent places: sky stars are taken as already apparent (DESIGN.md section 2). A caller that
starts from catalogue places passes ``apparent=f`` with ``f(ra, dec, date_obs) -> (ra, dec)``
(e.g. from ``giirs.catalog.apparent``); this module never imports the catalogue.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from giirs import instrument, projection, psf
from giirs.sequence import Sequence
from giirs.simulate.background import (
    BackgroundConfig,
    add_cosmic_rays,
    digitize,
    fixed_background,
    vignetting_map,
    white_noise,
)
from giirs.simulate.psf_families import GaussianPsf, PsfFamily
from giirs.simulate.psf_render import psf_stamps
from giirs.simulate.straylight import StrayLightConfig, shot_noise_sigma, straylight_cube
from giirs.truth import StarTruth, Truth

__all__ = [
    "SkyStar",
    "PixelStar",
    "Star",
    "ApparentFn",
    "SceneConfig",
    "StarTrack",
    "star_tracks",
    "render_stars",
    "simulate_scene",
]

#: Where a star with no projection (behind the camera) is rendered, pixels: far off the
#: detector, so its stamp falls nowhere.
OFF_DETECTOR_PX = -1e6

#: ``f(ra_deg, dec_deg, date_obs) -> (ra_deg, dec_deg)``: catalogue place to apparent place.
ApparentFn = Callable[[np.ndarray, np.ndarray, str], tuple[np.ndarray, np.ndarray]]


@dataclasses.dataclass(frozen=True)
class SkyStar:
    """A star given on the sky.

    Attributes
    ----------
    ra, dec : float
        Right ascension and declination, degrees (apparent unless ``apparent=`` is passed to
        :func:`simulate_scene`).
    magnitude : float
        Magnitude M (Eq. 19).
    id : str or None
        Truth id (default ``S<n>``).
    catalog_id : str or None
        E.g. ``"HIP 12345"``, copied to the truth.
    """

    ra: float
    dec: float
    magnitude: float
    id: str | None = None
    catalog_id: str | None = None


@dataclasses.dataclass(frozen=True)
class PixelStar:
    """A star given by its pixel position at t = 0, drifting along +x at V_x (Eq. 2).

    Attributes
    ----------
    x0, y0 : float
        Position at t = 0 (mid-exposure of frame 0), pixels.
    magnitude : float
        Magnitude M (Eq. 19).
    id, catalog_id : str or None
        As for :class:`SkyStar`.
    """

    x0: float
    y0: float
    magnitude: float
    id: str | None = None
    catalog_id: str | None = None


Star = SkyStar | PixelStar


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """Everything about a simulated sequence except its stars and seed.

    Attributes
    ----------
    los_ra, los_dec : float
        Apparent line of sight at t = 0, degrees (``LOS_RA``, ``LOS_DEC``).
    date_obs : str
        ISO UTC time of the first frame (``DATE-OBS``).
    seq_id : str
        ``SEQID``.
    n_frames : int
        C, number of frames.
    frame_rate : float
        f, Hz; t_i = i / f (mid-exposure).
    exposure : float or None
        tau, exposure time, seconds; None = 1 / f (the spot smears ~0.43 px), 0 = instantaneous.
    psf_sigma : float
        sigma_PSF, pixels (0.3 for GIIRS), of the Gaussian PSF used when ``psf`` is None.
    psf : PsfFamily or None
        The true PSF (:mod:`giirs.simulate.psf_families`); None = ``GaussianPsf(psf_sigma)``.
        It goes into the truth (``params["psf"]``), never into the sequence file.
    half_width : int or None
        Half size of the rendered stamp, pixels; None = max(4, ceil(reach) + 1) with the
        PSF's reach (``reach_px``: 7 sigma for a Gaussian; ``giirs.psf.STAMP_HALF_WIDTH_PX``).
    sat_lon : float or None
        ``SAT_LON``, degrees east.
    target_hip : int or None
        ``TARGHIP`` (None: no identification asked).
    target_xy : tuple of float or None
        ``TARG_X``, ``TARG_Y``; None = true t = 0 position of the target star (if any).
    target_offset : tuple of float
        Added to the true position when ``target_xy`` is None: the pointing error, pixels.
    background : BackgroundConfig
        Fixed noise, white noise, impulse hits, ADC.
    straylight : StrayLightConfig
        Midnight stray light (strength 0: none).
    """

    los_ra: float = 90.0
    los_dec: float = 0.0
    date_obs: str = "2017-04-12T04:00:00.000"
    seq_id: str = "sim"
    n_frames: int = instrument.N_FRAMES
    frame_rate: float = instrument.FRAME_RATE_HZ
    exposure: float | None = None
    psf_sigma: float = instrument.PSF_SIGMA_PX
    psf: PsfFamily | None = None
    half_width: int | None = None
    sat_lon: float | None = instrument.FY4A_LONGITUDE_DEG
    target_hip: int | None = None
    target_xy: tuple[float, float] | None = None
    target_offset: tuple[float, float] = (0.0, 0.0)
    background: BackgroundConfig = BackgroundConfig()
    straylight: StrayLightConfig = StrayLightConfig()

    def __post_init__(self) -> None:
        if self.n_frames < 1 or self.frame_rate <= 0:
            raise ValueError("SceneConfig needs n_frames >= 1 and frame_rate > 0")
        if self.exposure is not None and not (math.isfinite(self.exposure) and self.exposure >= 0):
            raise ValueError(f"exposure must be finite and >= 0 s, got {self.exposure}")
        if not self.psf_sigma > 0:
            raise ValueError(f"psf_sigma must be positive, got {self.psf_sigma}")
        if self.psf is not None and not hasattr(self.psf, "separable_terms"):
            raise TypeError(f"psf must be a giirs.simulate.psf_families PSF, got {self.psf!r}")

    @property
    def psf_model(self) -> PsfFamily:
        """The true PSF: ``psf``, or the Gaussian of ``psf_sigma``."""
        return GaussianPsf(self.psf_sigma) if self.psf is None else self.psf

    @property
    def gaussian_sigma(self) -> float | None:
        """sigma of a circular Gaussian PSF, else None."""
        if self.psf is None:
            return float(self.psf_sigma)
        return float(self.psf.sigma) if isinstance(self.psf, GaussianPsf) else None

    @property
    def times(self) -> np.ndarray:
        """Mid-exposure frame times t_i = i / f, seconds."""
        return np.arange(self.n_frames, dtype=float) / self.frame_rate

    @property
    def exposure_s(self) -> float:
        """tau, seconds (1 / f when ``exposure`` is None)."""
        return 1.0 / self.frame_rate if self.exposure is None else float(self.exposure)

    @property
    def stamp_half_width(self) -> int:
        """Half size of the rendered stamps, pixels."""
        if self.half_width is not None:
            return int(self.half_width)
        return max(psf.STAMP_HALF_WIDTH_PX, math.ceil(self.psf_model.reach_px) + 1)

    def replace(self, **changes: Any) -> SceneConfig:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


@dataclasses.dataclass(frozen=True)
class StarTrack:
    """Per-frame geometry of one star: mid-exposure position and smear during the exposure.

    Attributes
    ----------
    x, y : ndarray, shape (C,)
        Position at t_i, pixels.
    smear_x : ndarray, shape (C,)
        Motion along x from t_i - tau/2 to t_i + tau/2, pixels.
    ra, dec : float or None
        Apparent place, degrees (sky stars only).
    """

    x: np.ndarray
    y: np.ndarray
    smear_x: np.ndarray
    ra: float | None = None
    dec: float | None = None


def _project(ra: np.ndarray, dec: np.ndarray, config: SceneConfig, t: np.ndarray) -> tuple:
    """Pixel positions (n_t, n_star) of sky directions with the LOS turning (Eq. 15-18)."""
    xs = np.empty((t.size, ra.size))
    ys = np.empty((t.size, ra.size))
    for k, tk in enumerate(t):
        los_ra, los_dec = projection.los_at(config.los_ra, config.los_dec, tk)
        xs[k], ys[k] = projection.radec_to_pixel(ra, dec, float(los_ra), los_dec)
    return xs, ys


def star_tracks(
    stars: Iterable[Star], config: SceneConfig, *, apparent: ApparentFn | None = None
) -> list[StarTrack]:
    """Mid-exposure positions and exposure smear of every star in every frame.

    Parameters
    ----------
    stars : iterable of SkyStar or PixelStar
    config : SceneConfig
    apparent : callable, optional
        ``f(ra, dec, date_obs) -> (ra, dec)`` applied to sky stars before projection.

    Returns
    -------
    list of StarTrack
        In the order of ``stars``.
    """
    stars = list(stars)
    t = config.times
    half = 0.5 * config.exposure_s
    tracks: list[StarTrack | None] = [None] * len(stars)
    v_x = float(instrument.drift_velocity(config.los_dec))  # Eq. 2
    sky_idx = [k for k, s in enumerate(stars) if isinstance(s, SkyStar)]
    for k, s in enumerate(stars):
        if isinstance(s, PixelStar):
            tracks[k] = StarTrack(x=s.x0 + v_x * t, y=np.full(t.size, float(s.y0)),
                                  smear_x=np.full(t.size, v_x * 2.0 * half))
        elif not isinstance(s, SkyStar):
            raise TypeError(f"stars must be SkyStar or PixelStar, got {type(s).__name__}")
    if sky_idx:
        ra = np.array([stars[k].ra for k in sky_idx], dtype=float)
        dec = np.array([stars[k].dec for k in sky_idx], dtype=float)
        if apparent is not None:
            ra, dec = (np.asarray(a, dtype=float) for a in apparent(ra, dec, config.date_obs))
        x_mid, y_mid = _project(ra, dec, config, t)
        if half > 0:
            x_lo, _ = _project(ra, dec, config, t - half)
            x_hi, _ = _project(ra, dec, config, t + half)
            smear = x_hi - x_lo
        else:
            smear = np.zeros_like(x_mid)
        for n, k in enumerate(sky_idx):
            tracks[k] = StarTrack(x=x_mid[:, n], y=y_mid[:, n], smear_x=smear[:, n],
                                  ra=float(ra[n]), dec=float(dec[n]))
    return tracks  # type: ignore[return-value]


def _finite_track(track: StarTrack) -> tuple[np.ndarray, np.ndarray]:
    """x, y with stars behind the camera (non-finite) moved far off the detector."""
    finite = np.isfinite(track.x) & np.isfinite(track.y)
    return np.where(finite, track.x, OFF_DETECTOR_PX), np.where(finite, track.y, OFF_DETECTOR_PX)


def render_stars(
    frames: np.ndarray,
    stars: Iterable[Star],
    tracks: Iterable[StarTrack],
    config: SceneConfig,
    shading: np.ndarray | None = None,
) -> list[np.ndarray]:
    """Add the stars' spots to ``frames`` (C, 256, 330) in place.

    Each frame gets the energy beta(M) of Eq. 19 spread by the pixel-integrated, smeared PSF
    (``config.psf_model``, :func:`giirs.simulate.psf_render.psf_stamps`: the exact closed form
    for the Gaussian families, quadrature for the others) and multiplied by the lens-hood
    shading ``shading`` (None: unshaded). Energy falling outside the detector (or the stamp)
    is lost.

    Returns
    -------
    list of ndarray, shape (C,)
        Per star, the energy recorded in each frame, counts.
    """
    n_x, n_y = frames.shape[1:]
    fluxes = []
    for star, track in zip(stars, tracks, strict=True):
        beta = float(instrument.star_energy(star.magnitude))  # Eq. 19
        x, y = _finite_track(track)
        i0, j0, stamps = psf_stamps(config.psf_model, x, y, track.smear_x,
                                    config.stamp_half_width)
        nx, ny = stamps.shape[1:]
        flux = np.zeros(frames.shape[0])
        for k in range(frames.shape[0]):
            a0, b0 = max(int(i0[k]), 0), max(int(j0[k]), 0)
            a1, b1 = min(int(i0[k]) + nx, n_x), min(int(j0[k]) + ny, n_y)
            if a0 >= a1 or b0 >= b1:
                continue
            stamp = beta * stamps[k, a0 - i0[k]: a1 - i0[k], b0 - j0[k]: b1 - j0[k]]
            if shading is not None:
                stamp *= shading[a0:a1, b0:b1]
            frames[k, a0:a1, b0:b1] += stamp
            flux[k] = stamp.sum()
        fluxes.append(flux)
    return fluxes


def _rng(seed: int | np.random.SeedSequence | np.random.Generator | None) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def _seed_repr(seed: Any) -> Any:
    """JSON-friendly record of a seed (int, SeedSequence entropy, or None for a Generator)."""
    if isinstance(seed, (int, np.integer)):
        return int(seed)
    if isinstance(seed, np.random.SeedSequence):
        ent = seed.entropy
        return [int(e) for e in ent] if isinstance(ent, (list, tuple)) else int(ent)
    return None


def simulate_scene(
    stars: Iterable[Star],
    config: SceneConfig = SceneConfig(),
    *,
    seed: int | np.random.SeedSequence | np.random.Generator | None = 0,
    apparent: ApparentFn | None = None,
    target: int | None = 0,
    params: dict[str, Any] | None = None,
) -> tuple[Sequence, Truth]:
    """Simulate one sequence and its ground truth.

    Parameters
    ----------
    stars : iterable of SkyStar or PixelStar
        The stars (any number, including none).
    config : SceneConfig
        Geometry, timing, PSF, background, noise, stray light and header metadata.
    seed : int, SeedSequence or Generator
        Seed of the per-frame randomness (white noise, impulse hits). The fixed pattern has
        its own seed, ``config.background.pattern_seed`` (the detector).
    apparent : callable, optional
        ``f(ra, dec, date_obs) -> (ra, dec)`` to bring sky stars to their apparent place.
    target : int or None
        Index in ``stars`` of the predicted star, whose true t = 0 position (plus
        ``config.target_offset``) becomes ``TARG_X``/``TARG_Y`` unless ``config.target_xy``
        is set.
    params : dict, optional
        Extra entries for the truth's ``params``.

    Returns
    -------
    (Sequence, Truth)
        uint16 frames (``quantize``) or float32; the truth is for the sidecar only.
    """
    stars = list(stars)
    rng = _rng(seed)
    bg_cfg = config.background
    times = config.times
    shape = (config.n_frames, *instrument.FRAME_SHAPE)
    shading = vignetting_map(bg_cfg.vignetting) if bg_cfg.vignetting.enabled else None

    stray = None
    sigma: float | np.ndarray = bg_cfg.sigma_n
    if config.straylight.enabled:
        stray = straylight_cube(config.straylight, times, shading)
        sigma = shot_noise_sigma(bg_cfg.sigma_n, stray, config.straylight.shot_gain)

    # Noise first, background added in place: the fewest passes over the 2-M pixel cube.
    frames = white_noise(shape, sigma, rng)
    frames += fixed_background(bg_cfg)
    if stray is not None:
        frames += stray
    tracks = star_tracks(stars, config, apparent=apparent)
    fluxes = render_stars(frames, stars, tracks, config, shading)
    hits = add_cosmic_rays(frames, bg_cfg.cosmic_rays, rng, bg_cfg.cosmic_counts)
    n_saturated = int(np.count_nonzero(frames >= bg_cfg.saturation))
    frames = digitize(frames, quantize=bg_cfg.quantize, saturation=bg_cfg.saturation)

    star_truths = tuple(
        StarTruth(
            id=star.id or f"S{n + 1}",
            magnitude=float(star.magnitude),
            energy=float(instrument.star_energy(star.magnitude)),
            x=track.x, y=track.y, flux=flux,
            ra=track.ra, dec=track.dec, catalog_id=star.catalog_id,
        )
        for n, (star, track, flux) in enumerate(zip(stars, tracks, fluxes, strict=True))
    )
    target_xy = config.target_xy
    if target_xy is None and target is not None and stars:
        dx, dy = config.target_offset
        target_xy = (float(tracks[target].x[0]) + dx, float(tracks[target].y[0]) + dy)
    sequence = Sequence(
        frames=frames, times=times, los_ra=config.los_ra % 360.0, los_dec=config.los_dec,
        date_obs=config.date_obs, seq_id=config.seq_id, frame_rate=config.frame_rate,
        target_hip=config.target_hip, target_xy=target_xy, sat_lon=config.sat_lon,
    )
    truth_params: dict[str, Any] = {
        "seed": _seed_repr(seed),
        "sigma_n": bg_cfg.sigma_n,
        "exposure_s": config.exposure_s,
        "psf_sigma": config.gaussian_sigma,
        "psf": config.psf_model.to_dict(),
        "straylight_strength": config.straylight.strength,
        "hot_pixels": bg_cfg.hot_pixels,
        "cosmic_rays": hits,
        "saturated_pixels": n_saturated,
        "quantize": bg_cfg.quantize,
        "target_index": target if stars else None,
    }
    truth_params.update(params or {})
    truth = Truth(sequence=config.seq_id, times=times, stars=star_truths, params=truth_params)
    return sequence, truth
