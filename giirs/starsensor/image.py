"""The digital star image (chapter Section 2.3.2, Eq. 2.21-2.27, and the truncation of 2.38).

Each star spreads its energy C / 2.512^M (2.22, 2.25) over a Gaussian PSF of standard deviation
sigma (2.21) integrated over the pixels (2.24); the image adds a uniform background B (2.23),
white noise N(0, sigma_N) (2.26-2.27), saturates each pixel's charge at a full well (the
truncation of 2.38) and quantises. The pixel integral is ``giirs.psf.pixel_fractions``, exact
through the normal CDF; a fill factor below 1 (Section 2.5.1) integrates over the sensitive
part of each pixel only.

Checked against the chapter:

* (2.21) normalises the 2-D Gaussian by 1 / (sqrt(2 pi) sigma), the 1-D factor; a 2-D unit
  spot needs 1 / (2 pi sigma^2), as (2.38) has it. The energies here are exact: a spot's pixel
  fractions sum to 1 over the plane.
* (2.38) truncates the continuous intensity at a radius r around the spot centre (written with
  x^2 + y^2 where (x - x_0)^2 + (y - y_0)^2 is meant). A sensor's wells saturate per pixel,
  after the light is integrated: :func:`digitize` clips each pixel's charge at ``saturation``,
  which is what (2.38) approximates.
* 2.512 is the chapter's rounded Pogson ratio 10^0.4 (s_i = 5e10 / 2.512^M_i); it is kept so
  that magnitudes map to energies as in the chapter.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from giirs.psf import pixel_fractions

__all__ = [
    "CHAPTER_POGSON",
    "CHAPTER_ZERO_POINT",
    "ImageConfig",
    "star_energy",
    "zero_point_for_peak",
    "pixel_profiles",
    "render_batch",
    "render_stars",
    "digitize",
]

#: The chapter's magnitude ratio per magnitude (s_i = 5e10 / 2.512^M_i, 2.22).
CHAPTER_POGSON: float = 2.512
#: Half-width of a rendered stamp in PSF sigmas: the energy beyond is below 1e-12 of the
#: spot's (the 1-D tail of a Gaussian at 7 sigma is 1.3e-12).
STAMP_HALF_WIDTH_SIGMAS: float = 7.0


def zero_point_for_peak(peak: float, magnitude: float, sigma: float) -> float:
    """The C of (2.25) for which a star of ``magnitude`` centred on a pixel peaks at ``peak``.

    The chapter fixes its scale this way ("5.5 Mv ... just reaches saturation", Section 2.4.3):
    a centred spot puts the fraction (Phi(1/2s) - Phi(-1/2s))^2 of its energy in its brightest
    pixel.

    Parameters
    ----------
    peak : float
        Counts above the background in the brightest pixel.
    magnitude : float
    sigma : float
        PSF standard deviation, pixels.

    Returns
    -------
    float
        C, counts.
    """
    centre = float(pixel_fractions(np.zeros((1, 1)), np.array([-0.5]), sigma)[0, 0])
    return float(peak / centre**2 * CHAPTER_POGSON**magnitude)


#: The chapter's 8-bit full well, counts (Section 2.4.3: "saturation, i.e., 255").
CHAPTER_SATURATION: float = 255.0
#: The background grey level of the chapter's experiments (Section 2.4.3), counts.
CHAPTER_BACKGROUND: float = 20.0
#: The magnitude whose centred spot just reaches saturation (Section 2.4.3: 5.5 Mv).
CHAPTER_SATURATING_MAGNITUDE: float = 5.5
#: The chapter's PSF radius, taken as the Gaussian's sigma (Table 2.3; Section 2.2.2), pixels.
CHAPTER_PSF_SIGMA: float = 1.0
#: C of (2.25) such that a centred 5.5 Mv star peaks at 255 over the background of 20.
CHAPTER_ZERO_POINT: float = zero_point_for_peak(
    CHAPTER_SATURATION - CHAPTER_BACKGROUND, CHAPTER_SATURATING_MAGNITUDE, CHAPTER_PSF_SIGMA)


@dataclasses.dataclass(frozen=True)
class ImageConfig:
    """How starlight becomes counts (2.22-2.27).

    Attributes
    ----------
    zero_point : float
        C of (2.25): the energy of a magnitude-0 star, counts (see :func:`zero_point_for_peak`).
    background : float
        B of (2.25), counts per pixel.
    noise_sigma : float
        sigma_N of the white noise (2.26), counts.
    saturation : float or None
        Full well, counts (8 bits: 255); None leaves pixels unclipped.
    quantize : bool
        Round to whole counts (the ADC).
    sensitive_x, sensitive_y : (float, float)
        The photosensitive interval inside each pixel along X and Y, in pixels from the pixel's
        lower edge; (0, 1) for a fill factor of 100 %. Their product is the fill factor.
    """

    zero_point: float = CHAPTER_ZERO_POINT
    background: float = CHAPTER_BACKGROUND
    noise_sigma: float = 0.0
    saturation: float | None = CHAPTER_SATURATION
    quantize: bool = True
    sensitive_x: tuple[float, float] = (0.0, 1.0)
    sensitive_y: tuple[float, float] = (0.0, 1.0)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.zero_point) and self.zero_point > 0):
            raise ValueError(f"zero_point must be positive, got {self.zero_point}")
        if not (np.isfinite(self.noise_sigma) and self.noise_sigma >= 0):
            raise ValueError(f"noise_sigma must be >= 0, got {self.noise_sigma}")
        for name in ("sensitive_x", "sensitive_y"):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo < hi <= 1.0:
                raise ValueError(f"{name} must satisfy 0 <= lo < hi <= 1, got {(lo, hi)}")

    @property
    def fill_factor(self) -> float:
        """Photosensitive fraction of a pixel's area."""
        return (self.sensitive_x[1] - self.sensitive_x[0]) * (
            self.sensitive_y[1] - self.sensitive_y[0])

    def replace(self, **changes: object) -> ImageConfig:
        return dataclasses.replace(self, **changes)


