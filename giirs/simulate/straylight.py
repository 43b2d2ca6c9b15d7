"""Midnight stray light (Section V-A, Table 8).

Around local midnight at the sub-satellite point the Sun lies behind the Earth, close to the
line of sight of the geostationary instrument, and stray light floods the detector: the paper's
execution success ratio falls from over 98 % to 67-79 % between 22:30 and 01:30 local time,
because the images "suffer from saturation and low SNR". We model this as

    S(x, y, t) = s * A * (1 + g t) * V(x, y) * exp(-d(x, y, t) / L),
    d = hypot(x - x_s - u t, y - y_s),

a bright glow from a source just outside the low-y edge of the frame (at (x_s, y_s), y_s < 0)
that grows linearly in time at the fractional rate g and slides along x at u px/s, shaded by the
lens hood V. ``s`` is the strength (0 = none, 1 = a bad midnight, more = worse). Because S
changes during the 8 s of a sequence it is *not* removed by the Eq. 4 fixed-noise mask, unlike
the fixed background. Near the source the glow clips at 4095 (saturated regions), and the random
noise grows with it as shot noise, variance sigma_n^2 + gain * S.

:func:`straylight_strength` maps the local solar time at the sub-satellite longitude
(FY-4A: 104.7 E) to s: zero outside 22:00-02:00, a cos^2 bump peaking at 1 at 00:00.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math

import numpy as np

from giirs import instrument

__all__ = [
    "StrayLightConfig",
    "straylight_strength",
    "local_solar_time",
    "utc_for_local_time",
    "straylight_cube",
    "shot_noise_sigma",
    "Ghost",
    "ghost_cube",
    "CALIBRATED_PEAK",
    "CALIBRATED_WIDTH_H",
    "MIDNIGHT_RIM_PX",
    "calibrated_strength",
    "calibrated_config",
]

#: Table 8 calibration (docs/simulator.md, "Calibration to Table 8"): the strength at local
#: midnight (glow amplitude 0.0147 x 6000 = 88 counts at the source, growing 38 % over a
#: sequence) and the half width of its Lorentzian fall-off with the time from midnight, hours.
#: Fitted (``giirs reproduce table8-calibration --full``) so that our implementation of the
#: paper's method succeeds 72.5 % of the time in 22:30-01:30 and 98.5 % outside (the middles
#: of Table 8's ranges), from its measured success against strength.
CALIBRATED_PEAK = 0.0147
CALIBRATED_WIDTH_H = 4.10
#: Width of the saturated band at the Sun-facing (low-y) edge at calibrated midnight, pixels
#: (1.8 % of the frame; the paper gives no figure), narrowing to none where the strength falls
#: to half its peak (4.1 h from midnight); static within a sequence, so Eq. 4 removes it and
#: it costs only the stars under it.
MIDNIGHT_RIM_PX = 6.0


@dataclasses.dataclass(frozen=True)
class StrayLightConfig:
    """Parameters of the stray-light glow (see the module docstring).

    Attributes
    ----------
    strength : float
        s >= 0; 0 disables the stray light, 1 is a bad midnight.
    amplitude : float
        A, glow at the source at strength 1 and t = 0, counts.
    scale_px : float
        L, e-folding distance of the glow, pixels.
    source_xy : tuple of float
        (x_s, y_s) of the glow's source, pixels (y_s < 0: beyond the low-y edge).
    drift_px_s : float
        u, speed of the source along +x, pixels per second.
    growth_per_s : float
        g, fractional growth of the glow per second.
    shot_gain : float
        Variance of the shot noise per count of stray light (counts).
    ghosts : tuple of Ghost
        Saturated ghost images of the Sun (``giirs.simulate.glare``), added to the glow.
    rim_px : float
        Width of a saturated band along the low-y edge, pixels (0: none).
    """

    strength: float = 0.0
    amplitude: float = 6000.0
    scale_px: float = 110.0
    source_xy: tuple[float, float] = (60.0, -40.0)
    drift_px_s: float = 3.0
    growth_per_s: float = 0.05
    shot_gain: float = 1.0
    ghosts: tuple[Ghost, ...] = ()
    rim_px: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.strength) and self.strength >= 0):
            raise ValueError(f"stray-light strength must be finite and >= 0, got {self.strength}")
        if self.scale_px <= 0:
            raise ValueError("stray-light scale_px must be positive")

    @property
    def enabled(self) -> bool:
        """True when the strength is positive."""
        return self.strength > 0


@dataclasses.dataclass(frozen=True)
class Ghost:
    """A ghost image of the Sun: a flat-topped blob that moves and grows during the sequence.

    Its level is ``amplitude`` inside radius r(t) = radius_px * (1 + growth_per_s * t) of its
    centre (x + vx t, y + vy t) and falls off as a Gaussian of width ``edge_px`` outside, so
    an amplitude above 4095 counts saturates a disc that grows and moves: nothing like a star.

    Attributes
    ----------
    x, y : float
        Centre at t = 0, pixels.
    amplitude : float
        Level of the core, counts (at stray-light strength 1).
    radius_px, edge_px : float
        Core radius at t = 0 and width of its edge, pixels.
    vx, vy : float
        Motion of the centre, pixels per second.
    growth_per_s : float
        Fractional growth of the radius per second.
    """

    x: float
    y: float
    amplitude: float
    radius_px: float
    edge_px: float = 2.0
    vx: float = 0.0
    vy: float = 0.0
    growth_per_s: float = 0.0


def ghost_cube(ghosts: tuple[Ghost, ...], times: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Add the ghosts to ``out`` (C, N_x, N_y) in place, counts; returns ``out``."""
    ix = np.arange(out.shape[1], dtype=np.float32)[:, None]
    iy = np.arange(out.shape[2], dtype=np.float32)[None, :]
    for g in ghosts:
        for k, t in enumerate(np.asarray(times, dtype=float)):
            r = g.radius_px * (1.0 + g.growth_per_s * t)
            d = np.hypot(ix - np.float32(g.x + g.vx * t), iy - np.float32(g.y + g.vy * t))
            over = np.maximum(d - np.float32(r), 0.0) / np.float32(g.edge_px)
            out[k] += np.float32(g.amplitude) * np.exp(-0.5 * over * over)
    return out


