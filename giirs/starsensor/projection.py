"""The imaging model of a star sensor (chapter Section 2.3.1, Eq. 2.13-2.20).

A star of right ascension alpha and declination delta has the celestial direction
v = (cos a cos d, sin a cos d, sin d) (2.15). The attitude (alpha_0, delta_0, phi_0) gives the
rotation M from the sensor frame to the celestial frame (2.13); the star's sensor-frame vector is
s = M^T v (2.15), and the perspective projection (2.16-2.17) puts it at

    X = u_0 + f s_x / s_z,   Y = v_0 + f s_y / s_z          (f in pixels),

after which the lens moves it by the radial and tangential distortion (2.18-2.20).

Checked against the chapter:

* (2.13): the product of the three rotations is right, but two of the nine entries written out
  beneath it are not: c_1 = cos(delta_0) sin(phi_0) and c_2 = cos(delta_0) cos(phi_0) (the chapter
  prints cos(alpha_0) for cos(delta_0)). :func:`attitude_matrix` computes the product.
* M's third column is minus the boresight, not the boresight the text's "boresight as z axis"
  promises, so a star in front of the sensor has s_z < 0 (the boresight itself s = (0, 0, -1)).
  (2.16) then still puts the boresight on the principal point, and the image it gives is the
  sky as seen (not mirrored) with X to the right and Y up. We keep the chapter's M and (2.16)
  and take s_z < 0 as "in front". In sky terms: at roll 0, X grows towards the east and Y
  towards the south; with roll phi_0, X runs along the longitude and -Y along the latitude of
  astropy's ``SkyOffsetFrame(origin=boresight, rotation=phi_0)``.
* (2.14) is a box in (alpha, delta) that is slightly too narrow in alpha away from the equator
  (the circle's widest point lies poleward of delta_0) and breaks down at the poles; the field's
  stars come from the catalogue's cone search instead (:mod:`giirs.starsensor.scene`), with the
  exact half-diagonal angle of the detector (not R = 6 sqrt(2) deg, which is 0.03 deg too large
  for the 12 x 12 deg field).
* (2.19) is the Brown-Conrady model of Weng et al. (1992) as they give it; coefficients are in
  pixel units because (2.20) measures x_bar, y_bar and r in pixels from the principal point.

Pixel positions follow the project's convention (DESIGN.md section 1): pixel (i, j) of an
image array ``image[i, j]`` has its centre at (X = i, Y = j). The chapter's pixel (m, n) covers
[m, m + 1) (2.24), so its principal point (512, 512) of Table 2.3, the centre of the 1024 x 1024
array, is our (511.5, 511.5).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import fixed_point

from giirs.projection import radec_to_unit, unit_to_radec

__all__ = [
    "Attitude",
    "FIG_2_11_ATTITUDE",
    "Distortion",
    "StarSensor",
    "TABLE_2_3",
    "SECTION_2_5_3",
    "SENSOR_PRESETS",
    "attitude_matrix",
    "sensor_vectors",
    "project",
    "distort",
    "undistort",
    "radec_to_image",
    "image_to_radec",
]

#: Relative tolerance of the fixed-point inversion of the distortion (2.19), pixels.
UNDISTORT_TOL_PX: float = 1e-10
#: Iterations allowed for it (a distortion that needs more is not a lens's).
UNDISTORT_MAX_ITER: int = 200


def _rz(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rx(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def attitude_matrix(ra0: float, dec0: float, roll0: float) -> np.ndarray:
    """Rotation M from the sensor frame to the celestial frame (2.13).

    M = R_z(alpha_0 - pi/2) R_x(delta_0 + pi/2) R_z(phi_0), the product as the chapter writes it;
    its entries c_1, c_2 are cos(delta_0) sin(phi_0) and cos(delta_0) cos(phi_0) (misprinted in
    the chapter with cos(alpha_0)). Orthonormal with determinant +1; M^T is its inverse.

    Parameters
    ----------
    ra0, dec0, roll0 : float
        Boresight right ascension alpha_0, declination delta_0 and roll phi_0, degrees.

    Returns
    -------
    ndarray, shape (3, 3)
    """
    a, d, r = np.radians([ra0, dec0, roll0])
    return _rz(a - np.pi / 2) @ _rx(d + np.pi / 2) @ _rz(r)


@dataclasses.dataclass(frozen=True)
class Attitude:
    """Attitude (alpha_0, delta_0, phi_0) of a star sensor, degrees.

    Attributes
    ----------
    ra, dec : float
        Boresight right ascension and declination, degrees.
    roll : float
        Roll phi_0 about the boresight, degrees (0: image X towards the east).
    """

    ra: float
    dec: float
    roll: float = 0.0

    def __post_init__(self) -> None:
        values = (self.ra, self.dec, self.roll)
        if not all(np.isfinite(values)):
            raise ValueError(f"attitude angles must be finite, got {values}")
        if not -90.0 <= self.dec <= 90.0:
            raise ValueError(f"declination must be in [-90, 90] deg, got {self.dec}")

    def matrix(self) -> np.ndarray:
        """M of (2.13)."""
        return attitude_matrix(self.ra, self.dec, self.roll)


#: The attitude of the chapter's Fig. 2.11 star image, degrees.
FIG_2_11_ATTITUDE = Attitude(249.2104, -12.0386, 13.3845)


@dataclasses.dataclass(frozen=True)
class Distortion:
    """Radial (q_1..q_3) and tangential (p_1..p_3) distortion coefficients of (2.19).

    Units follow (2.20), where x_bar, y_bar and r are pixels: q_1 px^-2, q_2 px^-4,
    q_3 px^-6, p_1 and p_2 px^-1, p_3 px^-2. All zero: the linear model (2.17).
    """

    q1: float = 0.0
    q2: float = 0.0
    q3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    p3: float = 0.0

    @property
    def is_zero(self) -> bool:
        """No distortion at all (the linear model)."""
        return not any(dataclasses.astuple(self))

    def offsets(self, xbar: np.ndarray, ybar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dx, dy) of (2.19) at ideal positions x_bar, y_bar (pixels from the principal point)."""
        r2 = xbar * xbar + ybar * ybar
        radial = self.q1 * r2 + self.q2 * r2**2 + self.q3 * r2**3
        tangential = 1.0 + self.p3 * r2
        dx = xbar * radial + (self.p1 * (r2 + 2 * xbar * xbar) + 2 * self.p2 * xbar * ybar) \
            * tangential
        dy = ybar * radial + (self.p2 * (r2 + 2 * ybar * ybar) + 2 * self.p1 * xbar * ybar) \
            * tangential
        return dx, dy


