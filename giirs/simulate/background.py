"""Fixed noise, lens-hood shading, random noise, impulse hits and the 12-bit ADC.

The paper (Section IV-A) models the fixed noise of a simulated sequence by "the mean image of an
actual sequence without stars". Without such an image we build a stand-in with the same
character, constant over the frames (which is exactly what the Eq. 4 mask removes):

    B(x, y) = bias + V(x, y) * [offset + G(x, y)] + P(x, y) + H(x, y)

- ``bias``: the detector's electronic level, not shaded (it keeps the shaded corners above the
  ADC's zero, so that nothing but saturation is ever clipped in the default modes), counts;
- ``offset``: the mean level of the atmospheric reflection (the dominant part of a real mean
  image, the field of view being close to the Earth disk), counts;
- G: a smooth, low-order (linear + quadratic) atmospheric-reflection gradient across the frame
  of peak-to-peak amplitude ``gradient``, counts;
- V: lens-hood shading (vignetting) of the four corners, :func:`vignetting`, 1 in the middle of
  the frame and near 0 in the very corners. It multiplies the light from the sky and the stars
  but not the detector's own pattern;
- P: a per-pixel fixed pattern N(0, ``pattern_sigma``), seeded by ``pattern_seed`` (the same
  detector for every sequence unless told otherwise);
- H: optional hot pixels, constant over the frames.

Per frame we add zero-mean Gaussian white noise of exactly N(0, sigma_n) (the paper's random
noise), optional single-frame impulse hits (cosmic rays), then quantise to integers and clip to
the 12-bit range 0..4095 (:func:`digitize`).
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from giirs import instrument

__all__ = [
    "VignettingConfig",
    "BackgroundConfig",
    "vignetting",
    "vignetting_map",
    "gradient_map",
    "fixed_background",
    "white_noise",
    "add_cosmic_rays",
    "digitize",
]


#: Range (low, high) of an impulse hit's peak above the sky, counts.
COSMIC_COUNTS: tuple[float, float] = (200.0, 900.0)


@dataclasses.dataclass(frozen=True)
class VignettingConfig:
    """Lens-hood shading of the four corners (Section II-B, Fig. 1).

    The shading depends on the normalised elliptical radius
    ``r = hypot((x - 128) / 128, (y - 165) / 165)``, which is 1 at the middle of each edge and
    sqrt(2) in the corners: V = 1 for r <= ``r_start``, a raised-cosine fall-off for
    ``r_start < r < r_end``, and ``floor`` beyond ``r_end``.

    Attributes
    ----------
    r_start : float
        Normalised radius where the shading begins (1.0: the edges' middles are unshaded).
    r_end : float
        Normalised radius where the shading reaches ``floor`` (the corner is at 1.414).
    floor : float
        Transmission in the very corners (near zero).
    enabled : bool
        False gives V = 1 everywhere.
    """

    r_start: float = 1.0
    r_end: float = 1.36
    floor: float = 0.02
    enabled: bool = True

    def __post_init__(self) -> None:
        if not 0.0 < self.r_start < self.r_end:
            raise ValueError(f"vignetting needs 0 < r_start < r_end, got {self.r_start}, "
                             f"{self.r_end}")
        if not 0.0 <= self.floor <= 1.0:
            raise ValueError(f"vignetting floor must be in [0, 1], got {self.floor}")


def vignetting(
    x: float | np.ndarray,
    y: float | np.ndarray,
    config: VignettingConfig = VignettingConfig(),
) -> np.ndarray:
    """Lens-hood transmission V(x, y) in [floor, 1] at pixel positions (x, y).

    Parameters
    ----------
    x, y : float or array
        Pixel positions (DESIGN.md section 1), broadcast together.
    config : VignettingConfig

    Returns
    -------
    ndarray
        Multiplicative transmission for sky light and starlight (1 = unshaded).
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if not config.enabled:
        return np.ones(np.broadcast_shapes(x.shape, y.shape))
    cx, cy = instrument.CENTER_XY
    r = np.hypot((x - cx) / cx, (y - cy) / cy)
    # Raised cosine: continuous with a continuous slope at both ends, so the shading has no
    # edge the segmentation could mistake for structure.
    u = np.clip((r - config.r_start) / (config.r_end - config.r_start), 0.0, 1.0)
    taper = 0.5 * (1.0 + np.cos(np.pi * u))
    return config.floor + (1.0 - config.floor) * taper


@functools.lru_cache(maxsize=8)
def _vignetting_map_cached(config: VignettingConfig) -> np.ndarray:
    ix, iy = np.indices(instrument.FRAME_SHAPE)
    out = vignetting(ix, iy, config).astype(np.float32)
    out.flags.writeable = False
    return out


def vignetting_map(config: VignettingConfig = VignettingConfig()) -> np.ndarray:
    """V at every pixel centre, float32 array of shape (256, 330), read-only (cached)."""
    return _vignetting_map_cached(config)


@dataclasses.dataclass(frozen=True)
class BackgroundConfig:
    """Fixed-noise model and per-frame random noise (see the module docstring).

    Attributes
    ----------
    bias : float
        Electronic level, counts; not shaded.
    offset : float
        Mean sky (atmospheric reflection) level, counts. Shaded by the lens hood.
    gradient : float
        Peak-to-peak amplitude of the smooth atmospheric-reflection gradient, counts.
    gradient_angle_deg : float
        Direction of the gradient's increase in the (x, y) plane, degrees from +x.
    gradient_curvature : float
        Weight of the quadratic term relative to the linear one (0 = a plane).
    pattern_sigma : float
        Standard deviation of the per-pixel fixed pattern, counts.
    pattern_seed : int
        Seed of the fixed pattern and the hot pixels (the detector, not the sequence).
    hot_pixels : int
        Number of hot pixels (constant over frames, in the fixed pattern).
    hot_counts : tuple of float
        Range (low, high) of the hot pixels' excess, counts.
    sigma_n : float
        Standard deviation of the zero-mean Gaussian white noise of each frame, counts.
    cosmic_rays : int
        Number of single-frame impulse hits per sequence (1-3 pixel blobs).
    cosmic_counts : tuple of float
        Range (low, high) of the impulse hits' peak, counts.
    quantize : bool
        Round to integers and return uint16 frames (True), or return float32 frames.
    saturation : float
        ADC full scale, counts (12 bits: 4095); values are clipped to [0, saturation].
    vignetting : VignettingConfig
        Lens-hood shading.
    """

    bias: float = 20.0
    offset: float = 180.0
    gradient: float = 40.0
    gradient_angle_deg: float = 60.0
    gradient_curvature: float = 0.3
    pattern_sigma: float = 3.0
    pattern_seed: int = 2017
    hot_pixels: int = 0
    hot_counts: tuple[float, float] = (300.0, 2000.0)
    sigma_n: float = 2.0
    cosmic_rays: int = 0
    cosmic_counts: tuple[float, float] = COSMIC_COUNTS
    quantize: bool = True
    saturation: float = float(instrument.SATURATION_COUNTS)
    vignetting: VignettingConfig = VignettingConfig()

    def __post_init__(self) -> None:
        for name in ("bias", "offset", "gradient", "pattern_sigma", "sigma_n"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"BackgroundConfig.{name} must be finite and >= 0, got {value}")
        for name in ("hot_pixels", "cosmic_rays"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"BackgroundConfig.{name} must be >= 0")
        if self.saturation <= 0:
            raise ValueError("BackgroundConfig.saturation must be positive")
        # Tuples keep the config hashable: it is the cache key of the fixed background.
        for name in ("hot_counts", "cosmic_counts"):
            object.__setattr__(self, name, tuple(float(v) for v in getattr(self, name)))

    @classmethod
    def noiseless(cls, **changes: object) -> BackgroundConfig:
        """Stars only (for tests): no bias, offset, gradient, pattern, noise, shading, rounding."""
        base = dict(bias=0.0, offset=0.0, gradient=0.0, pattern_sigma=0.0, sigma_n=0.0,
                    quantize=False, vignetting=VignettingConfig(enabled=False))
        base.update(changes)
        return cls(**base)  # type: ignore[arg-type]

    def fixed_key(self) -> BackgroundConfig:
        """The same config with the per-frame fields zeroed: the cache key of the fixed part."""
        return dataclasses.replace(self, sigma_n=0.0, cosmic_rays=0, quantize=True)


def gradient_map(config: BackgroundConfig) -> np.ndarray:
    """Smooth atmospheric-reflection gradient G(x, y) in [0, gradient] counts, shape (256, 330).

    G is a linear ramp along ``gradient_angle_deg`` plus a quadratic term, normalised to the
    peak-to-peak amplitude ``gradient``. Low order on purpose: the real reflection varies on
    the scale of the Earth disk, far larger than the frame.
    """
    cx, cy = instrument.CENTER_XY
    ix, iy = np.indices(instrument.FRAME_SHAPE, dtype=float)
    theta = np.radians(config.gradient_angle_deg)
    s = np.cos(theta) * (ix - cx) / cx + np.sin(theta) * (iy - cy) / cy
    g = s + config.gradient_curvature * s * s
    span = g.max() - g.min()
    return config.gradient * (g - g.min()) / (span if span > 0 else 1.0)


@functools.lru_cache(maxsize=8)
def _fixed_background_cached(config: BackgroundConfig) -> np.ndarray:
    rng = np.random.default_rng(config.pattern_seed)
    v = vignetting_map(config.vignetting).astype(float)
    sky = v * (config.offset + gradient_map(config))
    pattern = rng.standard_normal(instrument.FRAME_SHAPE) * config.pattern_sigma
    if config.hot_pixels:
        flat = rng.choice(sky.size, size=int(config.hot_pixels), replace=False)
        lo, hi = config.hot_counts
        pattern.flat[flat] += rng.uniform(lo, hi, size=flat.size)
    out = (config.bias + sky + pattern).astype(np.float32)
    out.flags.writeable = False
    return out


def fixed_background(config: BackgroundConfig = BackgroundConfig()) -> np.ndarray:
    """The fixed background B(x, y), float32 of shape (256, 330), counts, read-only (cached).

    Depends only on the fixed-noise fields of ``config`` (not on ``sigma_n`` nor the sequence
    seed), so it is identical for every frame and every sequence of the same detector.
    """
    return _fixed_background_cached(config.fixed_key())


def white_noise(
    shape: tuple[int, ...], sigma: float | np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """A float32 cube of zero-mean Gaussian white noise N(0, sigma), counts.

    Parameters
    ----------
    shape : tuple of int
        Cube shape, normally (C, 256, 330).
    sigma : float or ndarray
        Standard deviation, counts; an array broadcastable to ``shape`` gives a per-pixel sigma
        (the stray-light shot noise). sigma = 0 gives zeros without drawing.
    rng : numpy.random.Generator

    Returns
    -------
    ndarray, float32
    """
    if np.ndim(sigma) == 0 and float(sigma) == 0.0:
        return np.zeros(shape, dtype=np.float32)
    # float32 draws are about twice as fast as float64 and exact enough for counts.
    noise = rng.standard_normal(shape, dtype=np.float32)
    noise *= np.asarray(sigma, dtype=np.float32)
    return noise


#: Range of an impulse hit's other pixels, as fractions of its first pixel's peak.
_BLOB_TAIL = (0.3, 0.8)
#: Pixel offsets of the impulse-hit blob shapes (1, 2 or 3 pixels).
_BLOBS: tuple[tuple[tuple[int, int], ...], ...] = (
    ((0, 0),),
    ((0, 0), (1, 0)),
    ((0, 0), (0, 1)),
    ((0, 0), (1, 0), (0, 1)),
    ((0, 0), (1, 0), (1, 1)),
)


def add_cosmic_rays(
    frames: np.ndarray,
    count: int,
    rng: np.random.Generator,
    counts: tuple[float, float] = COSMIC_COUNTS,
) -> list[dict[str, float]]:
    """Add ``count`` single-frame impulse hits (cosmic rays) to ``frames`` in place.

    Each hit is a blob of 1-3 pixels in one frame only, its first pixel at a peak drawn
    uniformly from ``counts`` and the others at 30-80 % of it. Hits are not shaded by the lens
    hood: they strike the detector directly.

    Returns
    -------
    list of dict
        ``{"frame", "x", "y", "peak"}`` of each hit (for the truth's parameters).
    """
    n_frames, n_x, n_y = frames.shape
    hits = []
    for _ in range(int(count)):
        k = int(rng.integers(n_frames))
        i = int(rng.integers(n_x - 1))
        j = int(rng.integers(n_y - 1))
        peak = float(rng.uniform(*counts))
        blob = _BLOBS[int(rng.integers(len(_BLOBS)))]
        for n, (di, dj) in enumerate(blob):
            frames[k, i + di, j + dj] += peak if n == 0 else peak * rng.uniform(*_BLOB_TAIL)
        hits.append({"frame": k, "x": i, "y": j, "peak": round(peak, 3)})
    return hits


def digitize(frames: np.ndarray, *, quantize: bool = True,
             saturation: float = float(instrument.SATURATION_COUNTS)) -> np.ndarray:
    """The ADC: clip to [0, saturation] and, if ``quantize``, round to integers (uint16).

    Rounding adds a uniform error of about 1/sqrt(12) = 0.29 counts rms, on top of the white
    noise; ``quantize=False`` returns float32 frames without it. ``frames`` (float32) is
    overwritten.

    Returns
    -------
    ndarray
        uint16 cube when ``quantize``, else the clipped float32 cube.
    """
    if quantize:
        np.rint(frames, out=frames)
    np.clip(frames, 0.0, saturation, out=frames)
    return frames.astype(np.uint16) if quantize else frames
