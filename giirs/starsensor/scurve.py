"""Pixel-frequency (S-curve) error of centroids and its calibration (chapter Section 2.5).

A centroid computed from pixels deviates from the true centre by an amount that repeats with
every pixel (the energy centre replaced by pixel geometry, Section 2.5.1): fill factors below
1 and charge saturation (2.38) shape it. The chapter models it by a sine (2.41),

    E(p) = A (sin(2 pi p + 2 pi B) - sin(2 pi B)),

with p the true position within the pixel, fits the amplitude A and phase B by least squares
(2.42), tabulates them over magnitudes and interpolates between them to correct centroids.

Here p = x - floor(x) is measured from the pixel centre (pixel centres at integers, DESIGN.md
section 1), so E(0) = 0 puts the zero at the pixel centre; a symmetric spot on a uniform pixel
gives B = 0 (or 1/2 with A negated).

Checked against the chapter: (2.42) is the Gauss-Newton step of (2.41), but its Jacobian drops
two terms. The derivatives are dE/dA = sin(2 pi p + 2 pi B) - sin(2 pi B) (the chapter omits
- sin(2 pi B)) and dE/dB = 2 pi A (cos(2 pi p + 2 pi B) - cos(2 pi B)) (it omits the factor A).
:func:`fit_sine` minimises the squared residual of (2.41) with those derivatives
(``scipy.optimize.least_squares``). Since E = A cos(2 pi B) sin(2 pi p) + A sin(2 pi B)
(cos(2 pi p) - 1) is linear in (A cos 2 pi B, A sin 2 pi B), the calibration table interpolates
those two coefficients, which interpolates the curves themselves.

A calibration is a small JSON file (DESIGN.md section 6): :meth:`ScurveCalibration.write`.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
from scipy.interpolate import RegularGridInterpolator
from scipy.optimize import fixed_point, least_squares

from giirs.outputs import write_text

__all__ = [
    "SineFit",
    "ScurveCalibration",
    "CalibrationError",
    "pixel_phase",
    "sine_error",
    "fit_sine",
]

_FORMAT = "giirs-scurve"
_VERSION = 1
_MODEL = "E = A (sin(2 pi p + 2 pi B) - sin(2 pi B)), p = x - floor(x) (chapter 2.41)"
#: Tolerance of the inversion x_true = x_meas - E(x_true), pixels.
CORRECTION_TOL_PX: float = 1e-12
#: Iterations of that inversion (it contracts by 2 pi |A| <= 0.9 per step).
CORRECTION_MAX_ITER: int = 500
#: Largest 2 pi |A| for which x + E(x) is monotonic, so that a measured centroid has one
#: true position (with a margin).
MAX_SLOPE: float = 0.9
#: What the position p of a calibration is measured from (:class:`ScurveCalibration`).
REFERENCES: tuple[str, ...] = ("true", "measured")


class CalibrationError(ValueError):
    """A calibration file or table that cannot be used; the message says why."""


def pixel_phase(x: np.ndarray | float) -> np.ndarray:
    """Position within the pixel, p = x - floor(x) in [0, 1), 0 at the pixel centre."""
    x = np.asarray(x, dtype=float)
    return x - np.floor(x)


def sine_error(p: np.ndarray | float, amplitude: np.ndarray | float,
               phase: np.ndarray | float) -> np.ndarray:
    """The pixel-frequency error (2.41) at positions ``p`` within the pixel, pixels.

    Parameters
    ----------
    p : float or ndarray
        Position within the pixel (any real: the model has period 1).
    amplitude, phase : float or ndarray
        A (pixels) and B (cycles; 2 pi B radians).
    """
    two_pi_b = 2 * np.pi * np.asarray(phase, dtype=float)
    return np.asarray(amplitude) * (np.sin(2 * np.pi * np.asarray(p) + two_pi_b)
                                    - np.sin(two_pi_b))


@dataclasses.dataclass(frozen=True)
class SineFit:
    """Least-squares estimate of (2.41).

    Attributes
    ----------
    amplitude : float
        A, pixels (signed: (A, B) and (-A, B + 1/2) are the same curve, and the one with B in
        [-1/4, 1/4) is kept).
    phase : float
        B, cycles.
    rms_error : float
        RMS of the errors fitted, pixels.
    rms_residual : float
        RMS after subtracting the fitted curve, pixels.
    n : int
        Points fitted.
    """

    amplitude: float
    phase: float
    rms_error: float
    rms_residual: float
    n: int

    @property
    def phase_rad(self) -> float:
        """2 pi B, radians."""
        return 2 * np.pi * self.phase

    @property
    def improvement(self) -> float:
        """1 - rms_residual / rms_error (the chapter's "improved by 34 %")."""
        return 1.0 - self.rms_residual / self.rms_error if self.rms_error > 0 else 0.0

    def __call__(self, p: np.ndarray | float) -> np.ndarray:
        return sine_error(p, self.amplitude, self.phase)


def fit_sine(p: np.ndarray, error: np.ndarray) -> SineFit:
    """Fit A and B of (2.41) to measured errors by least squares (2.42, corrected Jacobian).

    Parameters
    ----------
    p : ndarray, shape (n,)
        True positions within the pixel (:func:`pixel_phase`).
    error : ndarray, shape (n,)
        Centroid minus true position, pixels. NaNs are left out.

    Returns
    -------
    SineFit
    """
    p, error = np.asarray(p, float).ravel(), np.asarray(error, float).ravel()
    ok = np.isfinite(p) & np.isfinite(error)
    p, error = p[ok], error[ok]
    if p.size < 3:
        raise ValueError(f"fitting (2.41) needs at least 3 points, got {p.size}")
    w = 2 * np.pi * p

    def residual(theta: np.ndarray) -> np.ndarray:
        return sine_error(p, theta[0], theta[1]) - error

    def jacobian(theta: np.ndarray) -> np.ndarray:
        a, b = theta[0], 2 * np.pi * theta[1]
        return np.stack([np.sin(w + b) - np.sin(b),
                         2 * np.pi * a * (np.cos(w + b) - np.cos(b))], axis=-1)

    # start on the branch the data lean to: the sign of their projection on sin(2 pi p)
    a0 = np.sqrt(2.0) * float(np.sqrt(np.mean(error**2)))
    a0 = a0 if float(error @ np.sin(w)) >= 0 else -a0
    fit = least_squares(residual, np.array([a0, 0.0]), jac=jacobian, method="lm")
    a, b = float(fit.x[0]), float(fit.x[1]) % 1.0
    # (A, B) and (-A, B + 1/2) are one curve: take the B nearest 0
    if b >= 0.75:
        b -= 1.0
    elif b >= 0.25:
        a, b = -a, b - 0.5
    rms = float(np.sqrt(np.mean(error**2)))
    rms_res = float(np.sqrt(np.mean((error - sine_error(p, a, b)) ** 2)))
    return SineFit(a, b, rms, rms_res, int(p.size))


def _coefficients(fits: np.ndarray) -> np.ndarray:
    """(A cos 2 pi B, A sin 2 pi B) of an array of (A, B)."""
    a, b = fits[..., 0], 2 * np.pi * fits[..., 1]
    return np.stack([a * np.cos(b), a * np.sin(b)], axis=-1)


@dataclasses.dataclass(frozen=True)
class ScurveCalibration:
    """Sine-model (2.41) parameters over a grid of magnitudes and noise levels, per axis.

    Attributes
    ----------
    magnitudes : tuple of float
        Increasing magnitudes of the grid.
    noise_levels : tuple of float
        Increasing noise levels sigma_n (counts) of the grid; one value when the calibration
        does not depend on the noise.
    amplitude, phase : dict of str to ndarray
        Per axis (``"x"``, ``"y"``), arrays of shape (len(magnitudes), len(noise_levels)):
        A (pixels) and B (cycles).
    reference : {"true", "measured"}
        What p is: ``"true"``, the true position within the pixel, as in (2.41), so that a
        centroid is corrected by solving x = x_meas - E(x) (the error curve inverted);
        ``"measured"``, the measured centroid's own position within the pixel, so that the
        correction is x_meas - E(x_meas): the least-squares correction of noisy centroids,
        whose error curve is not invertible once noise pulls it (see ``giirs_scurve``).
    built_from : dict
        What the calibration was made from (inputs, seeds, date, software version).
    """

    magnitudes: tuple[float, ...]
    noise_levels: tuple[float, ...]
    amplitude: dict[str, np.ndarray]
    phase: dict[str, np.ndarray]
    reference: str = "true"
    built_from: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        shape = (len(self.magnitudes), len(self.noise_levels))
        for axes, name in ((self.magnitudes, "magnitudes"), (self.noise_levels, "noise_levels")):
            if len(axes) < 1 or not np.all(np.diff(axes) > 0) or not np.all(np.isfinite(axes)):
                raise CalibrationError(f"{name} must be finite and increasing, got {axes}")
        if self.reference not in REFERENCES:
            raise CalibrationError(f"reference must be one of {REFERENCES}, got "
                                   f"{self.reference!r}")
        if set(self.amplitude) != set(self.phase) or not self.amplitude:
            raise CalibrationError("amplitude and phase must be given for the same axes")
        amplitude, phase = {}, {}
        for axis in sorted(self.amplitude):
            try:
                a = np.asarray(self.amplitude[axis], float).reshape(shape)
                b = np.asarray(self.phase[axis], float).reshape(shape)
            except ValueError:
                raise CalibrationError(f"axis {axis}: amplitude and phase must have the grid's "
                                       f"shape {shape}") from None
            if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
                raise CalibrationError(f"axis {axis}: non-finite amplitude or phase")
            if self.reference == "true" and np.any(2 * np.pi * np.abs(a) > MAX_SLOPE):
                raise CalibrationError(
                    f"axis {axis}: amplitude up to {np.abs(a).max():.3f} px makes x + E(x) "
                    "non-monotonic (2 pi |A| must stay below 0.9); the sine model cannot be "
                    "inverted")
            amplitude[axis], phase[axis] = a, b
        object.__setattr__(self, "amplitude", amplitude)
        object.__setattr__(self, "phase", phase)

    @classmethod
    def from_fits(cls, magnitudes: tuple[float, ...], noise_levels: tuple[float, ...],
                  fits: dict[str, list[list[SineFit]]], *, reference: str = "true",
                  built_from: dict | None = None) -> ScurveCalibration:
        """From :class:`SineFit` objects ``fits[axis][i_magnitude][i_noise]``."""
        amplitude = {k: np.array([[f.amplitude for f in row] for row in v])
                     for k, v in fits.items()}
        phase = {k: np.array([[f.phase for f in row] for row in v]) for k, v in fits.items()}
        return cls(tuple(map(float, magnitudes)), tuple(map(float, noise_levels)), amplitude,
                   phase, reference, dict(built_from or {}))

    def parameters(self, axis: str, magnitude: np.ndarray | float,
                   noise: np.ndarray | float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """A and B interpolated at magnitudes (and noise levels), clamped to the grid.

        Interpolates (A cos 2 pi B, A sin 2 pi B) linearly (bilinearly on a 2-D grid).
        """
        if axis not in self.amplitude:
            raise KeyError(f"no calibration for axis {axis!r} (have {sorted(self.amplitude)})")
        coef = _coefficients(np.stack([self.amplitude[axis], self.phase[axis]], axis=-1))
        m = np.clip(np.asarray(magnitude, float), self.magnitudes[0], self.magnitudes[-1])
        s = np.clip(np.asarray(self.noise_levels[0] if noise is None else noise, float),
                    self.noise_levels[0], self.noise_levels[-1])
        m, s = np.broadcast_arrays(m, s)
        grid, points = [], []
        if len(self.magnitudes) > 1:
            grid.append(np.asarray(self.magnitudes))
            points.append(m)
        if len(self.noise_levels) > 1:
            grid.append(np.asarray(self.noise_levels))
            points.append(s)
        values = coef.reshape([len(g) for g in grid] + [2]) if grid else coef.reshape(2)
        if grid:
            pts = np.stack(points, axis=-1).reshape(-1, len(grid))
            pq = RegularGridInterpolator(tuple(grid), values)(pts).reshape(m.shape + (2,))
        else:
            pq = np.broadcast_to(values, m.shape + (2,))
        return np.hypot(pq[..., 0], pq[..., 1]), np.arctan2(pq[..., 1], pq[..., 0]) / (2 * np.pi)

    def error(self, x: np.ndarray | float, axis: str, magnitude: np.ndarray | float,
              noise: np.ndarray | float | None = None) -> np.ndarray:
        """Predicted centroid error E at positions ``x`` (true or measured: ``reference``)."""
        a, b = self.parameters(axis, magnitude, noise)
        return sine_error(pixel_phase(x), a, b)

    def correct(self, measured: np.ndarray | float, axis: str, magnitude: np.ndarray | float,
                noise: np.ndarray | float | None = None) -> np.ndarray:
        """Centroids with the S-curve removed.

        With ``reference == "true"`` solves x = measured - E(x) (2.41 inverted, fixed-point
        iteration contracting by 2 pi |A| < 0.9); with ``"measured"`` returns
        measured - E(measured).

        Parameters
        ----------
        measured : float or ndarray
            Centroids along ``axis``, pixels (NaN stays NaN).
        axis : {"x", "y"}
        magnitude : float or ndarray
            Magnitude of each star (broadcast against ``measured``).
        noise : float or ndarray, optional
            Noise level of each measurement (for a calibration over noise levels).

        Returns
        -------
        ndarray
            Corrected positions, pixels.
        """
        a, b = self.parameters(axis, magnitude, noise)
        x, a, b = np.broadcast_arrays(np.asarray(measured, dtype=float), a, b)
        if self.reference == "measured":
            return x - sine_error(pixel_phase(x), a, b)
        ok = np.isfinite(x)
        out = np.full(x.shape, np.nan)
        if not ok.any():
            return out
        xm, aa, bb = x[ok], a[ok], b[ok]
        out[ok] = fixed_point(lambda t: xm - sine_error(t, aa, bb), xm,
                              xtol=CORRECTION_TOL_PX, maxiter=CORRECTION_MAX_ITER)
        return out

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (format ``giirs-scurve``, version 1)."""
        return {
            "format": _FORMAT,
            "version": _VERSION,
            "model": _MODEL,
            "reference": self.reference,
            "magnitudes": list(self.magnitudes),
            "noise_levels": list(self.noise_levels),
            "axes": {k: {"amplitude_px": self.amplitude[k].tolist(),
                         "phase_cycles": self.phase[k].tolist()} for k in sorted(self.amplitude)},
            "built_from": self.built_from,
        }

    @classmethod
    def from_dict(cls, data: Any, where: str = "<calibration>") -> ScurveCalibration:
        """Validate and build from :meth:`to_dict` output; CalibrationError naming ``where``."""
        if not isinstance(data, dict) or data.get("format") != _FORMAT:
            raise CalibrationError(f"{where}: not a giirs S-curve calibration")
        if not isinstance(data.get("version"), int) or data["version"] > _VERSION:
            raise CalibrationError(f"{where}: unsupported version {data.get('version')!r}")
        try:
            axes = data["axes"]
            if not isinstance(axes, dict) or not set(axes) <= {"x", "y"}:
                raise CalibrationError(f"{where}: axes must be 'x' and/or 'y'")
            return cls(
                tuple(float(v) for v in data["magnitudes"]),
                tuple(float(v) for v in data["noise_levels"]),
                {k: np.asarray(v["amplitude_px"], dtype=float) for k, v in axes.items()},
                {k: np.asarray(v["phase_cycles"], dtype=float) for k, v in axes.items()},
                str(data.get("reference", "true")),
                dict(data.get("built_from") or {}),
            )
        except CalibrationError as exc:
            raise CalibrationError(f"{where}: {exc}") from None
        except (KeyError, TypeError, ValueError) as exc:
            raise CalibrationError(f"{where}: malformed calibration ({exc!r})") from exc

    def write(self, path: str | os.PathLike[str]) -> Path:
        """Write the JSON file atomically (``giirs.outputs``)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        return write_text(path, json.dumps(self.to_dict(), indent=1, allow_nan=False) + "\n")

    @classmethod
    def read(cls, path: str | os.PathLike[str]) -> ScurveCalibration:
        """Read a calibration written by :meth:`write`."""
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CalibrationError(f"{path}: unreadable calibration ({exc})") from exc
        return cls.from_dict(data, str(path))
