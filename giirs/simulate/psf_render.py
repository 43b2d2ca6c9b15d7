"""Pixel-integrated, exposure-smeared stamps of the PSF families of
:mod:`giirs.simulate.psf_families`.

A pixel receives the integral of the intensity I over its unit square, time-averaged over the
exposure during which the centre moves along x by L px (the smear). Families that are sums of
Gaussians aligned with the pixels (circular, an ellipse at a multiple of 90 deg, the two-Gaussian
halo) are separable: their fractions are the exact closed forms of :mod:`giirs.psf` (Phi
differences, and the antiderivative of Phi for the smear), the simulator's original fast path.
The others are integrated by Gauss-Legendre quadrature: the time average and the pixel's x
extent combine into a trapezoid weight in the offset u (the box of the pixel convolved with the
box of the motion), linear between its kinks at the pixel edges +- L / 2, so the u axis is cut
at every kink, each piece into steps of at most the PSF's smallest scale, each step with
:data:`GL_ORDER` nodes; the y axis likewise at the pixel edges. The stamp is then
W_x I(u_k, v_l) W_y^T: one evaluation of I per node pair. Tested to 2e-6 of the energy per
pixel against the closed forms, brute-force sums and under refinement
(tests/test_psf_families.py).
"""

from __future__ import annotations

import numpy as np
from scipy.special import roots_legendre

from giirs import psf as gauss
from giirs.geometry import pixel_edges, pixel_index
from giirs.simulate.psf_families import PsfFamily

__all__ = ["GL_ORDER", "STEP_PER_SCALE", "psf_stamps"]

#: Gauss-Legendre nodes per quadrature step: exact for polynomials of degree 7 per step.
GL_ORDER = 4
#: Quadrature step over the PSF's smallest scale (sigma of the narrowest Gaussian axis, Moffat
#: alpha / sqrt(beta), Airy half the ring spacing pi / 2k): with GL_ORDER nodes, errors below
#: 1e-6 of the energy per pixel (tests/test_psf_families.py measures them).
STEP_PER_SCALE = 1.0


def _nodes(breaks: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [breaks[0], breaks[-1]], cut at every break and into
    steps of at most ``step``."""
    breaks = np.unique(breaks)
    lo, hi = breaks[:-1], breaks[1:]
    n_sub = np.maximum(np.ceil((hi - lo) / step).astype(int), 1)
    edges = np.concatenate([np.linspace(a, b, n + 1)[:-1] for a, b, n in zip(lo, hi, n_sub,
                                                                          strict=True)]
                           + [breaks[-1:]])
    x, w = roots_legendre(GL_ORDER)
    a, b = edges[:-1, None], edges[1:, None]
    return (0.5 * (a + b) + 0.5 * (b - a) * x).ravel(), (0.5 * (b - a) * w).ravel()


def _weights_x(lo: np.ndarray, centre: float, smear: float, step: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """Offsets u and the (pixels, nodes) weights of the pixel-and-motion integral along x.

    Pixel [e, e + 1) and a centre moving uniformly over c +- L/2: the time-averaged energy is
    the integral of I(u) w_e(u), w_e(u) = |[-L/2, L/2] ∩ [e - c - u, e + 1 - c - u]| / L, a
    trapezoid with kinks at u = e - c +- L/2 and e + 1 - c +- L/2 (a box when L = 0).
    """
    edges = np.append(lo, lo[-1] + 1.0) - centre
    half = 0.5 * abs(smear)
    breaks = np.concatenate([edges - half, edges + half]) if half > 0 else edges
    u, gw = _nodes(breaks, step)
    e = lo[:, None] - centre
    if half > gauss.STILL_PX:
        overlap = np.minimum(half, e + 1.0 - u) - np.maximum(-half, e - u)
        w = np.clip(overlap, 0.0, None) / (2.0 * half)
    else:
        w = ((u >= e) & (u < e + 1.0)).astype(float)
    return u, w * gw


def _quadrature_stamp(family: PsfFamily, x: float, y: float, smear: float, ex: np.ndarray,
                      ey: np.ndarray, step_per_scale: float) -> np.ndarray:
    """Pixel fractions (nx, ny) of a spot by quadrature (see the module docstring)."""
    step = step_per_scale * family.scale_px
    u, wx = _weights_x(ex, x, smear, step)
    v, wy = _weights_x(ey, y, 0.0, step)
    intensity = getattr(family, "fast_intensity", family.intensity)
    # einsum, not @: these small products are quicker without BLAS threads, which stall
    # when the cores are shared.
    along_y = np.einsum("uv,bv->ub", intensity(u[:, None], v[None, :]), wy)
    return np.einsum("au,ub->ab", wx, along_y)


def psf_stamps(family: PsfFamily, x: np.ndarray, y: np.ndarray, smear_x: np.ndarray,
               half_width: int, *, quadrature: bool = False,
               step_per_scale: float = STEP_PER_SCALE
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel-integrated, smear-averaged stamps of a spot in every frame.

    Parameters
    ----------
    family : PsfFamily
    x, y : ndarray, shape (C,)
        Centre at mid-exposure, pixels (finite).
    smear_x : ndarray, shape (C,)
        Motion along x during the exposure, pixels.
    half_width : int
        The stamp covers the pixel of x +- (half_width + ceil(max |smear| / 2)) and of
        y +- half_width.
    quadrature : bool
        Integrate by quadrature even where a closed form exists (to test one against the other).
    step_per_scale : float
        Quadrature step over the PSF's smallest scale (smaller: finer).

    Returns
    -------
    i0, j0 : ndarray of int, shape (C,)
        First pixel of each stamp along x and y.
    stamps : ndarray, shape (C, nx, ny)
        Energy fraction per pixel.
    """
    x, y, smear_x = (np.asarray(a, dtype=float) for a in (x, y, smear_x))
    extra = int(np.ceil(np.max(np.abs(smear_x), initial=0.0) / 2.0))
    nx, ny = 2 * (half_width + extra) + 1, 2 * half_width + 1
    i0 = pixel_index(x) - half_width - extra
    j0 = pixel_index(y) - half_width
    ex = pixel_edges(i0, nx)[:, :-1]
    ey = pixel_edges(j0, ny)[:, :-1]
    terms = None if quadrature else family.separable_terms()
    if terms is not None:
        stamps = np.zeros((x.size, nx, ny))
        for weight, sx, sy in terms:
            px = gauss.smeared_pixel_fractions((x - smear_x / 2)[:, None],
                                               (x + smear_x / 2)[:, None], ex, sx)
            py = gauss.pixel_fractions(y[:, None], ey, sy)
            stamps += weight * px[:, :, None] * py[:, None, :]
        return i0, j0, stamps
    stamps = np.stack([_quadrature_stamp(family, float(x[k]), float(y[k]), float(smear_x[k]),
                                         ex[k], ey[k], step_per_scale)
                       for k in range(x.size)])
    return i0, j0, stamps
