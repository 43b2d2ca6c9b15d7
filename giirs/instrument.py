"""GIIRS instrument model: detector constants and the derived quantities of Section II.

All constants are those of Zhang et al. (2019), Section II-B, III-A and IV-A. The equations
implemented here are Eq. 2 (drift velocity), Eq. 3 (frame threshold N^s), Eq. 9 (trajectory
length) and Eq. 19 (star energy from magnitude).

Coordinates follow DESIGN.md section 1: a frame is indexed ``[x, y]`` with x (256 rows) along
right ascension, the drift direction, and y (330 columns) along declination.
"""

from __future__ import annotations

import math

import numpy as np

#: Detector size along x (rows, right ascension, drift direction), pixels.
N_X: int = 256
#: Detector size along y (columns, declination), pixels.
N_Y: int = 330
#: Frame shape ``(N_X, N_Y)``.
FRAME_SHAPE: tuple[int, int] = (N_X, N_Y)
#: Image centre Y0 = [128, 165] of Eq. 15, pixels.
CENTER_XY: tuple[float, float] = (128.0, 165.0)
#: Angular size of one pixel psi, radians (Section II-B).
PIXEL_ANGLE_RAD: float = 56e-6
#: Frame rate f, Hz.
FRAME_RATE_HZ: float = 3.0
#: Number of frames C in a star-sensing sequence.
N_FRAMES: int = 24
#: Standard deviation of the Gaussian PSF, pixels (Section IV-A).
PSF_SIGMA_PX: float = 0.3
#: Sidereal day zeta = 23 h 56 min 4 s (Eq. 2), seconds.
SIDEREAL_DAY_S: float = 86164.09
#: Side d of the d x d star spot (Fig. 3), pixels.
SPOT_SIZE_PX: float = 2.0
#: Reference energy beta_0 and magnitude M_0 of Eq. 19.
BETA0: float = 100.0
M0: float = 7.0
#: Pogson base used by the paper in Eq. 19.
POGSON_BASE: float = 2.51
#: Detector ADC depth (counts saturate at 2**bits - 1).
ADC_BITS: int = 12
SATURATION_COUNTS: int = 2**ADC_BITS - 1
#: Variance of the ADC's rounding to whole counts (uniform over one count), counts^2.
ROUNDING_VARIANCE: float = 1.0 / 12.0
#: Its standard deviation, 1 / sqrt(12) counts: the noise even a noiseless integer frame has.
ROUNDING_SIGMA: float = 1.0 / math.sqrt(12.0)
#: FY-4A sub-satellite longitude, degrees east.
FY4A_LONGITUDE_DEG: float = 104.7
#: Radius of the geostationary orbit, metres.
GEO_RADIUS_M: float = 42_164_000.0


def drift_velocity(dec_deg: float | np.ndarray = 0.0) -> float | np.ndarray:
    """Star drift speed on the detector along +x (Eq. 2).

    V_x = (2 pi / zeta) * (1 / psi) * cos(delta): the inertially fixed instrument line of sight
    of a geostationary satellite sweeps the sky at the sidereal rate.

    Parameters
    ----------
    dec_deg : float or array
        Declination delta of the line of sight, degrees.

    Returns
    -------
    float or array
        Drift velocity, pixels per second (about 1.302 px/s at delta = 0).
    """
    return (2.0 * math.pi / SIDEREAL_DAY_S) / PIXEL_ANGLE_RAD * np.cos(np.radians(dec_deg))


def drift_per_frame(dec_deg: float = 0.0, frame_rate_hz: float = FRAME_RATE_HZ) -> float:
    """Drift between two consecutive frames, pixels (V_x / f; about 0.434 px at delta = 0)."""
    return float(drift_velocity(dec_deg)) / frame_rate_hz


def frame_threshold_exact(
    dec_deg: float = 0.0,
    spot_size_px: float = SPOT_SIZE_PX,
    frame_rate_hz: float = FRAME_RATE_HZ,
) -> float:
    """Frames needed for the spot to move one spot diameter, N^s = d * f / V_x (Eq. 3).

    The paper writes Eq. 3 as d * V_x^-1 * f and evaluates it to about 4.6 at delta = 0.
    """
    return spot_size_px * frame_rate_hz / float(drift_velocity(dec_deg))


def frame_threshold(
    dec_deg: float = 0.0,
    spot_size_px: float = SPOT_SIZE_PX,
    frame_rate_hz: float = FRAME_RATE_HZ,
) -> int:
    """Integer frame threshold N^s used by the Eq. 4 noise mask.

    Rule: N^s = ceil(d * f / V_x) (Eq. 3 rounded up), so that any frame further than N^s frames
    from frame i has moved by more than one spot diameter d and cannot overlap the spot of
    frame i. At delta = 0 this gives ceil(4.61) = 5, the value the paper sets.
    """
    # (less a hair: a ratio that is an integer but for rounding stays that integer)
    return int(math.ceil(frame_threshold_exact(dec_deg, spot_size_px, frame_rate_hz) - 1e-9))


def min_frames_for_exclusion(n_s: int) -> int:
    """Smallest sequence length for which every frame has at least one Eq. 4 mask frame.

    Frame i needs some k with |k - i| > N^s; the worst case is the middle frame, which gives
    C >= 2 N^s + 2 (12 frames for N^s = 5).
    """
    return 2 * n_s + 2


def trajectory_length(
    dec_deg: float = 0.0,
    n_frames: int = N_FRAMES,
    frame_rate_hz: float = FRAME_RATE_HZ,
) -> float:
    """Length l of a star's track in one sequence, l = V_x * C / f (Eq. 9), pixels.

    About 10.4 px for 24 frames at 3 Hz and delta = 0.
    """
    return float(drift_velocity(dec_deg)) * n_frames / frame_rate_hz


def star_energy(magnitude: float | np.ndarray) -> float | np.ndarray:
    """Total energy beta of a star spot in one frame, counts (Eq. 19).

    beta = beta_0 * 2.51^-(M - M_0) with beta_0 = 100 counts at M_0 = 7.0.
    """
    return BETA0 * POGSON_BASE ** (-(np.asarray(magnitude, dtype=float) - M0))


def magnitude_from_energy(energy: float | np.ndarray) -> float | np.ndarray:
    """Inverse of :func:`star_energy`: magnitude M of a spot of total energy ``energy`` counts."""
    return M0 - np.log(np.asarray(energy, dtype=float) / BETA0) / math.log(POGSON_BASE)
