"""Cramer-Rao bound of a star's track for any simulated PSF family, known or of unknown width.

:func:`giirs.evaluate.trajectory_crlb` bounds the track for the Gaussian PSF that the fit
assumes. The PSF-mismatch table (:mod:`giirs.reproduce.psf_mismatch`) compares the methods with
the bound of the PSF the data really have, which may be elliptical, Moffat or Airy. The model is
the one of ``trajectory_crlb``: pixel p of frame i has mean mu = B_p + E_i P_p(x_i, y_i) with a
straight track x_i = x0 + vx (t_i - t_ref), y_i = y0 + vy (t_i - t_ref), the pixel fractions P
of the true PSF smeared over the exposure (:func:`giirs.simulate.psf_render.psf_stamps`),
known energies E_i, each pixel's fixed noise B_p unknown, white noise of variance
sigma_n^2 + 1/12 (rounding). The derivatives of P with respect to the centre (and to the PSF's
scale) are central differences of the rendering, exact to ~1e-7 relative.

Two bounds:

* ``width="known"``: the PSF is given (the physical limit of the issue's goals);
* ``width="free"``: the PSF's overall scale s (every length times s, e.g. a focus change) is a
  nuisance parameter fitted with the track: the bound of a pipeline that must learn the width
  from the sequence (issue 11, item 4).

The Fisher matrix is proportional to 1 / variance, so :func:`unit_information` is computed once
per track and PSF and :func:`position_bounds` scales it to each noise level.
"""

from __future__ import annotations

import numpy as np

from giirs import instrument
from giirs.evaluate import frame_sigmas
from giirs.geometry import pixel_index
from giirs.result import track_positions
from giirs.simulate.psf_families import PsfFamily
from giirs.simulate.psf_render import psf_stamps

__all__ = ["CENTRE_STEP_PX", "SCALE_STEP", "unit_information", "position_bounds"]

#: Step of the central differences in the centre, pixels (truncation ~ h^2 |P'''| / 6 ~ 1e-7
#: of P', rounding ~ 1e-16 / h).
CENTRE_STEP_PX = 1e-3
#: Relative step of the central difference in the PSF's scale.
SCALE_STEP = 1e-3
#: The stamps reach the PSF's reach plus this margin, pixels (and at least 4 px).
MARGIN_PX = 1


def _on_grid(family: PsfFamily, x: np.ndarray, y: np.ndarray, smear: np.ndarray,
             r0: int, c0: int, shape: tuple[int, int], half_width: int) -> np.ndarray:
    """(C, rows, cols) pixel fractions of the spot in each frame on one fixed pixel grid."""
    i0, j0, stamps = psf_stamps(family, x, y, smear, half_width)
    out = np.zeros((x.size, *shape))
    for k in range(x.size):
        a, b = int(i0[k]) - r0, int(j0[k]) - c0
        out[k, a: a + stamps.shape[1], b: b + stamps.shape[2]] = stamps[k]
    return out


def unit_information(family: PsfFamily, x0: float, y0: float, times: np.ndarray,
                     energy: float | np.ndarray, *, vx: float | None = None, vy: float = 0.0,
                     t_ref: float | None = None,
                     exposure: float = 1.0 / instrument.FRAME_RATE_HZ) -> np.ndarray:
    """Fisher information of (x0, vx, y0, vy, log s) at unit noise variance.

    Parameters
    ----------
    family : PsfFamily
        The true PSF.
    x0, y0 : float
        Position at ``t_ref``, pixels.
    times : ndarray, shape (C,)
        Mid-exposure frame times, seconds.
    energy : float or ndarray of shape (C,)
        Spot energy per frame, counts.
    vx, vy : float
        Drift, px/s (default V_x at the equator, 0).
    t_ref : float, optional
        Default: the mean frame time.
    exposure : float
        Exposure time, seconds (the smear is vx * exposure).

    Returns
    -------
    ndarray, shape (5, 5)
        With each pixel's fixed noise unknown (profiled out) and the energies known.
    """
    times = np.asarray(times, dtype=float)
    vx = float(instrument.drift_velocity(0.0)) if vx is None else float(vx)
    t_ref = float(np.mean(times)) if t_ref is None else float(t_ref)
    tt = times - t_ref
    energy = np.broadcast_to(np.asarray(energy, dtype=float), times.shape)
    x, y = track_positions(x0, vx, y0, vy, t_ref, times)
    smear = np.full(times.shape, vx * exposure)
    half_width = max(4, int(np.ceil(family.reach_px)) + MARGIN_PX)
    reach = half_width + int(np.ceil(abs(vx * exposure) / 2.0)) + 1
    r0, c0 = pixel_index(float(x.min())) - reach, pixel_index(float(y.min())) - reach
    shape = (pixel_index(float(x.max())) + reach + 1 - r0,
             pixel_index(float(y.max())) + reach + 1 - c0)

    def grid(fam: PsfFamily, dx: float = 0.0, dy: float = 0.0) -> np.ndarray:
        return _on_grid(fam, x + dx, y + dy, smear, r0, c0, shape, half_width)

    h, d = CENTRE_STEP_PX, SCALE_STEP
    e = energy[:, None, None]
    dmu_dx = e * (grid(family, dx=h) - grid(family, dx=-h)) / (2 * h)
    dmu_dy = e * (grid(family, dy=h) - grid(family, dy=-h)) / (2 * h)
    dmu_ds = e * (grid(family.scaled(1 + d)) - grid(family.scaled(1 - d))) / (2 * d)
    t3 = tt[:, None, None]
    g = np.stack([dmu_dx, t3 * dmu_dx, dmu_dy, t3 * dmu_dy, dmu_ds]).reshape(5, times.size, -1)
    # Schur complement of the per-pixel fixed noise: centre each pixel's gradient in time.
    g = g - g.mean(axis=1, keepdims=True)
    g = g.reshape(5, -1)
    return g @ g.T


def position_bounds(information: np.ndarray, times: np.ndarray, noise_sigma: float, *,
                    t_ref: float | None = None, width: str = "known", quantized: bool = True
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Lower bounds of the standard deviation of x and y at each frame.

    Parameters
    ----------
    information : ndarray, shape (5, 5)
        :func:`unit_information` of the track and PSF.
    times : ndarray, shape (C,)
        Frame times, seconds (those of the information).
    noise_sigma : float
        White noise sigma_n, counts.
    t_ref : float, optional
        As given to :func:`unit_information` (default the mean frame time).
    width : {"known", "free"}
        PSF known, or its scale a nuisance parameter.
    quantized : bool
        Add the 1/12 count^2 of rounding to the variance.

    Returns
    -------
    sx, sy : ndarray, shape (C,)
    """
    if width not in ("known", "free"):
        raise ValueError(f"width must be 'known' or 'free', got {width!r}")
    times = np.asarray(times, dtype=float)
    var = noise_sigma**2 + (instrument.ROUNDING_VARIANCE if quantized else 0.0)
    if var <= 0:
        return np.zeros(times.shape), np.zeros(times.shape)
    n = 4 if width == "known" else 5
    cov = np.linalg.inv(information[:n, :n] / var)[:4, :4]
    tt = times - (float(np.mean(times)) if t_ref is None else float(t_ref))
    return frame_sigmas(cov, tt)
