"""Named scenes for demos, tests and sample data: ``giirs simulate PRESET``.

Presets (each returns a list of ``(Sequence, Truth)``):

- ``single``: one bright star (mag 5.0) near the centre, sigma_n = 2;
- ``faint``: one faint star (mag 6.5) at sigma_n = 10, the paper's hardest noise level;
- ``two-star``: two stars (mag 5.0 and 5.8), the second 2.6 px away in y (3.5 px in x);
- ``midnight``: local midnight, stray light of strength 1 (saturation, a background that
  changes during the sequence, strong shot noise) over a mag 6.0 star: a failure case;
- ``corner``: a mag 4.5 star whose track runs into the shaded (lens-hood) corner at high x,
  low y;
- ``empty``: no star, with hot pixels and impulse hits (nothing should be detected);
- ``day`` (``--day``): a sequence every ``step_minutes`` over 24 h of local time, one star
  each, with the stray-light strength of :func:`straylight_strength`.

Metadata: the line of sight looks just north of the Earth disk (the Earth's half-angle from
GEO is 8.7 deg) towards the anti-satellite direction, LOS_RA = GMST + SAT_LON + 180 deg + a
small offset at DATE-OBS, LOS_DEC = 9.6 deg, so the Sun is indeed near the line of sight at
local midnight. Stars are placed as sky stars (RA/Dec from ``pixel_to_radec`` of the wanted
t = 0 position), so presets exercise the Eq. 15-18 path and their truth carries RA/Dec.
TARG_X/TARG_Y are the target's true t = 0 position plus a fixed pointing error of (0.6, -0.4)
px. A preset may be given a catalogue star (``target_star``): the line of sight is then turned
so that the star lands at the preset's position, and ``TARGHIP`` is taken from its
``catalog_id`` (``"HIP n"``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from giirs import instrument, projection
from giirs.sequence import Sequence
from giirs.simulate.background import BackgroundConfig
from giirs.simulate.glare import glare_config
from giirs.simulate.scene import SceneConfig, SkyStar, simulate_scene
from giirs.simulate.straylight import (
    StrayLightConfig,
    local_solar_time,
    straylight_strength,
    utc_for_local_time,
)
from giirs.truth import Truth

__all__ = [
    "PRESETS",
    "PresetOptions",
    "SAMPLE_DATA",
    "SAMPLE_SEED",
    "los_for_time",
    "point_los_at",
    "make_preset",
    "day_sequences",
    "write_outputs",
    "write_sample_data",
]

#: Default UTC date of the presets (the paper's in-orbit test week, Table 8).
DEFAULT_DATE: str = "2017-04-12"
#: Declination of the presets' line of sight, degrees (just north of the Earth disk).
DEFAULT_LOS_DEC: float = 9.6
#: Pointing error added to the target's true position for TARG_X/TARG_Y, pixels.
POINTING_ERROR_PX: tuple[float, float] = (0.6, -0.4)
#: Seed of the sample data set.
SAMPLE_SEED: int = 2019
#: Linear GMST (IAU 1982, in UT): its value at J2000.0, degrees, its rate, degrees per day,
#: and the Julian date of J2000.0.
_GMST_J2000_DEG, _GMST_RATE_DEG_PER_DAY, _J2000_JD = 280.46061837, 360.98564736629, 2451545.0
#: The day's scene (:func:`day_sequences`): one star at a seeded t = 0 position in these x and
#: y ranges (pixels, well inside the frame), of this magnitude, at this sigma_n, with the line
#: of sight turned by up to this many degrees of RA from the anti-satellite direction.
_DAY_X_RANGE, _DAY_Y_RANGE = (100.0, 130.0), (120.0, 210.0)
_DAY_MAGNITUDE, _DAY_SIGMA_N, _DAY_RA_OFFSET_DEG = 5.5, 4.0, 4.0
#: Second key of the day's seed sequence (that of its scenes), beside ``options.seed``.
_DAY_SEED_KEY = 86400
_MINUTES_PER_DAY = 1440


@dataclasses.dataclass(frozen=True)
class PresetOptions:
    """Overrides of a preset; None keeps the preset's own value.

    Attributes
    ----------
    magnitude : float or None
        Magnitude of the target star (the first star).
    sigma_n : float or None
        White-noise sigma, counts.
    seed : int
        Seed; sequence k of ``count`` uses SeedSequence([seed, k]).
    count : int
        Number of sequences (different noise, same scene).
    exposure : float or None
        tau, seconds (None: 1 / f).
    strength : float or None
        Stray-light strength (midnight: 1; other presets: 0).
    hot_pixels, cosmic_rays : int or None
        Hot pixels in the fixed pattern; single-frame impulse hits per sequence.
    quantize : bool
        uint16 (True) or float32 frames.
    date : str or None
        UTC date ``YYYY-MM-DD`` (default 2017-04-12).
    step_minutes : float
        ``day``: minutes between sequences.
    target_star : SkyStar or None
        A catalogue star to use as the target (hook for the catalogue; see module docstring).
    """

    magnitude: float | None = None
    sigma_n: float | None = None
    seed: int = 0
    count: int = 1
    exposure: float | None = None
    strength: float | None = None
    hot_pixels: int | None = None
    cosmic_rays: int | None = None
    quantize: bool = True
    date: str | None = None
    step_minutes: float = 30.0
    target_star: SkyStar | None = None


@dataclasses.dataclass(frozen=True)
class _Spec:
    """Internal description of a preset scene."""

    stars: tuple[tuple[float, float, float], ...]  # (x0, y0, magnitude) at t = 0
    sigma_n: float
    local_time_h: float = 11.0  # mid-morning: no stray light
    strength: float = 0.0
    hot_pixels: int = 0
    cosmic_rays: int = 0
    ra_offset_deg: float = 0.0
    target_xy: tuple[float, float] | None = None


_SPECS: dict[str, _Spec] = {
    "single": _Spec(stars=((118.3, 160.6, 5.0),), sigma_n=2.0),
    "faint": _Spec(stars=((120.2, 171.35, 6.5),), sigma_n=10.0, ra_offset_deg=-1.3),
    "two-star": _Spec(stars=((116.4, 150.3, 5.0), (119.9, 152.9, 5.8)), sigma_n=4.0,
                      ra_offset_deg=2.1),
    "midnight": _Spec(stars=((124.0, 120.0, 6.0),), sigma_n=4.0, local_time_h=0.0,
                      strength=1.0),
    "corner": _Spec(stars=((236.0, 16.0, 4.5),), sigma_n=2.0, ra_offset_deg=-3.4),
    "empty": _Spec(stars=(), sigma_n=4.0, hot_pixels=3, cosmic_rays=2, ra_offset_deg=4.0,
                   target_xy=(128.0, 165.0)),
    # the stronger stray light (giirs.simulate.glare); ``strength`` is its knob G
    "glare": _Spec(stars=((124.0, 200.0, 6.0),), sigma_n=4.0, local_time_h=0.0, strength=2.0),
    "glare-empty": _Spec(stars=(), sigma_n=4.0, local_time_h=0.0, strength=2.0,
                         target_xy=(128.0, 165.0)),
}
#: Presets whose stray light is the glare of :mod:`giirs.simulate.glare`.
_GLARE_PRESETS = ("glare", "glare-empty")
#: Second key of a glare sequence's seed (its source and ghosts), beside the noise's.
_GLARE_SEED_KEY = 4095

#: Preset names accepted by :func:`make_preset` (``day`` is :func:`day_sequences`).
PRESETS: tuple[str, ...] = (*_SPECS, "day")

#: The sample data set: (file stem, preset, options).
SAMPLE_DATA: tuple[tuple[str, str, PresetOptions], ...] = (
    ("bright_single", "single", PresetOptions(seed=SAMPLE_SEED)),
    ("faint_single", "faint", PresetOptions(seed=SAMPLE_SEED)),
    ("two_stars", "two-star", PresetOptions(seed=SAMPLE_SEED)),
    ("midnight", "midnight", PresetOptions(seed=SAMPLE_SEED)),
    ("corner", "corner", PresetOptions(seed=SAMPLE_SEED)),
    ("empty", "empty", PresetOptions(seed=SAMPLE_SEED)),
)


def los_for_time(
    date_obs: str,
    *,
    sat_lon: float = instrument.FY4A_LONGITUDE_DEG,
    ra_offset_deg: float = 0.0,
    dec_deg: float = DEFAULT_LOS_DEC,
) -> tuple[float, float]:
    """A realistic star-sensing line of sight at ``date_obs``, degrees.

    The anti-satellite direction (towards the Earth's centre) has RA = GMST + lon + 180 deg;
    star sensing looks just beyond the Earth's limb, here at declination ``dec_deg``. GMST is
    the linear IAU 1982 expression in UT (UTC is close enough for "real-looking" values).
    """
    from astropy.time import Time

    jd = Time(date_obs, format="isot", scale="utc").jd
    gmst = _GMST_J2000_DEG + _GMST_RATE_DEG_PER_DAY * (jd - _J2000_JD)
    return (gmst + sat_lon + 180.0 + ra_offset_deg) % 360.0, float(dec_deg)


def point_los_at(
    ra: float, dec: float, x: float, y: float, *, iterations: int = 4
) -> tuple[float, float]:
    """Line of sight (degrees) that puts the sky direction (ra, dec) at pixel (x, y) at t = 0.

    Newton-like iterations on Eq. 15-18: moving the line of sight by one pixel angle moves the
    star by about one pixel (+RA of the LOS: +x; +Dec of the LOS: +y).
    """
    los_ra, los_dec = float(ra), float(dec)
    psi_deg = math.degrees(instrument.PIXEL_ANGLE_RAD)
    for _ in range(iterations):
        px, py = projection.radec_to_pixel(ra, dec, los_ra, los_dec)
        los_ra -= (float(px) - x) * psi_deg / math.cos(math.radians(los_dec))
        los_dec -= (float(py) - y) * psi_deg
    return los_ra % 360.0, los_dec


def _background(spec: _Spec, opts: PresetOptions) -> BackgroundConfig:
    return BackgroundConfig(
        sigma_n=spec.sigma_n if opts.sigma_n is None else float(opts.sigma_n),
        hot_pixels=spec.hot_pixels if opts.hot_pixels is None else int(opts.hot_pixels),
        cosmic_rays=spec.cosmic_rays if opts.cosmic_rays is None else int(opts.cosmic_rays),
        quantize=opts.quantize,
    )


def _scene(
    name: str, spec: _Spec, opts: PresetOptions, seq_id: str, date_obs: str, seed: Any,
    strength: float, straylight: StrayLightConfig | None = None,
    params: dict[str, Any] | None = None,
) -> tuple[Sequence, Truth]:
    """Render one preset sequence (stars placed on the sky at their wanted t = 0 pixels)."""
    los_ra, los_dec = los_for_time(date_obs, ra_offset_deg=spec.ra_offset_deg)
    placed = list(spec.stars)
    if opts.magnitude is not None and placed:
        placed[0] = (placed[0][0], placed[0][1], float(opts.magnitude))
    target_hip = None
    stars: list[SkyStar] = []
    if opts.target_star is not None and placed:
        t = opts.target_star
        los_ra, los_dec = point_los_at(t.ra, t.dec, placed[0][0], placed[0][1])
        mag = t.magnitude if opts.magnitude is None else float(opts.magnitude)
        stars.append(dataclasses.replace(t, magnitude=mag, id=t.id or "S1"))
        if t.catalog_id and t.catalog_id.upper().startswith("HIP"):
            target_hip = int(t.catalog_id.split()[-1])
        placed = placed[1:]
    for x0, y0, mag in placed:
        ra, dec = projection.pixel_to_radec(x0, y0, los_ra, los_dec)
        stars.append(SkyStar(float(ra), float(dec), mag, id=f"S{len(stars) + 1}"))
    config = SceneConfig(
        los_ra=los_ra, los_dec=los_dec, date_obs=date_obs, seq_id=seq_id,
        exposure=opts.exposure, target_hip=target_hip, target_xy=spec.target_xy,
        target_offset=POINTING_ERROR_PX, background=_background(spec, opts),
        straylight=straylight or StrayLightConfig(strength=strength),
    )
    return simulate_scene(stars, config, seed=seed, params={
        "preset": name, "local_time_h": round(local_solar_time(date_obs), 6), **(params or {})})


def make_preset(name: str, options: PresetOptions = PresetOptions(),
                *, name_prefix: str | None = None) -> list[tuple[Sequence, Truth]]:
    """Simulate a named preset.

    Parameters
    ----------
    name : str
        One of :data:`PRESETS` (``day`` delegates to :func:`day_sequences`).
    options : PresetOptions
        Overrides.
    name_prefix : str, optional
        SEQID stem (default: the preset name with ``-`` replaced by ``_``); with ``count > 1``
        a ``_kkk`` index is appended.

    Returns
    -------
    list of (Sequence, Truth)
    """
    if name == "day":
        return day_sequences(options)
    if name not in _SPECS:
        raise ValueError(f"unknown preset {name!r}; choose from {', '.join(PRESETS)}")
    if options.count < 1:
        raise ValueError(f"count must be >= 1, got {options.count}")
    spec = _SPECS[name]
    stem = name_prefix or name.replace("-", "_")
    date_obs = utc_for_local_time(options.date or DEFAULT_DATE, spec.local_time_h)
    strength = spec.strength if options.strength is None else float(options.strength)
    out = []
    for k in range(options.count):
        seq_id = stem if options.count == 1 else f"{stem}_{k:03d}"
        seed = np.random.SeedSequence([int(options.seed), k])
        light = None
        if name in _GLARE_PRESETS:
            light = glare_config(strength, np.random.default_rng(
                [int(options.seed), k, _GLARE_SEED_KEY]))
        out.append(_scene(name, spec, options, seq_id, date_obs, seed, strength, light,
                          {"glare_strength": strength} if light is not None else None))
    return out


def day_sequences(options: PresetOptions = PresetOptions()) -> list[tuple[Sequence, Truth]]:
    """A day of sequences: one every ``options.step_minutes`` of local solar time over 24 h.

    Each has one star (mag 5.5 unless overridden) at a seeded position well inside the frame,
    sigma_n = 4 unless overridden, and the stray-light strength of
    :func:`straylight_strength` at its local time (``options.strength`` scales it). SEQIDs are
    ``day_HHMM`` (local time).
    """
    step = float(options.step_minutes)
    if not 0 < step <= _MINUTES_PER_DAY:
        raise ValueError(f"step_minutes must be in (0, {_MINUTES_PER_DAY}], got {step}")
    rng = np.random.default_rng(np.random.SeedSequence([int(options.seed), _DAY_SEED_KEY]))
    n = int(math.floor(_MINUTES_PER_DAY / step + 1e-9))  # a whole ratio rounded below counts
    scale = 1.0 if options.strength is None else float(options.strength)
    out = []
    for k in range(n):
        local_h = k * step / 60.0
        x0, y0 = rng.uniform(*_DAY_X_RANGE), rng.uniform(*_DAY_Y_RANGE)
        spec = _Spec(stars=((x0, y0, _DAY_MAGNITUDE),), sigma_n=_DAY_SIGMA_N, local_time_h=local_h,
                     ra_offset_deg=float(rng.uniform(-_DAY_RA_OFFSET_DEG, _DAY_RA_OFFSET_DEG)))
        hh, mm = divmod(round(k * step), 60)
        date_obs = utc_for_local_time(options.date or DEFAULT_DATE, local_h)
        strength = scale * straylight_strength(local_h)
        seed = np.random.SeedSequence([int(options.seed), k])
        out.append(_scene("day", spec, options, f"day_{hh:02d}{mm:02d}", date_obs, seed,
                          strength))
    return out


def write_outputs(
    results: list[tuple[Sequence, Truth]], out_dir: str | Path, fmt: str = "fits",
    *, echo: Callable[[str], None] | None = None,
) -> list[Path]:
    """Write sequences (``<seqid>.fits`` or ``.npz``) and their truth sidecars to ``out_dir``.

    Returns
    -------
    list of Path
        Sequence files written (each with ``<seqid>.truth.json`` beside it).
    """
    from giirs.sequence import write_sequence
    from giirs.truth import truth_path_for, write_truth

    if fmt not in ("fits", "npz"):
        raise ValueError(f"format must be 'fits' or 'npz', got {fmt!r}")
    out_dir = Path(out_dir)
    paths = []
    for sequence, truth in results:
        path = write_sequence(sequence, out_dir / f"{sequence.seq_id}.{fmt}")
        tpath = write_truth(truth_path_for(path), truth)
        paths.append(path)
        if echo:
            echo(f"wrote {path} and {tpath.name}")
    return paths


def write_sample_data(out_dir: str | Path, *, echo: Callable[[str], None] | None = None
                      ) -> list[Path]:
    """(Re)create the sample data set deterministically (FITS + truth sidecars).

    The same call always gives the same frames, headers and truth JSON.
    """
    results = []
    for stem, preset, options in SAMPLE_DATA:
        results.extend(make_preset(preset, options, name_prefix=stem))
    return write_outputs(results, out_dir, "fits", echo=echo)
