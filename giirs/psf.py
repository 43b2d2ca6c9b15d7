"""Pixel-integrated Gaussian point-spread function, optionally smeared by drift during exposure.

The star image is a 2-D Gaussian of standard deviation sigma (0.3 px for GIIRS, Section IV-A)
integrated exactly over each pixel ("double integral of PSF in range of a pixel"). A pixel
(i, j) covers [i - 0.5, i + 0.5) x [j - 0.5, j + 0.5) (DESIGN.md section 1), so the fraction of
the energy it receives from a spot centred at c is

    P_i(c) = Phi((i + 0.5 - c) / sigma) - Phi((i - 0.5 - c) / sigma).

During an exposure the spot moves uniformly along x from a to b; the time-averaged fraction is
then exact too, because the integral of Phi has the closed form G(z) = z Phi(z) + phi(z):

    <P_i> = sigma / (b - a) * [G((i + .5 - a)/s) - G((i + .5 - b)/s) - G((i - .5 - a)/s)
                               + G((i - .5 - b)/s)].

Both are separable in x and y, so a spot costs two 1-D profiles and an outer product.
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr

from giirs.geometry import pixel_edges, pixel_index

__all__ = [
    "pixel_fractions",
    "smeared_pixel_fractions",
    "profile_and_derivative",
    "profile_derivatives",
    "track_profiles",
    "spot_profiles",
    "render_spot",
]

_INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)
#: Half-size of a rendered stamp (and of the CRLB's pixel grid around a track), pixels: beyond
#: 4 px a 0.3 px Gaussian holds nothing (the simulator widens it for wider PSFs).
STAMP_HALF_WIDTH_PX = 4
#: A spot that moves less than this during the exposure is taken as still, pixels: the closed
#: form of the smeared fraction divides by the motion.
STILL_PX = 1e-6


def pixel_fractions(centers: np.ndarray, edges_lo: np.ndarray, sigma: float) -> np.ndarray:
    """Fraction of a 1-D Gaussian's energy falling in unit pixels.

    Parameters
    ----------
    centers : ndarray, shape (..., 1)
        Spot centres, pixels.
    edges_lo : ndarray, shape (n,)
        Lower edges of the pixels (pixel index - 0.5).
    sigma : float
        Gaussian standard deviation, pixels.

    Returns
    -------
    ndarray, shape (..., n)
    """
    z_hi = (edges_lo + 1.0 - centers) / sigma
    z_lo = (edges_lo - centers) / sigma
    return ndtr(z_hi) - ndtr(z_lo)


def _g(z: np.ndarray) -> np.ndarray:
    """Antiderivative of the normal CDF: G(z) = z Phi(z) + phi(z)."""
    return z * ndtr(z) + _INV_SQRT_2PI * np.exp(-0.5 * z * z)


def smeared_pixel_fractions(
    start: np.ndarray, stop: np.ndarray, edges_lo: np.ndarray, sigma: float
) -> np.ndarray:
    """Time-averaged pixel fractions of a Gaussian moving uniformly from ``start`` to ``stop``.

    Falls back to :func:`pixel_fractions` at the mid-point where the motion is below
    ``STILL_PX``.
    Shapes as in :func:`pixel_fractions` (``start`` and ``stop`` of shape (..., 1)).
    """
    start = np.asarray(start, dtype=float)
    stop = np.asarray(stop, dtype=float)
    length = stop - start
    moving = np.abs(length) > STILL_PX
    safe = np.where(moving, length, 1.0)
    hi = edges_lo + 1.0
    smeared = (sigma / safe) * (
        _g((hi - start) / sigma)
        - _g((hi - stop) / sigma)
        - _g((edges_lo - start) / sigma)
        + _g((edges_lo - stop) / sigma)
    )
    still = pixel_fractions(0.5 * (start + stop), edges_lo, sigma)
    return np.where(moving, smeared, still)


def profile_and_derivative(
    center: np.ndarray, smear: np.ndarray | float, boundaries: np.ndarray, sigma: float
) -> tuple[np.ndarray, np.ndarray]:
    """Pixel fractions of a (smeared) spot and their derivative with respect to its centre.

    The fractions are those of :func:`smeared_pixel_fractions` (or :func:`pixel_fractions`
    when ``smear`` is 0), computed from the k + 1 pixel boundaries of k contiguous pixels with
    one evaluation of Phi and phi per boundary: the hot loop of the trajectory PSF fit. With
    G' = Phi, the derivative of the smeared fraction with respect to a shift of the whole motion
    is (1 / L) [Phi((lo - a)/s) - Phi((lo - b)/s) - Phi((hi - a)/s) + Phi((hi - b)/s)] for a
    motion from a = c - L/2 to b = c + L/2; without smear it is (phi(z_lo) - phi(z_hi)) / s.

    Parameters
    ----------
    center : ndarray, shape (n, 1)
        Spot centres at mid-exposure, pixels.
    smear : float or ndarray of shape (n, 1)
        Distance moved during the exposure, pixels (the same for all spots of a track).
    boundaries : ndarray, shape (n, k + 1) or (k + 1,)
        Pixel boundaries, increasing by 1.
    sigma : float
        PSF standard deviation, pixels.

    Returns
    -------
    fractions, derivative : ndarray, shape (n, k)
    """
    smear = abs(smear) if isinstance(smear, float) else float(np.max(np.abs(smear)))
    if smear <= STILL_PX:
        z = (boundaries - center) / sigma
        cdf = ndtr(z)
        pdf = _INV_SQRT_2PI * np.exp(-0.5 * z * z)
        # differences of neighbouring boundaries by slicing (np.diff costs more on tiny arrays)
        return cdf[..., 1:] - cdf[..., :-1], (pdf[..., :-1] - pdf[..., 1:]) / sigma
    za = (boundaries - (center - 0.5 * smear)) / sigma
    zb = za - smear / sigma
    cdf_a, cdf_b = ndtr(za), ndtr(zb)
    # G((b_j - a)/s) - G((b_j - stop)/s) at each boundary, G(z) = z Phi(z) + phi(z)
    h = za * cdf_a - zb * cdf_b + _INV_SQRT_2PI * (np.exp(-0.5 * za * za) - np.exp(-0.5 * zb * zb))
    k = cdf_a - cdf_b
    return ((sigma / smear) * (h[..., 1:] - h[..., :-1]),
            (k[..., :-1] - k[..., 1:]) / smear)


def profile_derivatives(
    center: np.ndarray, smear: np.ndarray | float, boundaries: np.ndarray, sigma: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel fractions of a (smeared) spot and their derivatives along its centre and its width.

    As :func:`profile_and_derivative`, plus the derivative with respect to sigma, analytic:
    without smear d/ds [Phi(z_hi) - Phi(z_lo)] = (z_lo phi(z_lo) - z_hi phi(z_hi)) / s with
    z = (boundary - c) / s; with smear, since d/ds [s G(d / s)] = G(z) - z Phi(z) = phi(z), the
    derivative of (s / L) [H(hi) - H(lo)] is (1 / L) [Q(hi) - Q(lo)] with
    Q(b) = phi((b - a) / s) - phi((b - stop) / s). The width is then a fit parameter
    (giirs.track_model) and a nuisance parameter of the bound (giirs.evaluate).

    Returns
    -------
    fractions, d_center, d_sigma : ndarray, shape (n, k)
    """
    smear = abs(smear) if isinstance(smear, float) else float(np.max(np.abs(smear)))
    if smear <= STILL_PX:
        z = (boundaries - center) / sigma
        cdf = ndtr(z)
        pdf = _INV_SQRT_2PI * np.exp(-0.5 * z * z)
        zpdf = z * pdf
        return (cdf[..., 1:] - cdf[..., :-1], (pdf[..., :-1] - pdf[..., 1:]) / sigma,
                (zpdf[..., :-1] - zpdf[..., 1:]) / sigma)
    za = (boundaries - (center - 0.5 * smear)) / sigma
    zb = za - smear / sigma
    cdf_a, cdf_b = ndtr(za), ndtr(zb)
    pdf_a = _INV_SQRT_2PI * np.exp(-0.5 * za * za)
    pdf_b = _INV_SQRT_2PI * np.exp(-0.5 * zb * zb)
    h = za * cdf_a - zb * cdf_b + (pdf_a - pdf_b)
    k = cdf_a - cdf_b
    q = pdf_a - pdf_b
    return ((sigma / smear) * (h[..., 1:] - h[..., :-1]),
            (k[..., :-1] - k[..., 1:]) / smear,
            (q[..., 1:] - q[..., :-1]) / smear)


