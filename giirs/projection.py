"""Sky-to-detector projection of Section IV-A (Eq. 15-18) and the drifting line of sight.

Y = D R_y(-delta_p) R_z(alpha_p) X + Y0 (Eq. 15) with the rotations of Eq. 16-17 and the
projection D of Eq. 18: the star's direction cosines in the camera frame, whose first axis is
the line of sight, are scaled by -1/psi. Larger right ascension gives smaller x, larger
declination smaller y (DESIGN.md section 1). During a sequence the geostationary instrument's
line of sight turns eastwards with the Earth at the sidereal rate, so the right ascension of the
line of sight grows by 360 deg per sidereal day and stars drift along +x at V_x (Eq. 2).

All angles are degrees; pixel positions are floats in the ``[x, y]`` convention.
"""

from __future__ import annotations

import math

import numpy as np

from giirs import instrument

__all__ = [
    "SIDEREAL_RATE_DEG_S",
    "rotation_matrix",
    "radec_to_unit",
    "unit_to_radec",
    "radec_to_pixel",
    "pixel_to_radec",
    "los_at",
    "track",
]

#: Rate at which the line of sight of a geostationary instrument turns in right ascension.
SIDEREAL_RATE_DEG_S: float = 360.0 / instrument.SIDEREAL_DAY_S


def _rz(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # Eq. 17


def _ry(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])  # Eq. 16


def rotation_matrix(los_ra: float, los_dec: float) -> np.ndarray:
    """Celestial-to-camera rotation R_y(-delta_p) R_z(alpha_p) of Eq. 15 (degrees in)."""
    return _ry(-np.radians(los_dec)) @ _rz(np.radians(los_ra))


def radec_to_unit(ra: np.ndarray | float, dec: np.ndarray | float) -> np.ndarray:
    """Unit vectors X = [cos a cos d, sin a cos d, sin d] (Section IV-A), shape (..., 3)."""
    if type(ra) is float and type(dec) is float:  # one direction: math, not six ufunc calls
        a, d = math.radians(ra), math.radians(dec)
        return np.array([math.cos(a) * math.cos(d), math.sin(a) * math.cos(d), math.sin(d)])
    a, d = np.radians(ra), np.radians(dec)
    return np.stack(np.broadcast_arrays(np.cos(a) * np.cos(d), np.sin(a) * np.cos(d), np.sin(d)),
                    axis=-1)


def unit_to_radec(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Right ascension in [0, 360) and declination, degrees, of vectors of shape (..., 3)."""
    v = np.asarray(v, dtype=float)
    ra = np.degrees(np.arctan2(v[..., 1], v[..., 0])) % 360.0
    dec = np.degrees(np.arcsin(np.clip(v[..., 2] / np.linalg.norm(v, axis=-1), -1.0, 1.0)))
    return ra, dec


def radec_to_pixel(
    ra: np.ndarray | float,
    dec: np.ndarray | float,
    los_ra: float,
    los_dec: float,
    *,
    center: tuple[float, float] = instrument.CENTER_XY,
    pixel_angle: float = instrument.PIXEL_ANGLE_RAD,
) -> tuple[np.ndarray, np.ndarray]:
    """Project sky directions into the detector (Eq. 15-18).

    Parameters
    ----------
    ra, dec : float or array
        Directions, degrees (apparent place, same frame as the line of sight).
    los_ra, los_dec : float
        Line of sight alpha_p, delta_p, degrees.

    Returns
    -------
    x, y : ndarray
        Pixel positions. Directions behind the camera give NaN.
    """
    cam = radec_to_unit(ra, dec) @ rotation_matrix(los_ra, los_dec).T
    x = -cam[..., 1] / pixel_angle + center[0]  # Eq. 18, first row of D
    y = -cam[..., 2] / pixel_angle + center[1]
    behind = cam[..., 0] <= 0
    return np.where(behind, np.nan, x), np.where(behind, np.nan, y)


def pixel_to_radec(
    x: np.ndarray | float,
    y: np.ndarray | float,
    los_ra: float,
    los_dec: float,
    *,
    center: tuple[float, float] = instrument.CENTER_XY,
    pixel_angle: float = instrument.PIXEL_ANGLE_RAD,
) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`radec_to_pixel`: sky direction (degrees) seen at pixel (x, y)."""
    c2 = -(np.asarray(x, dtype=float) - center[0]) * pixel_angle
    c3 = -(np.asarray(y, dtype=float) - center[1]) * pixel_angle
    c1 = np.sqrt(np.clip(1.0 - c2**2 - c3**2, 0.0, None))
    cam = np.stack(np.broadcast_arrays(c1, c2, c3), axis=-1)
    return unit_to_radec(cam @ rotation_matrix(los_ra, los_dec))


def los_at(los_ra: float, los_dec: float, t: np.ndarray | float) -> tuple[np.ndarray, float]:
    """Line of sight at time ``t`` seconds after the first frame: RA grows at the sidereal rate."""
    return (los_ra + SIDEREAL_RATE_DEG_S * np.asarray(t, dtype=float)) % 360.0, los_dec


def track(
    ra: float,
    dec: float,
    los_ra: float,
    los_dec: float,
    times: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Pixel positions of a fixed sky direction at the given times (seconds).

    The star moves along +x at about V_x (Eq. 2); y stays nearly constant.
    """
    times = np.asarray(times, dtype=float)
    xs = np.empty_like(times)
    ys = np.empty_like(times)
    for k, t in enumerate(times):
        ra_t, dec_t = los_at(los_ra, los_dec, t)
        xs[k], ys[k] = radec_to_pixel(ra, dec, float(ra_t), dec_t)
    return xs, ys