def straylight_strength(
    local_time_hours: float | np.ndarray,
    *,
    peak: float = 1.0,
    half_width_hours: float = 2.0,
) -> float | np.ndarray:
    """Stray-light strength s at a local solar time (Section V-A, Table 8).

    s = peak * cos^2(pi/2 * dt / half_width) for |dt| < half_width, else 0, where dt is the
    signed time from local midnight in hours (in [-12, 12)). With the defaults: 0 outside
    22:00-02:00, 1 at 00:00, 0.5 at 23:00 and 01:00, 0.15 at 22:30 and 01:30.

    Parameters
    ----------
    local_time_hours : float or array
        Local solar time at the sub-satellite point, hours (any real; taken modulo 24).
    peak : float
        Strength at midnight.
    half_width_hours : float
        Half width of the midnight window, hours.

    Returns
    -------
    float or array
    """
    t = np.asarray(local_time_hours, dtype=float)
    dt = np.mod(t + 12.0, 24.0) - 12.0
    s = np.where(np.abs(dt) < half_width_hours,
                 peak * np.cos(0.5 * np.pi * dt / half_width_hours) ** 2, 0.0)
    return float(s) if s.ndim == 0 else s


def _parse_utc(date_obs: str) -> _dt.datetime:
    value = _dt.datetime.fromisoformat(date_obs.rstrip("Z"))
    return value.replace(tzinfo=None)


def local_solar_time(date_obs: str, sat_lon_deg: float = instrument.FY4A_LONGITUDE_DEG) -> float:
    """Local mean solar time at the sub-satellite longitude, hours in [0, 24).

    Mean solar time UTC + lon / 15 h; the equation of time (up to ~16 min) is neglected, well
    within the width of the midnight window.

    Parameters
    ----------
    date_obs : str
        ISO UTC time (``DATE-OBS``).
    sat_lon_deg : float
        Sub-satellite longitude, degrees east.
    """
    t = _parse_utc(date_obs)
    hours = t.hour + t.minute / 60.0 + (t.second + t.microsecond * 1e-6) / 3600.0
    return (hours + sat_lon_deg / 15.0) % 24.0


