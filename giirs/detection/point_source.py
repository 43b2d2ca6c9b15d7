"""Point source or stray light? The checks that keep stray-light structures out of the tracks.

Under strong stray light (a glow saturating part of the frame, saturated ghosts that move
and grow; :mod:`giirs.simulate.glare`) the co-moving stack finds peaks that pass the stack
detector's first tests: the edges of ghosts and of the saturated glow change from frame to
frame, so Eq. 4 leaves signal there in many frames. A star is different in four ways, each a
named check with a named threshold (:data:`CHECKS`); a candidate that fails one is rejected
with the check's name and reason, and the pipeline counts the rejections by name:

``saturated_surroundings``
    A 0.3 px PSF puts no light 2.5 px from its centre, let alone saturating light: a
    saturated pixel in the ring from :data:`SATURATED_RING_PX` around the track, in any frame,
    means the peak sits on the edge of a saturated structure.
``profile_width``
    The spot of the co-moving stack across the drift (y) is the PSF integrated over a pixel:
    RMS width about 0.42 px. Wider than :data:`MAX_PROFILE_WIDTH_PX` is extended light.
``flux_consistency``
    A star brings the same energy every frame. Per-frame fluxes whose median is not positive,
    or that scatter about it by more than :data:`MAX_FLUX_SCATTER` of the median while their
    chi-square per frame exceeds :data:`MAX_FLUX_CHI2`, are changing light.
``drift_consistency`` (after the measurement, :func:`drift_consistency`)
    The trajectory fitted to all frames must move at the sidereal drift (Eq. 2): along x
    within ``DetectionConfig.max_velocity_error`` of V_x or within :data:`DRIFT_SIGMAS` of
    the fit's own uncertainty. Light sliding along a steep, growing glow drifts otherwise.
``local_snr``
    The flux against the scatter of the track's own surroundings (the ring about its local
    background plane, frame by frame), not against the frame's typical noise: structured
    light around a peak is noise to it. Below :data:`MIN_LOCAL_SNR`: not a detection.

Every function takes what the stack detector already has for a candidate and returns the
reason it fails ("" when it passes). :func:`check_point_source` runs the enabled ones in order.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np

from giirs.geometry import pixel_index
from giirs.robust import median, row_medians

__all__ = ["CHECKS", "SATURATED_RING_PX", "MAX_PROFILE_WIDTH_PX", "MAX_FLUX_SCATTER",
           "MAX_FLUX_CHI2", "MIN_LOCAL_SNR", "saturated_surroundings", "profile_width",
           "flux_consistency", "local_snr", "check_point_source", "DRIFT_SIGMAS",
           "drift_consistency"]

#: Inner and outer radius of the ring searched for saturated pixels, pixels: beyond 2.5 px a
#: 0.3 px PSF (smeared 0.43 px along x) holds < 1e-15 of its light; 8 px reaches the edge of
#: a ghost whose rim changes under the peak.
SATURATED_RING_PX = (2.5, 8.0)
#: RMS width of the stack's spot across the drift above which it is extended, pixels: a point
#: source gives sqrt(0.3^2 + 1/12) = 0.42 px, with noise up to ~0.7 px at the detection limit.
MAX_PROFILE_WIDTH_PX = 1.0
#: How far to each side of the peak the width is measured, pixels: 2 px holds all of a
#: point source's light (0.3 px PSF) and enough of extended light to show its breadth.
PROFILE_HALF_WIDTH_PX = 2
#: Per-frame fluxes of a star scatter (MAD-sigma) by less than this fraction of their median
#: (pixel phase changes the 3 x 3 weighted flux by up to ~30 % for a bright star) ...
MAX_FLUX_SCATTER = 0.6
#: ... or their chi-square per frame about the median, with the noise of each frame, is below
#: this (a faint star's fluxes scatter by their noise: chi-square ~ 1).
MAX_FLUX_CHI2 = 4.0
#: Smallest signal-to-noise ratio of the summed flux against the local scatter of the track's
#: surroundings: the stack detector's robust threshold (0.8 x 6.5).
MIN_LOCAL_SNR = 5.2
#: A fitted drift this many of its standard deviations away from V_x (and more than the
#: velocity tolerance) is no star's: a star's fit scatters by its sigma.
DRIFT_SIGMAS = 5.0
#: Half-size of the box cut around the track in every frame, pixels (holds the ring).
_HALF = int(np.ceil(SATURATED_RING_PX[1]))


def _boxes(frames: np.ndarray, x: np.ndarray, y: np.ndarray, half: int) -> np.ndarray:
    """(C, 2 half + 1, 2 half + 1) boxes of ``frames`` at the pixels of (x, y), NaN outside."""
    n, n_x, n_y = frames.shape
    off = np.arange(-half, half + 1)
    i = pixel_index(np.where(np.isfinite(x), x, -1e6))[:, None] + off
    j = pixel_index(np.where(np.isfinite(y), y, -1e6))[:, None] + off
    inside = ((i >= 0) & (i < n_x))[:, :, None] & ((j >= 0) & (j < n_y))[:, None, :]
    box = frames[np.arange(n)[:, None, None], np.clip(i, 0, n_x - 1)[:, :, None],
                 np.clip(j, 0, n_y - 1)[:, None, :]].astype(float)
    return np.where(inside, box, np.nan)


def saturated_surroundings(frames: np.ndarray, x: np.ndarray, y: np.ndarray,
                           saturation: float | None) -> str:
    """Reason a track lies next to saturated pixels ("" if not; see the module docstring).

    Parameters
    ----------
    frames : ndarray, shape (C, N_x, N_y)
        Raw frames, counts.
    x, y : ndarray, shape (C,)
        Predicted track, detector pixels (NaN: not in that frame).
    saturation : float or None
        Saturation level, counts (None: the check passes).
    """
    if saturation is None or not np.isfinite(x).any():
        return ""
    # the usual case first: nothing saturated in the box around the whole track
    # (fmin/fmax skip NaN as nanmin/nanmax do, without their copies and checks)
    i0 = max(int(np.fmin.reduce(x)) - _HALF - 1, 0)
    i1 = int(np.fmax.reduce(x)) + _HALF + 2
    j0 = max(int(np.fmin.reduce(y)) - _HALF - 1, 0)
    j1 = int(np.fmax.reduce(y)) + _HALF + 2
    if frames[:, i0:i1, j0:j1].max(initial=0) < saturation:
        return ""
    box = _boxes(frames, x, y, _HALF)
    off = np.arange(-_HALF, _HALF + 1, dtype=float)
    dx = off[:, None] + (pixel_index(np.nan_to_num(x))[:, None, None] - np.nan_to_num(x)[:, None,
                                                                                        None])
    dy = off[None, :] + (pixel_index(np.nan_to_num(y))[:, None, None] - np.nan_to_num(y)[:, None,
                                                                                        None])
    r = np.hypot(dx, dy)
    lo, hi = SATURATED_RING_PX
    ring = (r >= lo) & (r <= hi) & np.isfinite(x)[:, None, None]
    n = int(np.count_nonzero(ring & (box >= saturation)))
    if not n:
        return ""
    return (f"{n} saturated pixel samples {lo:g}-{hi:g} px from the track: the edge of a "
            "saturated structure (stray light, ghost), not a point source")


def profile_width(stack: np.ndarray, i: int, j: int) -> str:
    """Reason the stack's spot at (i, j) is wider across the drift than a point source.

    The profile along y is the sum of the 3 rows about the peak, less the median of its
    7 x 7 box (the local level). Its RMS width is taken over the central columns out to
    ``PROFILE_HALF_WIDTH_PX`` on each side, but only as far as the profile keeps falling from
    the peak: a neighbouring star's rise beyond a dip is another spot, not this one's width.
    """
    r0, r1 = max(i - 1, 0), min(i + 2, stack.shape[0])
    c0, c1 = max(j - 3, 0), min(j + 4, stack.shape[1])
    box = stack[max(i - 3, 0): i + 4, c0:c1].astype(float)
    if box.size == 0:
        return ""
    prof = stack[r0:r1, c0:c1].astype(float).sum(axis=0) - (r1 - r0) * median(box)
    cols = np.arange(c0, c1) - j
    centre = int(np.flatnonzero(cols == 0)[0])
    lo = hi = centre
    while (lo > 0 and cols[lo - 1] >= -PROFILE_HALF_WIDTH_PX
           and prof[lo - 1] <= prof[lo]):
        lo -= 1
    while (hi < len(cols) - 1 and cols[hi + 1] <= PROFILE_HALF_WIDTH_PX
           and prof[hi + 1] <= prof[hi]):
        hi += 1
    w = np.clip(prof[lo: hi + 1], 0.0, None)
    c = cols[lo: hi + 1]
    if w.sum() <= 0:
        return "no positive spot in the stack across the drift"
    mean = float(w @ c / w.sum())
    width = float(np.sqrt(w @ (c - mean) ** 2 / w.sum()))
    if width <= MAX_PROFILE_WIDTH_PX:
        return ""
    return (f"spot {width:.2f} px wide across the drift (a point source: 0.42 px, limit "
            f"{MAX_PROFILE_WIDTH_PX:g}): extended light")


def flux_consistency(flux: np.ndarray, sigma_f: np.ndarray) -> str:
    """Reason the per-frame fluxes are not one star's steady light ("" when they are)."""
    good = np.isfinite(flux) & np.isfinite(sigma_f) & (sigma_f > 0)
    if good.sum() < 3:
        return ""
    f, s = flux[good], sigma_f[good]
    med = median(f)
    if med <= 0:
        return f"median per-frame flux {med:.1f} counts is not positive"
    scatter = 1.4826 * median(np.abs(f - med)) / med
    chi2 = float(np.mean(((f - med) / s) ** 2))
    if scatter > MAX_FLUX_SCATTER and chi2 > MAX_FLUX_CHI2:
        return (f"per-frame flux scatters by {100 * scatter:.0f} % of its median (limit "
                f"{100 * MAX_FLUX_SCATTER:.0f} %), chi-square {chi2:.1f} per frame: changing "
                "light, not a star")
    return ""


