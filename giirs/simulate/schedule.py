"""Days and nights of sequences on the paper's schedule (Section V-A, Table 8).

The paper's in-orbit test ran 23,078 centroidings from 2017-04-12 to 04-17, star sensing
all round the clock, and counts local 22:30-01:30 as "midnight" (Table 8). A simulated day
here is one sequence every ``step_minutes`` of local solar time at the sub-satellite point
(the full reproduction takes 3 minutes: 480 a day, an eighth of the paper's ~3,850), each
sensing one of the paper's stars -- a Hipparcos star of the band, V < 7.0 and |Dec| <= 11.5
deg (Table 2), alone in the field of view, with its catalogue magnitude and ``TARGHIP`` -- at
a seeded place in the frame,
under the calibrated stray light of its local time
(:func:`giirs.simulate.straylight.calibrated_config`). The
catalogue supplies the stars only (:func:`paper_stars`, imported when asked); the scene is
the predicted star alone.

:func:`glare_night` is a night of the much stronger light of :mod:`giirs.simulate.glare`, with
the paper's stars or with none (every track reported there is false).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence as Seq

import numpy as np

from giirs.sequence import Sequence
from giirs.simulate.glare import glare_config
from giirs.simulate.presets import DEFAULT_DATE, PresetOptions, _scene, _Spec
from giirs.simulate.scene import SkyStar
from giirs.simulate.straylight import calibrated_config, utc_for_local_time
from giirs.truth import Truth

__all__ = ["MIDNIGHT_WINDOW_H", "PAPER_DAYS", "PAPER_SIGMA_N", "is_midnight", "paper_stars",
           "paper_day", "paper_day_sequence", "glare_night"]

#: Table 8's "midnight": local solar time 22:30 to 01:30, hours from local midnight.
MIDNIGHT_WINDOW_H: tuple[float, float] = (-1.5, 1.5)
#: The dates of Table 8.
PAPER_DAYS: tuple[str, ...] = ("2017-04-12", "2017-04-13", "2017-04-14", "2017-04-15",
                               "2017-04-16", "2017-04-17")
#: White noise of the simulated days, counts: the middle of the paper's Table 6 range.
PAPER_SIGMA_N = 4.0
#: Where the target is placed at t = 0, pixels: its whole track on the detector, clear of
#: the shaded corners' worst.
_X_RANGE, _Y_RANGE = (30.0, 215.0), (25.0, 305.0)
#: Second seed key of a day's draws (stars and places) and of a night's.
_DAY_KEY, _NIGHT_KEY = 8_0000, 8_0001
_MINUTES_PER_DAY = 1440.0


def is_midnight(local_time_h: float | np.ndarray) -> bool | np.ndarray:
    """True for local times inside Table 8's midnight window (22:30 <= t < 01:30)."""
    dt = np.mod(np.asarray(local_time_h, float) + 12.0, 24.0) - 12.0
    inside = (dt >= MIDNIGHT_WINDOW_H[0]) & (dt < MIDNIGHT_WINDOW_H[1])
    return bool(inside) if inside.ndim == 0 else inside


#: A guide star is sensed alone: no other Hipparcos star to V = 7.5 within this many degrees
#: (the frame's diagonal, 1.34 deg), so that the simulated scene -- the target alone -- is the
#: field the catalogue predicts wherever in the frame the target is placed.
ISOLATION_DEG = 1.35
#: Faintest neighbour that counts for the isolation, V.
ISOLATION_MAG = 7.5


@functools.lru_cache(maxsize=1)
def paper_stars() -> tuple[SkyStar, ...]:
    """The paper's stars: Hipparcos stars of the band, V < 7.0, |Dec| <= 11.5 deg (Table 2,
    ``giirs.reproduce.table2.merged_observable``), alone in the field of view
    (:data:`ISOLATION_DEG`): the guide stars a one-star sensing schedule picks."""
    from scipy.spatial import cKDTree

    from giirs.reproduce.table2 import merged_observable, observable_stars

    ra, dec, mag, hip = merged_observable()
    near = observable_stars(None, mag_limit=ISOLATION_MAG, dec_limit=11.5 + ISOLATION_DEG)

    def unit(a: np.ndarray, d: np.ndarray) -> np.ndarray:
        a, d = np.radians(a), np.radians(d)
        return np.stack([np.cos(d) * np.cos(a), np.cos(d) * np.sin(a), np.sin(d)], axis=1)

    chord = 2.0 * math.sin(math.radians(ISOLATION_DEG) / 2.0)
    counts = np.array([len(n) for n in cKDTree(unit(near.ra, near.dec)).query_ball_point(
        unit(ra, dec), chord)])
    alone = counts <= 1  # itself (a merged pair counts its components: not alone)
    return tuple(SkyStar(float(a), float(d), float(m), id="S1", catalog_id=f"HIP {int(h)}")
                 for a, d, m, h, ok in zip(ra, dec, mag, hip, alone, strict=True) if ok)