def track_profiles(
    xc: np.ndarray, smear: float, bounds_x: np.ndarray, sigma_x: float,
    yc: np.ndarray, bounds_y: np.ndarray, sigma_y: float, widths: bool = True,
) -> tuple[np.ndarray, ...]:
    """The x profiles of spots smeared along x and their still y profiles, with derivatives.

    What :func:`profile_derivatives` (or, with ``widths`` False, :func:`profile_and_derivative`)
    gives for x (``smear``) and for y (no smear), in one evaluation of Phi and phi over the x
    boundaries from both ends of the motion and the y boundaries: the hot loop of the
    trajectory PSF fit, whose arrays are so small that the number of numpy calls is its cost.

    Parameters
    ----------
    xc, yc : ndarray, shape (n, 1)
        Spot centres at mid-exposure, pixels.
    smear : float
        Distance moved along x during the exposure, pixels.
    bounds_x, bounds_y : ndarray, shape (k + 1,)
        Pixel boundaries, increasing by 1.
    sigma_x, sigma_y : float
        PSF standard deviations, pixels.
    widths : bool
        Also the derivatives along the widths.

    Returns
    -------
    px, dpx, spx, py, dpy, spy : ndarray, shapes (n, k_x) and (n, k_y)
        Fractions and their derivatives along the centre and the width (``spx`` and ``spy``
        None without ``widths``).
    """
    length = abs(smear)
    if length <= STILL_PX:
        if widths:
            return (*profile_derivatives(xc, 0.0, bounds_x, sigma_x),
                    *profile_derivatives(yc, 0.0, bounds_y, sigma_y))
        return (*profile_and_derivative(xc, 0.0, bounds_x, sigma_x), None,
                *profile_and_derivative(yc, 0.0, bounds_y, sigma_y), None)
    n, mx, my = xc.shape[0], bounds_x.shape[-1], bounds_y.shape[-1]
    # z at the start (za) and the end (zb) of the motion, and along y, in one buffer whose
    # parts are contiguous (numpy is slower on strided views of tiny arrays)
    cut, end = n * mx, 2 * n * mx
    z = np.empty(end + n * my)
    za, zb, zy = z[:cut].reshape(n, mx), z[cut:end].reshape(n, mx), z[end:].reshape(n, my)
    np.subtract(bounds_x, xc - 0.5 * length, out=za)
    za /= sigma_x
    np.subtract(za, length / sigma_x, out=zb)
    np.subtract(bounds_y, yc, out=zy)
    zy /= sigma_y
    cdf = ndtr(z)
    pdf = z * z
    pdf *= -0.5
    np.exp(pdf, out=pdf)
    pdf *= _INV_SQRT_2PI
    # x: G((b - a)/s) - G((b - stop)/s) at each boundary (profile_and_derivative)
    zc = z[:end] * cdf[:end]
    h = zc[:cut] - zc[cut:]
    q = pdf[:cut] - pdf[cut:end]
    h += q
    h, k, q = h.reshape(n, mx), (cdf[:cut] - cdf[cut:end]).reshape(n, mx), q.reshape(n, mx)
    px = (sigma_x / length) * (h[:, 1:] - h[:, :-1])
    dpx = (k[:, :-1] - k[:, 1:]) / length
    cy, fy = cdf[end:].reshape(n, my), pdf[end:].reshape(n, my)
    py = cy[:, 1:] - cy[:, :-1]
    dpy = (fy[:, :-1] - fy[:, 1:]) / sigma_y
    if not widths:
        return px, dpx, None, py, dpy, None
    spx = (q[:, 1:] - q[:, :-1]) / length
    zf = zy * fy
    spy = (zf[:, :-1] - zf[:, 1:]) / sigma_y
    return px, dpx, spx, py, dpy, spy