def local_snr(denoised: np.ndarray, x: np.ndarray, y: np.ndarray, origin: tuple[int, int],
              flux: np.ndarray, weights: np.ndarray, ring: np.ndarray) -> str:
    """Reason the summed flux does not stand out of the track's own surroundings.

    Parameters
    ----------
    denoised : ndarray, shape (C, h, w)
        The track's region of the Eq. 4 denoised frames.
    x, y : ndarray, shape (C,)
        Predicted track, detector pixels.
    origin : (int, int)
        Detector pixel of the region's first pixel.
    flux : ndarray, shape (C,)
        Per-frame weighted fluxes (the stack detector's).
    weights : ndarray, shape (3, 3)
        Their pixel weights.
    ring : ndarray of bool, shape (7, 7)
        The ring pixels of the local background.
    """
    box = _boxes(denoised, x - origin[0], y - origin[1], 3).reshape(len(x), -1)
    vals = box[:, ring.ravel()]
    # The scatter of the ring about its own median, frame by frame (a plane's residual would
    # be a little smaller; the median keeps out the odd bright pixel). Frames whose ring lies
    # off the region have none.
    spread = np.full(len(vals), np.nan)
    finite = np.isfinite(vals)
    whole = finite.all(axis=1)  # the usual case, done together (np.nanmedian is slow)
    if whole.any():
        v = vals[whole]
        spread[whole] = 1.4826 * row_medians(np.abs(v - row_medians(v)[:, None]))
    for k in np.flatnonzero(finite.any(axis=1) & ~whole):  # rings cut by the region's edge
        v = vals[k][finite[k]]
        spread[k] = 1.4826 * median(np.abs(v - median(v)))
    good = np.isfinite(flux) & np.isfinite(spread)
    if good.sum() < 3:
        return ""
    var = spread[good] ** 2 * (float((weights ** 2).sum()) + 1.0 / ring.sum())
    snr = float(flux[good].sum() / np.sqrt(max(var.sum(), 1e-12)))
    if snr >= MIN_LOCAL_SNR:
        return ""
    return (f"flux SNR {snr:.1f} against the track's own surroundings < {MIN_LOCAL_SNR:g}: "
            "structured light, not a detection")