def _sequence(rng: np.random.Generator, stars: Seq[SkyStar], local_h: float, date: str,
              seq_id: str, seed: np.random.SeedSequence, strength: float, light, sigma_n: float,
              extra: dict) -> tuple[Sequence, Truth]:
    x0, y0 = rng.uniform(*_X_RANGE), rng.uniform(*_Y_RANGE)
    star = stars[int(rng.integers(len(stars)))] if stars else None
    spec = _Spec(stars=((x0, y0, star.magnitude),) if star else (), sigma_n=sigma_n,
                 local_time_h=local_h, strength=strength,
                 target_xy=None if star else (x0, y0))
    options = PresetOptions(target_star=star)
    date_obs = utc_for_local_time(date, local_h)
    params = {"midnight": is_midnight(local_h), **extra}
    return _scene("paper-day", spec, options, seq_id, date_obs, seed, strength, light, params)


def paper_day(
    date: str = DEFAULT_DATE,
    *,
    step_minutes: float = 30.0,
    seed: int = 0,
    stars: Seq[SkyStar] | None = None,
    sigma_n: float = PAPER_SIGMA_N,
    strength_scale: float = 1.0,
) -> list[tuple[Sequence, Truth]]:
    """A day of sequences on the paper's schedule under the calibrated midnight light.

    Parameters
    ----------
    date : str
        UTC date ``YYYY-MM-DD`` (Table 8: :data:`PAPER_DAYS`).
    step_minutes : float
        Minutes of local solar time between sequences, from 00:00.
    seed : int
        Seed of the day: the stars, their places and every sequence's noise.
    stars : sequence of SkyStar, optional
        The stars to sense (default :func:`paper_stars`); each sequence draws one.
    sigma_n : float
        White noise, counts.
    strength_scale : float
        Factor on the stray-light strength of the local time.

    Returns
    -------
    list of (Sequence, Truth)
        SEQIDs ``<date>_HHMM`` (local time); the truth's ``params`` hold ``local_time_h``,
        ``midnight`` (Table 8's window) and ``straylight_strength``.
    """
    if not 0 < step_minutes <= _MINUTES_PER_DAY:
        raise ValueError(f"step_minutes must be in (0, 1440], got {step_minutes}")
    stars = paper_stars() if stars is None else tuple(stars)
    n = int(math.floor(_MINUTES_PER_DAY / step_minutes + 1e-9))
    return [paper_day_sequence(date, k, step_minutes=step_minutes, seed=seed, stars=stars,
                               sigma_n=sigma_n, strength_scale=strength_scale)
            for k in range(n)]


def paper_day_sequence(
    date: str, k: int, *, step_minutes: float = 30.0, seed: int = 0,
    stars: Seq[SkyStar] | None = None, sigma_n: float = PAPER_SIGMA_N,
    strength_scale: float = 1.0,
) -> tuple[Sequence, Truth]:
    """Sequence ``k`` of :func:`paper_day` (local time ``k * step_minutes``), by itself: each
    sequence has its own seeds, so a day can be simulated in pieces and in parallel."""
    stars = paper_stars() if stars is None else tuple(stars)
    day = int(date.replace("-", ""))
    local_h = k * step_minutes / 60.0
    hh, mm = divmod(round(k * step_minutes), 60)
    light = calibrated_config(local_h, strength_scale)
    rng = np.random.default_rng([int(seed), _DAY_KEY, day, int(k)])
    return _sequence(rng, stars, local_h, date, f"{date}_{hh:02d}{mm:02d}",
                     np.random.SeedSequence([int(seed), day, int(k)]), light.strength, light,
                     sigma_n, {})


def glare_night(
    strength: float = 2.0,
    *,
    step_minutes: float = 10.0,
    seed: int = 0,
    stars: Seq[SkyStar] | None | bool = None,
    date: str = DEFAULT_DATE,
    sigma_n: float = PAPER_SIGMA_N,
) -> list[tuple[Sequence, Truth]]:
    """A night (local 22:30-01:30) of the strong stray light of :mod:`giirs.simulate.glare`.

    Parameters
    ----------
    strength : float
        The glare's knob G (:data:`giirs.simulate.glare.GLARE_STRENGTHS`), the same all night.
    step_minutes : float
        Minutes between sequences.
    seed : int
    stars : sequence of SkyStar, None or False
        None: the paper's stars (:func:`paper_stars`); False: star-free sequences (their
        ``TARG_X``/``TARG_Y`` still name a place); or the stars to draw from.
    date : str
    sigma_n : float

    Returns
    -------
    list of (Sequence, Truth)
        SEQIDs ``glare<G>_HHMM``; the truth's ``params`` hold ``glare_strength``.
    """
    if stars is False:
        pool: tuple[SkyStar, ...] = ()
    else:
        pool = paper_stars() if stars is None or stars is True else tuple(stars)
    rng = np.random.default_rng([int(seed), _NIGHT_KEY, round(1000 * strength)])
    start = 60.0 * (24.0 + MIDNIGHT_WINDOW_H[0])
    span = 60.0 * (MIDNIGHT_WINDOW_H[1] - MIDNIGHT_WINDOW_H[0])
    out = []
    for k in range(int(math.floor(span / step_minutes + 1e-9))):
        minutes = (start + k * step_minutes) % _MINUTES_PER_DAY
        hh, mm = divmod(round(minutes), 60)
        light = glare_config(strength, rng)
        out.append(_sequence(rng, pool, minutes / 60.0, date,
                             f"glare{strength:g}_{hh:02d}{mm:02d}",
                             np.random.SeedSequence([int(seed), _NIGHT_KEY, k]), 1.0, light,
                             sigma_n, {"glare_strength": float(strength)}))
    return out