@dataclasses.dataclass(frozen=True)
class StarSensor:
    """Intrinsic parameters of a star sensor (2.17-2.20) and its image.

    Attributes
    ----------
    shape : (int, int)
        Pixels along X and Y (the image array's shape).
    pixel_size_mm : float
        Pixel pitch, millimetres (square pixels).
    focal_length_mm : float
        Focal length f, millimetres.
    principal_point : (float, float)
        (u_0, v_0), pixels in the project's convention (pixel centres at integers).
    distortion : Distortion
        Lens distortion (2.19); zero by default.
    psf_sigma_px : float
        Standard deviation of the Gaussian PSF (2.21), pixels (the chapter's "radius of PSF").
    limiting_magnitude : float
        Faintest magnitude imaged ("maximum magnitude sensitized").
    name : str
    """

    shape: tuple[int, int] = (1024, 1024)
    pixel_size_mm: float = 0.012
    focal_length_mm: float = 58.4536
    principal_point: tuple[float, float] = (511.5, 511.5)
    distortion: Distortion = Distortion()
    psf_sigma_px: float = 1.0
    limiting_magnitude: float = 6.0
    name: str = "table2.3"

    def __post_init__(self) -> None:
        if len(self.shape) != 2 or min(self.shape) < 1:
            raise ValueError(f"shape must be two positive sizes, got {self.shape}")
        for key in ("pixel_size_mm", "focal_length_mm", "psf_sigma_px"):
            value = getattr(self, key)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{key} must be positive and finite, got {value}")

    @property
    def focal_px(self) -> float:
        """Focal length in pixels, f / pixel pitch."""
        return self.focal_length_mm / self.pixel_size_mm

    @property
    def fov_deg(self) -> tuple[float, float]:
        """Full field of view along X and Y, degrees (edge to edge through the principal point)."""
        u0, v0 = self.principal_point
        out = []
        for n, c in ((self.shape[0], u0), (self.shape[1], v0)):
            lo, hi = -0.5 - c, n - 0.5 - c
            out.append(float(np.degrees(np.arctan(hi / self.focal_px)
                                        - np.arctan(lo / self.focal_px))))
        return out[0], out[1]

    @property
    def field_radius_deg(self) -> float:
        """Angle from the boresight to the farthest detector corner, degrees (R of 2.14)."""
        u0, v0 = self.principal_point
        corners = [(x - u0, y - v0) for x in (-0.5, self.shape[0] - 0.5)
                   for y in (-0.5, self.shape[1] - 0.5)]
        far = max(np.hypot(*c) for c in corners)
        return float(np.degrees(np.arctan(far / self.focal_px)))

    def replace(self, **changes: object) -> StarSensor:
        return dataclasses.replace(self, **changes)