def drift_consistency(vx: float, sigma_vx: float, velocity: float, tolerance: float) -> str:
    """Reason a fitted trajectory does not drift like a star ("" when it does).

    Parameters
    ----------
    vx, sigma_vx : float
        Fitted velocity along x and its standard deviation, pixels per second.
    velocity : float
        Expected drift V_x (Eq. 2), pixels per second.
    tolerance : float
        Allowed fractional difference (``DetectionConfig.max_velocity_error``).
    """
    if not (np.isfinite(vx) and velocity):
        return ""
    off = abs(vx - velocity)
    sigma = sigma_vx if np.isfinite(sigma_vx) and sigma_vx > 0 else np.inf
    if off > tolerance * abs(velocity) and off > DRIFT_SIGMAS * sigma:
        return (f"fitted drift {vx:.2f} px/s is {off / sigma:.0f} sigma from the sidereal "
                f"{velocity:.2f} px/s (limits {100 * tolerance:.0f} %, {DRIFT_SIGMAS:g} sigma)")
    return ""


#: The checks in the order they run (names as in the module docstring); the last runs on the
#: measured trajectory, in the pipeline.
CHECKS: tuple[str, ...] = ("saturated_surroundings", "profile_width", "flux_consistency",
                           "local_snr", "drift_consistency")


def check_point_source(
    enabled: Iterable[str], *, frames: np.ndarray, x: np.ndarray, y: np.ndarray,
    saturation: float | None, stack: np.ndarray, peak: tuple[int, int], flux: np.ndarray,
    sigma_f: np.ndarray, denoised: np.ndarray, origin: tuple[int, int],
    weights: np.ndarray, ring: np.ndarray,
) -> tuple[str, str]:
    """Run the enabled checks of :data:`CHECKS` in order, each only if the ones before pass.

    The arguments are those of the checks: raw ``frames``, the predicted track ``x, y`` (NaN
    where off the detector), the co-moving ``stack`` and its ``peak`` pixel, the per-frame
    ``flux`` and its noise ``sigma_f``, the track's ``denoised`` region with its ``origin``,
    the flux ``weights`` and the background ``ring``.

    Returns
    -------
    (name, reason)
        Of the first check that fails, or ``("", "")``.
    """
    tests: dict[str, Callable[[], str]] = {
        "saturated_surroundings": lambda: saturated_surroundings(frames, x, y, saturation),
        "profile_width": lambda: profile_width(stack, *peak),
        "flux_consistency": lambda: flux_consistency(flux, sigma_f),
        "local_snr": lambda: local_snr(denoised, x, y, origin, flux, weights, ring),
    }
    enabled = set(enabled)
    for name in CHECKS:
        if name in enabled and name in tests:
            reason = tests[name]()
            if reason:
                return name, reason
    return "", ""
