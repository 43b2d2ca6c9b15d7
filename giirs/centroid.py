"""Per-frame centre of mass in the 3 x 3 star region Phi_i (Section III-D, Eq. 12).

Positions are pixels in the ``[x, y]`` convention of DESIGN.md section 1: pixel (i, j) has its
centre at (x = i, y = j).
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.special import ndtr

from giirs.geometry import pixel_index

__all__ = ["PHI_HALF_PX", "SEARCH_PX", "center_of_mass", "track_com", "com_phase_bias",
           "correct_com_phase"]

#: Half-size of the paper's 3 x 3 star region Phi_i (Eq. 12), pixels.
PHI_HALF_PX = 1
#: Phi_i is centred on the brightest pixel within this many pixels of the predicted one, so
#: that a prediction off by a fraction of a pixel does not cut the spot.
SEARCH_PX = 1


def center_of_mass(
    frame: np.ndarray, x: float, y: float, *, half: int = PHI_HALF_PX, search: int = SEARCH_PX
) -> tuple[float, float, float]:
    """Centre of mass of the (2 half + 1)^2 region around the brightest pixel near (x, y) (Eq. 12).

    Parameters
    ----------
    frame : ndarray, shape (N_x, N_y)
        One denoised frame (Eq. 5), counts.
    x, y : float
        Expected star position, pixels.
    half : int
        Half-size of the region Phi_i; 1 gives the paper's 3 x 3.
    search : int
        The region is centred on the brightest pixel within +-``search`` pixels of
        the pixel of (x, y), so that a prediction off by a fraction of a pixel does not cut
        the spot.

    Returns
    -------
    x_com, y_com, flux : float
        Centre of mass (NaN when the region holds no positive energy or lies outside the frame)
        and the summed counts in the region.
    """
    n_x, n_y = frame.shape
    i, j = pixel_index(x), pixel_index(y)
    a0, a1 = max(i - search, 0), min(i + search + 1, n_x)
    b0, b1 = max(j - search, 0), min(j + search + 1, n_y)
    if a0 >= a1 or b0 >= b1:
        return np.nan, np.nan, 0.0
    window = frame[a0:a1, b0:b1]
    di, dj = np.unravel_index(int(np.argmax(window)), window.shape)
    ci, cj = a0 + di, b0 + dj
    r0, r1 = max(ci - half, 0), min(ci + half + 1, n_x)
    c0, c1 = max(cj - half, 0), min(cj + half + 1, n_y)
    region = frame[r0:r1, c0:c1].astype(np.float64)
    flux = float(region.sum())
    if flux <= 0:
        return np.nan, np.nan, flux
    xs = np.arange(r0, r1, dtype=np.float64)
    ys = np.arange(c0, c1, dtype=np.float64)
    return float(region.sum(axis=1) @ xs / flux), float(region.sum(axis=0) @ ys / flux), flux


def track_com(
    frames: np.ndarray, x_pred: np.ndarray, y_pred: np.ndarray, *, half: int = PHI_HALF_PX,
    search: int = SEARCH_PX,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 12 in every frame at the predicted track positions (vectorised :func:`center_of_mass`).

    Parameters
    ----------
    frames : ndarray, shape (C, N_x, N_y)
        Denoised frames (Eq. 5).
    x_pred, y_pred : ndarray, shape (C,)
        Predicted star position in each frame, pixels (NaN: no prediction).

    Returns
    -------
    x_com, y_com, flux : ndarray, shape (C,)
        As :func:`center_of_mass` for each frame; NaN position (and zero flux) where the region
        holds no positive energy or lies outside the frame.
    """
    n, n_x, n_y = frames.shape
    pad = half + search
    padded = np.zeros((n, n_x + 2 * pad, n_y + 2 * pad), dtype=frames.dtype)  # np.pad costs more
    padded[:, pad : pad + n_x, pad : pad + n_y] = frames
    x_pred = np.asarray(x_pred, dtype=float)
    y_pred = np.asarray(y_pred, dtype=float)
    known = np.isfinite(x_pred) & np.isfinite(y_pred)
    # np.where, np.minimum/maximum rather than nan_to_num and clip: their Python-level checks
    # cost more than the arithmetic on 24 values. Frames without a prediction take pixel 0
    # and are masked out by ``known``.
    i = pixel_index(np.where(known, x_pred, 0.0))
    j = pixel_index(np.where(known, y_pred, 0.0))
    inside = known & (i >= -search) & (i < n_x + search) & (j >= -search) & (j < n_y + search)
    i = np.minimum(np.maximum(i, -search), n_x - 1 + search) + pad
    j = np.minimum(np.maximum(j, -search), n_y - 1 + search) + pad
    k = np.arange(n)[:, None, None]
    s = np.arange(-search, search + 1)
    wi = i[:, None, None] + s[None, :, None]
    wj = j[:, None, None] + s[None, None, :]
    window = np.where((wi >= pad) & (wi < pad + n_x) & (wj >= pad) & (wj < pad + n_y),
                      padded[k, wi, wj], -np.inf)  # search inside the frame only
    best = window.reshape(n, -1).argmax(axis=1)
    ci = i + s[best // s.size]
    cj = j + s[best % s.size]
    h = np.arange(-half, half + 1)
    region = padded[k, ci[:, None, None] + h[None, :, None], cj[:, None, None] + h[None, None, :]]
    region = region.astype(np.float64)
    flux = region.sum(axis=(1, 2))
    ok = inside & (flux > 0)
    safe = np.where(ok, flux, 1.0)
    x = (ci - pad + (region.sum(axis=2) @ h) / safe)
    y = (cj - pad + (region.sum(axis=1) @ h) / safe)
    flux = np.where(inside, flux, 0.0)
    return np.where(ok, x, np.nan), np.where(ok, y, np.nan), flux


@functools.lru_cache(maxsize=16)
def com_phase_bias(sigma: float, half: int = PHI_HALF_PX, samples: int = 2001
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The centre of mass of a pixel-integrated Gaussian against its true sub-pixel phase.

    A spot at phase d in [-0.5, 0.5] about a pixel centre puts the fractions
    F_j = Phi((j + 1/2 - d) / sigma) - Phi((j - 1/2 - d) / sigma) into pixels j = -half..half,
    and Eq. 12 measures sum j F_j / sum F_j: an S-shaped curve through 0 and +-0.5 (the
    pixel-phase, or pixel-frequency, error of the centre of mass). For sigma = 0.3 px it is
    0.196 px at d = 0.25.

    Parameters
    ----------
    sigma : float
        Gaussian standard deviation, pixels.
    half : int
        Half-size of the centre-of-mass window (1: the paper's 3 x 3).
    samples : int
        Points of the table.

    Returns
    -------
    phase, measured : ndarray, shape (samples,)
        True phases and the centres of mass they give, both increasing.
    """
    phase = np.linspace(-0.5, 0.5, samples)
    j = np.arange(-half, half + 1)[None, :]
    fractions = ndtr((j + 0.5 - phase[:, None]) / sigma) - ndtr((j - 0.5 - phase[:, None]) / sigma)
    measured = (fractions * j).sum(axis=1) / fractions.sum(axis=1)
    return phase, measured


def correct_com_phase(position: np.ndarray | float, sigma: float, half: int = PHI_HALF_PX
                      ) -> np.ndarray:
    """Undo the pixel-phase error of noise-free centres of mass (inverse of :func:`com_phase_bias`).

    Exact for a noise-free, unsmeared pixel-integrated Gaussian; with noise, the clipped noise of
    Eq. 5 pulls the centre of mass towards the pixel centre and the correction falls short
    (on the simulator's tracks it leaves 0.001-0.02 px of the 0.04-0.06 px error of an
    M 4-6 star's y at sigma_n 2-6). The PSF fit uses it for its seed along y, where the
    track keeps one phase.

    Parameters
    ----------
    position : float or ndarray
        Measured centre(s) of mass along one axis, pixels.
    sigma : float
        PSF standard deviation, pixels.
    half : int
        Half-size of the window the centres were measured in.

    Returns
    -------
    ndarray
        Corrected positions, pixels.
    """
    position = np.asarray(position, dtype=float)
    base = pixel_index(position)
    phase, measured = com_phase_bias(float(sigma), int(half))
    return base + np.interp(position - base, measured, phase)