def star_energy(magnitude: np.ndarray | float, zero_point: float) -> np.ndarray:
    """Energy C / 2.512^M of a star of magnitude M, counts (2.25)."""
    return zero_point * CHAPTER_POGSON ** (-np.asarray(magnitude, dtype=float))


def pixel_profiles(
    centers: np.ndarray, first: int, n: int, sigma: float,
    sensitive: tuple[float, float] = (0.0, 1.0),
) -> np.ndarray:
    """Fractions of 1-D Gaussians' energy collected by ``n`` pixels (2.24).

    Pixel k (index ``first + k``) collects over [k - 1/2 + lo, k - 1/2 + hi): the whole pixel
    for ``sensitive = (0, 1)``. The sub-interval reuses ``giirs.psf.pixel_fractions`` in units of
    the interval's width.

    Parameters
    ----------
    centers : ndarray, shape (m,)
        Spot centres, pixels.
    first, n : int
        First pixel index and number of pixels.
    sigma : float
        PSF standard deviation, pixels.
    sensitive : (float, float)
        Photosensitive interval of each pixel, from its lower edge, pixels.

    Returns
    -------
    ndarray, shape (m, n)
    """
    lo, hi = sensitive
    width = hi - lo
    edges = np.arange(first, first + n, dtype=float) - 0.5 + lo
    c = np.asarray(centers, dtype=float).reshape(-1, 1)
    return pixel_fractions(c / width, edges / width, sigma / width)


def render_batch(
    shape: tuple[int, int], x: np.ndarray, y: np.ndarray, energy: np.ndarray, sigma: float,
    config: ImageConfig | None = None,
) -> np.ndarray:
    """Noise-free images of one spot each (2.24-2.25 without B), for Monte Carlo experiments.

    Parameters
    ----------
    shape : (int, int)
        Image size along X and Y.
    x, y, energy : ndarray, shape (m,)
        Spot centres (pixels) and energies (counts).
    sigma : float
        PSF standard deviation, pixels.
    config : ImageConfig, optional
        Only its fill factor (``sensitive_x``, ``sensitive_y``) is used.

    Returns
    -------
    ndarray, shape (m, shape[0], shape[1])
    """
    config = config or ImageConfig()
    px = pixel_profiles(x, 0, shape[0], sigma, config.sensitive_x)
    py = pixel_profiles(y, 0, shape[1], sigma, config.sensitive_y)
    e = np.asarray(energy, dtype=float).reshape(-1, 1, 1)
    return e * px[:, :, None] * py[:, None, :]


def render_stars(
    shape: tuple[int, int], x: np.ndarray, y: np.ndarray, energy: np.ndarray, sigma: float,
    config: ImageConfig | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The noise-free star signal of an image, sum over the stars of (2.25) without B.

    Each star is a stamp of +-7 sigma around it; stars off the image contribute what falls on it.

    Returns
    -------
    image : ndarray, shape ``shape``
        Counts (float).
    recorded : ndarray, shape (m,)
        Energy of each star that falls on the image's photosensitive area, counts.
    """
    config = config or ImageConfig()
    image = np.zeros(shape)
    x, y = np.atleast_1d(np.asarray(x, float)), np.atleast_1d(np.asarray(y, float))
    energy = np.broadcast_to(np.asarray(energy, float), x.shape)
    recorded = np.zeros(x.shape)
    half = int(np.ceil(STAMP_HALF_WIDTH_SIGMAS * sigma)) + 1
    for k in range(x.size):
        i0 = max(int(np.floor(x[k] + 0.5)) - half, 0)
        j0 = max(int(np.floor(y[k] + 0.5)) - half, 0)
        i1 = min(int(np.floor(x[k] + 0.5)) + half + 1, shape[0])
        j1 = min(int(np.floor(y[k] + 0.5)) + half + 1, shape[1])
        if i0 >= i1 or j0 >= j1:
            continue
        px = pixel_profiles(x[k:k + 1], i0, i1 - i0, sigma, config.sensitive_x)[0]
        py = pixel_profiles(y[k:k + 1], j0, j1 - j0, sigma, config.sensitive_y)[0]
        stamp = energy[k] * np.outer(px, py)
        image[i0:i1, j0:j1] += stamp
        recorded[k] = stamp.sum()
    return image, recorded


def digitize(signal: np.ndarray, config: ImageConfig, rng: np.random.Generator | None = None
             ) -> np.ndarray:
    """P = I + B + N (2.25-2.27), clipped to [0, saturation] and quantised.

    Parameters
    ----------
    signal : ndarray
        Noise-free star signal, counts (any shape).
    config : ImageConfig
    rng : numpy Generator, optional
        Source of the white noise (needed when ``config.noise_sigma > 0``).

    Returns
    -------
    ndarray of float
        Counts, whole numbers when ``config.quantize``.
    """
    out = np.asarray(signal, dtype=float) + config.background
    if config.noise_sigma > 0:
        if rng is None:
            raise ValueError("noise_sigma > 0 needs a random generator")
        out = out + rng.normal(0.0, config.noise_sigma, size=out.shape)
    out = np.clip(out, 0.0, config.saturation)
    return np.round(out) if config.quantize else out