def utc_for_local_time(
    date: str, local_time_hours: float, sat_lon_deg: float = instrument.FY4A_LONGITUDE_DEG
) -> str:
    """ISO UTC time (millisecond precision) of a local mean solar time on a UTC ``date``.

    The result is the UTC instant on ``date`` (``YYYY-MM-DD``) whose local time is
    ``local_time_hours`` (e.g. local 00:00 at 104.7 E is 17:01:12 UTC of the same UTC date).
    """
    day = _dt.datetime.fromisoformat(date[:10])
    utc_hours = (local_time_hours - sat_lon_deg / 15.0) % 24.0
    t = day + _dt.timedelta(milliseconds=round(utc_hours * 3_600_000))
    return t.isoformat(timespec="milliseconds")


def straylight_cube(
    config: StrayLightConfig,
    times: np.ndarray,
    vignetting_map: np.ndarray | None = None,
) -> np.ndarray:
    """Stray-light background S(x, y, t_i), float32 of shape (C, 256, 330), counts.

    Parameters
    ----------
    config : StrayLightConfig
    times : ndarray, shape (C,)
        Frame times (mid-exposure), seconds.
    vignetting_map : ndarray, shape (256, 330), optional
        Lens-hood transmission to apply (None: unshaded).
    """
    times = np.asarray(times, dtype=float)
    out = np.zeros((times.size, *instrument.FRAME_SHAPE), dtype=np.float32)
    if not config.enabled:
        return out
    ix = np.arange(instrument.N_X, dtype=np.float32)[:, None]
    iy = np.arange(instrument.N_Y, dtype=np.float32)[None, :]
    xs, ys = config.source_xy
    for k, t in enumerate(times):
        d = np.hypot(ix - np.float32(xs + config.drift_px_s * t), iy - np.float32(ys))
        level = config.strength * config.amplitude * (1.0 + config.growth_per_s * t)
        np.multiply(np.exp(-d / np.float32(config.scale_px)), np.float32(level), out=out[k])
    if config.ghosts:
        ghost_cube(config.ghosts, times, out)
    if vignetting_map is not None:
        out *= vignetting_map
    if config.rim_px > 0:
        # Whole columns at twice the 12-bit range: saturated whatever the shading and the
        # noise (a partly lit column would be a bright, noisy line along the drift).
        out[:, :, : int(round(config.rim_px))] += np.float32(2 * instrument.SATURATION_COUNTS)
    return out


def calibrated_strength(local_time_hours: float | np.ndarray) -> float | np.ndarray:
    """The Table 8 calibrated strength at a local solar time (docs/simulator.md).

    s = CALIBRATED_PEAK / (1 + (dt / CALIBRATED_WIDTH_H)^2), dt the signed hours from local
    midnight: stray light falls off with the Sun's distance from the line of sight, which
    grows 15 deg an hour.
    """
    t = np.asarray(local_time_hours, dtype=float)
    dt = np.mod(t + 12.0, 24.0) - 12.0
    s = CALIBRATED_PEAK / (1.0 + (dt / CALIBRATED_WIDTH_H) ** 2)
    return float(s) if s.ndim == 0 else s


def calibrated_config(local_time_hours: float, scale: float = 1.0) -> StrayLightConfig:
    """The calibrated stray light of a local time: glow of :func:`calibrated_strength` (times
    ``scale``) and the saturated rim, ``MIDNIGHT_RIM_PX`` at midnight, none where the strength
    is half its peak or less."""
    rel = float(calibrated_strength(local_time_hours)) / CALIBRATED_PEAK
    return StrayLightConfig(strength=scale * rel * CALIBRATED_PEAK,
                            rim_px=MIDNIGHT_RIM_PX * max(2.0 * rel - 1.0, 0.0))


def shot_noise_sigma(sigma_n: float, stray: np.ndarray, gain: float) -> np.ndarray:
    """Per-pixel noise sigma = sqrt(sigma_n^2 + gain * S), float32, same shape as ``stray``."""
    var = np.float32(gain) * stray
    var += np.float32(sigma_n) ** 2
    return np.sqrt(var, out=var)