def spot_profiles(
    x: float,
    y: float,
    sigma: float,
    *,
    smear_x: float = 0.0,
    half_width: int = STAMP_HALF_WIDTH_PX,
) -> tuple[int, int, np.ndarray, np.ndarray]:
    """Separable x and y profiles of a spot centred (at mid-exposure) on (x, y).

    Parameters
    ----------
    x, y : float
        Spot centre at mid-exposure, pixels.
    sigma : float
        PSF standard deviation, pixels.
    smear_x : float
        Distance the spot moves along x during the exposure, pixels (0 = instantaneous).
    half_width : int
        The profiles cover the pixel of x +- (half_width + ceil(|smear| / 2)), and the pixel
        of y +- half_width.

    Returns
    -------
    i0, j0 : int
        Index of the first pixel of each profile.
    px, py : ndarray
        Energy fractions per pixel along x and y (their outer product is the stamp).
    """
    extra = int(np.ceil(abs(smear_x) / 2.0))
    i0 = pixel_index(x) - half_width - extra
    j0 = pixel_index(y) - half_width
    ex = pixel_edges(i0, 2 * (half_width + extra) + 1)[:-1]
    ey = pixel_edges(j0, 2 * half_width + 1)[:-1]
    if smear_x:
        px = smeared_pixel_fractions(
            np.array([x - smear_x / 2.0]), np.array([x + smear_x / 2.0]), ex, sigma
        )
    else:
        px = pixel_fractions(np.array([x]), ex, sigma)
    py = pixel_fractions(np.array([y]), ey, sigma)
    return i0, j0, px, py


def render_spot(
    image: np.ndarray,
    x: float,
    y: float,
    energy: float,
    sigma: float,
    *,
    smear_x: float = 0.0,
    half_width: int = STAMP_HALF_WIDTH_PX,
) -> None:
    """Add a pixel-integrated (and optionally smeared) Gaussian spot to ``image`` in place.

    ``energy`` is the total over the plane; the part falling outside the image is lost.
    """
    i0, j0, px, py = spot_profiles(x, y, sigma, smear_x=smear_x, half_width=half_width)
    stamp = energy * np.outer(px, py)
    n_x, n_y = image.shape
    i1, j1 = i0 + stamp.shape[0], j0 + stamp.shape[1]
    a0, b0 = max(i0, 0), max(j0, 0)
    a1, b1 = min(i1, n_x), min(j1, n_y)
    if a0 >= a1 or b0 >= b1:
        return
    image[a0:a1, b0:b1] += stamp[a0 - i0 : a1 - i0, b0 - j0 : b1 - j0]