#: Table 2.3: 1024 x 1024 pixels of 12 um, f = 58.4536 mm (a 12 x 12 deg field), PSF radius
#: 1 px, magnitudes to 6 Mv.
TABLE_2_3 = StarSensor()
#: Section 2.5.3's sensor: 1024 x 1024 pixels of 15 um, f = 73.03 mm (also 12 x 12 deg).
SECTION_2_5_3 = StarSensor(pixel_size_mm=0.015, focal_length_mm=73.03, name="section2.5.3")
#: Sensors by name (``giirs simulate --star-sensor ... --sensor NAME``).
SENSOR_PRESETS: dict[str, StarSensor] = {s.name: s for s in (TABLE_2_3, SECTION_2_5_3)}


def sensor_vectors(unit: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """Sensor-frame vectors s = M^T v of celestial unit vectors ``unit`` (..., 3) (2.15)."""
    return np.asarray(unit, dtype=float) @ matrix


def project(sensor_vec: np.ndarray, sensor: StarSensor) -> tuple[np.ndarray, np.ndarray]:
    """Ideal (distortion-free) image positions of sensor-frame vectors (2.16-2.17).

    Parameters
    ----------
    sensor_vec : ndarray, shape (..., 3)
        s = M^T v.
    sensor : StarSensor

    Returns
    -------
    X, Y : ndarray
        Pixels; NaN for directions not in front of the sensor (s_z >= 0).
    """
    s = np.asarray(sensor_vec, dtype=float)
    front = s[..., 2] < 0
    z = np.where(front, s[..., 2], -1.0)
    f = sensor.focal_px
    u0, v0 = sensor.principal_point
    x = u0 + f * s[..., 0] / z
    y = v0 + f * s[..., 1] / z
    return np.where(front, x, np.nan), np.where(front, y, np.nan)


def distort(x: np.ndarray, y: np.ndarray, sensor: StarSensor) -> tuple[np.ndarray, np.ndarray]:
    """Actual positions X' = X + dx, Y' = Y + dy of ideal ones (2.18-2.20), pixels."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if sensor.distortion.is_zero:
        return x, y
    u0, v0 = sensor.principal_point
    dx, dy = sensor.distortion.offsets(x - u0, y - v0)
    return x + dx, y + dy


def undistort(x: np.ndarray, y: np.ndarray, sensor: StarSensor) -> tuple[np.ndarray, np.ndarray]:
    """Ideal positions of measured ones: the inverse of :func:`distort`.

    Solves X = X' - dx(X, Y) (and likewise Y) by fixed-point iteration
    (``scipy.optimize.fixed_point``), which converges wherever the distortion's slope is below 1.
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if sensor.distortion.is_zero:
        return x, y
    u0, v0 = sensor.principal_point
    shape = np.broadcast(x, y).shape
    target = np.stack(np.broadcast_arrays(x - u0, y - v0)).reshape(2, -1)

    def step(p: np.ndarray) -> np.ndarray:
        dx, dy = sensor.distortion.offsets(p[0], p[1])
        return target - np.stack([dx, dy])

    ideal = fixed_point(step, target, xtol=UNDISTORT_TOL_PX, maxiter=UNDISTORT_MAX_ITER)
    return (ideal[0] + u0).reshape(shape), (ideal[1] + v0).reshape(shape)


def radec_to_image(
    ra: np.ndarray | float,
    dec: np.ndarray | float,
    attitude: Attitude,
    sensor: StarSensor,
    *,
    distorted: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Image positions of sky directions (2.15-2.20).

    Parameters
    ----------
    ra, dec : float or ndarray
        Directions, degrees (in the frame of the attitude).
    attitude : Attitude
    sensor : StarSensor
    distorted : bool
        Apply the sensor's distortion (2.18-2.20).

    Returns
    -------
    X, Y : ndarray
        Pixels; NaN behind the sensor. Positions off the detector are returned as they are.
    """
    s = sensor_vectors(radec_to_unit(ra, dec), attitude.matrix())
    x, y = project(s, sensor)
    return distort(x, y, sensor) if distorted else (x, y)


def image_to_radec(
    x: np.ndarray | float,
    y: np.ndarray | float,
    attitude: Attitude,
    sensor: StarSensor,
    *,
    distorted: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Sky directions (degrees) seen at image positions: the inverse of :func:`radec_to_image`."""
    x, y = (undistort(x, y, sensor) if distorted
            else (np.asarray(x, dtype=float), np.asarray(y, dtype=float)))
    u0, v0 = sensor.principal_point
    f = sensor.focal_px
    # s_z < 0 in front (the chapter's M): s = -(xi, eta, 1) / norm with xi = (X - u0) / f
    xi, eta = (x - u0) / f, (y - v0) / f
    s = -np.stack(np.broadcast_arrays(xi, eta, np.ones_like(xi)), axis=-1)
    s /= np.linalg.norm(s, axis=-1, keepdims=True)
    return unit_to_radec(s @ attitude.matrix().T)
