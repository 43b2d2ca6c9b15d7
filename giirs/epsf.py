"""The effective PSF: a star's pixel values as a smooth function of where it sits in the pixel.

Anderson & King (PASP 112, 2000) model a detector's star images not by the optics' PSF but by
the *effective* PSF: E(u, v) is the fraction of a star's energy that falls into a pixel whose
centre lies (u, v) pixels from the star. Pixel integration (and here the drift during the
exposure, along x) is already inside E, so a fit that evaluates E at each pixel's offset
(``PsfFitConfig.epsf``, :meth:`EffectivePsf.stamps`) fits any optics, an ellipse at an angle
as easily as a Gaussian. :meth:`EffectivePsf.from_intensity` makes E from an optical PSF.

Here E is a tensor product of uniform cubic B-splines with ``oversampling`` knots per pixel on
[-R, R]^2 (R = ``half_size``), using only the basis functions that lie wholly inside it, so
that E and its gradient fall continuously to zero at the edge and vanish beyond:

    E(u, v) = sum_ab C_ab B_a(u) B_b(v).

Its integral is h^2 sum C_ab and its centroid sum C_ab (u_a, v_b) / sum C_ab (h the knot
spacing, u_a the centre of basis a: uniform B-splines are symmetric about their centres), both
exact.

What E cannot be here is measured freely from the sequences (Anderson & King's iteration):
a track keeps one y phase, and an E whose y profile is warped by any shift periodic in the y
phase fits every star as well with its y position moved by that shift (docs/psf.md), so
stars of one y phase each do not determine E's y profile. A calibration measures the
parameters of a family instead (:mod:`giirs.psf_calibration`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from collections.abc import Sequence as Seq
from typing import Any

import numpy as np

__all__ = ["EffectivePsf", "HeldPsf", "cubic_basis", "lattice_basis", "gaussian_epsf",
           "mixture_epsf", "OVERSAMPLING", "HALF_SIZE_PX", "RENDER_STEP_PX", "MAX_RADIAL_WEIGHT"]

#: Knots per pixel: enough that the brightest stars' representation bias stays below their
#: bound at sigma_n = 0 (5 knots were 2x it, docs/psf.md).
OVERSAMPLING = 8
#: E vanishes beyond +-HALF_SIZE_PX: the PSF fit's region reaches 3.5 px from the star across
#: the track and the smeared spot ~3 px along it.
HALF_SIZE_PX = 4.0
#: Sampling step of an optical PSF rendered into an effective PSF, pixels (its narrowest
#: Gaussian, 0.2 px, is then sampled at 10 points per sigma).
RENDER_STEP_PX = 0.02
#: Plausible drift smear of a held PSF, pixels (beyond, the file is taken as corrupt).
SMEAR_RANGE_PX = (0.0, 5.0)
#: Plausible widths of a held PSF's Gaussians, pixels.
WIDTH_RANGE_PX = (0.02, 5.0)
#: Weights of a radial profile beyond this (in magnitude) are a profile run away, not a PSF.
MAX_RADIAL_WEIGHT = 20.0


def _pieces(u: np.ndarray, spacing: float, half_size: float, count: int | None,
            derivative: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """For each position: the first of its four basis functions (a = m - 3 on the knot
    interval [m, m + 1); some may fall outside 0..count - 1), their values and derivatives,
    shape (4, P) (zero outside the square; ``count`` None: no square, every position's
    pieces). Written op by op into preallocated rows: this is
    the PSF fit's hot loop, where numpy's per-call overhead dominates."""
    flat = np.asarray(u, float).ravel()
    s = (flat + half_size) * (1.0 / spacing)
    m = np.floor(s)
    f = s - m
    g = 1.0 - f
    f2 = f * f
    vals = np.empty((4, flat.size))
    np.multiply(g * g, g, out=vals[0])
    vals[1] = (3.0 * f - 6.0) * f2 + 4.0
    vals[2] = ((3.0 - 3.0 * f) * f + 3.0) * f + 1.0
    np.multiply(f2, f, out=vals[3])
    vals *= 1.0 / 6.0
    ders = None
    if derivative:
        ders = np.empty((4, flat.size))
        np.multiply(g * g, -0.5, out=ders[0])
        ders[1] = (1.5 * f - 2.0) * f
        ders[2] = (1.0 - 1.5 * f) * f + 0.5
        np.multiply(f2, 0.5, out=ders[3])
        ders *= 1.0 / spacing
    outside = None if count is None else (s < 0.0) | (m >= count + 3)
    if outside is not None and outside.any():
        vals[:, outside] = 0.0
        if ders is not None:
            ders[:, outside] = 0.0
        m[outside] = 0.0
    return m.astype(np.intp) - 3, vals, ders


def cubic_basis(u: np.ndarray, spacing: float, half_size: float, count: int
                ) -> tuple[np.ndarray, np.ndarray]:
    """Uniform cubic B-spline basis on [-half_size, half_size] and its derivative.

    The closed form of ``scipy.interpolate.BSpline.design_matrix`` for uniform knots
    -half_size + m h (the tests hold it to scipy), restricted to the ``count`` basis functions
    wholly inside the interval: a dense matrix, ~20x faster on the fit's hot path.

    Parameters
    ----------
    u : ndarray
        Positions, pixels (outside the interval every basis function is zero).
    spacing : float
        Knot spacing h, pixels.
    half_size : float
    count : int
        Basis functions, 2 half_size / h - 3.

    Returns
    -------
    values, derivatives : ndarray, shape u.shape + (count,)
        B_a(u) and dB_a/du (per pixel).
    """
    first, vals, ders = _pieces(u, spacing, half_size, count)
    # scattered into count + 6 columns, the 3 beyond either end dropped
    width = count + 6
    index = (first + 3 + np.arange(first.size) * width) + np.arange(4)[:, None]
    out_v = np.zeros((first.size, width))
    out_d = np.zeros((first.size, width))
    out_v.ravel()[index] = vals
    out_d.ravel()[index] = ders
    shape = np.shape(u) + (count,)
    return out_v[:, 3:-3].reshape(shape), out_d[:, 3:-3].reshape(shape)


def lattice_basis(first: np.ndarray, pixels: int, spacing: float, half_size: float,
                  count: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`cubic_basis` at the offsets ``first_i + k`` (k = 0 .. pixels - 1) of a row of
    pixels from each of n stars: the offsets of a row share their sub-knot phase, so the four
    pieces are computed once a star and shifted by ``1 / spacing`` columns a pixel.

    Returns
    -------
    values, derivatives : ndarray, shape (n, pixels, count)
    """
    step = 1.0 / spacing
    if abs(step - round(step)) > 1e-9:
        raise ValueError("a pixel must be a whole number of knot spacings")
    first_knot, vals, ders = _pieces(first, spacing, half_size, None)
    n = first_knot.size
    start = (first_knot + 3)[:, None] + int(round(step)) * np.arange(pixels)  # (n, pixels)
    width = count + 10  # count + 6 columns, then 4 where pieces beyond the square are dumped
    start = np.where((start >= 0) & (start < count + 3), start, count + 6)
    index = ((np.arange(n * pixels) * width).reshape(n, pixels) + start)[:, :, None] \
        + np.arange(4)
    out_v = np.zeros((n, pixels, width))
    out_d = np.zeros((n, pixels, width))
    out_v.ravel()[index] = vals.T[:, None, :]
    out_d.ravel()[index] = ders.T[:, None, :]
    return out_v[:, :, 3:count + 3], out_d[:, :, 3:count + 3]


@dataclasses.dataclass(frozen=True, eq=False)
class EffectivePsf:
    """An effective PSF E(u, v): B-spline coefficients on a square of knots (what the fit
    evaluates; a configuration carries the :class:`HeldPsf` it is rendered from).

    Attributes
    ----------
    coefficients : ndarray, shape (n, n)
        C_ab with n = 2 half_size oversampling - 3; first index along x (the drift), second
        along y (read-only).
    oversampling : int
        Knots per pixel.
    half_size : float
        E vanishes beyond +-half_size pixels on either axis.
    """

    coefficients: np.ndarray
    oversampling: int = OVERSAMPLING
    half_size: float = HALF_SIZE_PX

    def __post_init__(self) -> None:
        n = int(round(2.0 * self.half_size * self.oversampling)) - 3
        c = np.array(self.coefficients, dtype=float)
        if c.shape != (n, n) or not np.all(np.isfinite(c)) or not c.sum() > 0:
            raise ValueError(f"coefficients must be a finite {n} x {n} table of positive sum "
                             f"for oversampling {self.oversampling} and half_size "
                             f"{self.half_size}, got shape {c.shape}")
        c.flags.writeable = False
        object.__setattr__(self, "coefficients", c)

    @classmethod
    def from_array(cls, c: np.ndarray, oversampling: int = OVERSAMPLING,
                   half_size: float = HALF_SIZE_PX) -> EffectivePsf:
        return cls(np.asarray(c, float), oversampling, half_size)

    @property
    def spacing(self) -> float:
        """Knot spacing, pixels."""
        return 1.0 / self.oversampling

    @property
    def centres(self) -> np.ndarray:
        """Centre of each basis function, pixels (the same on both axes)."""
        return -self.half_size + self.spacing * (np.arange(self.coefficients.shape[0]) + 2.0)

    def basis(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """B_a(u) and dB_a/du, shape u.shape + (n,) (:func:`cubic_basis`)."""
        return cubic_basis(u, self.spacing, self.half_size, self.coefficients.shape[0])

    def __call__(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """E at offsets (u, v) from the star (broadcast), per unit energy."""
        u, v = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float))
        bu, _ = self.basis(u)
        bv, _ = self.basis(v)
        return np.einsum("...a,ab,...b->...", bu, self.coefficients, bv)

    def stamps(self, xc: np.ndarray, yc: np.ndarray, rows: np.ndarray, cols: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """E of the pixels of a region for a star at (xc_i, yc_i) in every frame i, and its
        derivatives along the star's x and y.

        Parameters
        ----------
        xc, yc : ndarray, shape (n,)
            The star's position in each frame, pixels.
        rows, cols : ndarray, shape (h,), (w,)
            Detector x of the region's rows and y of its columns (pixel centres, consecutive).

        Returns
        -------
        model, d_x, d_y : ndarray, shape (n, h, w)
        """
        knots = (self.spacing, self.half_size, self.coefficients.shape[0])
        bx, dbx = lattice_basis(rows[0] - np.asarray(xc, float).ravel(), rows.size, *knots)
        by, dby = lattice_basis(cols[0] - np.asarray(yc, float).ravel(), cols.size, *knots)
        n, w, count = by.shape
        # U = By C^T as one matrix product over every frame's columns, then per frame
        # Bx U^T: the cheapest order for a region longer than it is wide
        u = (by.reshape(-1, count) @ self.coefficients.T).reshape(n, w, count).transpose(0, 2, 1)
        du = (dby.reshape(-1, count) @ self.coefficients.T).reshape(n, w, count).transpose(0, 2, 1)
        # the offsets are pixel minus star: a move of the star is minus a move of the offset
        return bx @ u, -(dbx @ u), -(bx @ du)

    @classmethod
    def from_intensity(cls, intensity: Any, smear_px: float, *, oversampling: int = OVERSAMPLING,
                       half_size: float = HALF_SIZE_PX, step_px: float = RENDER_STEP_PX
                       ) -> EffectivePsf:
        """The effective PSF of an optical PSF: its intensity integrated over a pixel and
        the drift of ``smear_px`` along x, then fitted by the B-splines.

        The intensity is sampled on a grid of ``step_px`` and box-filtered along each axis by
        differences of its cumulative sums (the pixel, and the smear along x: a box of
        non-integer width by linear interpolation of those sums); the result is E at the grid
        nodes, to which the coefficients are fitted by least squares.

        Parameters
        ----------
        intensity : callable
            I(u, v) per px^2 (unit energy over the plane), u along x, v along y, broadcasting.
        smear_px : float
            Motion along x during the exposure, pixels.
        """
        reach = half_size + 1.0 + 0.5 * abs(smear_px)
        n = int(math.ceil(reach / step_px))
        grid = step_px * np.arange(-n, n + 1)
        image = intensity(grid[:, None], grid[None, :]) * step_px**2
        image = _box(_box(image, 1.0, step_px, axis=0), 1.0, step_px, axis=1)
        if abs(smear_px) > step_px * 1e-3:
            image = _box(image, abs(smear_px), step_px, axis=0) * (step_px / abs(smear_px))
        # the coefficients of the nodes' values, axis by axis (the grid is a tensor product):
        # least squares C = B+ V B+^T, B the basis at the nodes, ~4 nodes a knot
        every = max(1, int(round(1.0 / (4 * oversampling * step_px))))
        sub = np.flatnonzero(np.abs(grid) < half_size)[::every]
        count = int(round(2.0 * half_size * oversampling)) - 3
        basis, _ = cubic_basis(grid[sub], 1.0 / oversampling, half_size, count)
        pinv = np.linalg.pinv(basis)
        return cls.from_array(pinv @ image[np.ix_(sub, sub)] @ pinv.T, oversampling, half_size)

    def integral(self) -> float:
        """Integral of E over the plane (1 for a normalised E)."""
        return float(self.coefficients.sum()) * self.spacing**2

    def centroid(self) -> tuple[float, float]:
        """(u, v) centroid of E, pixels: where the star is by this module's convention."""
        c, centres = self.coefficients, self.centres
        total = float(c.sum())
        return float(centres @ c.sum(axis=1)) / total, float(c.sum(axis=0) @ centres) / total

    def normalised(self) -> EffectivePsf:
        """The same shape with unit integral."""
        return EffectivePsf.from_array(self.coefficients / self.integral(), self.oversampling,
                                       self.half_size)


def _box(image: np.ndarray, width: float, step: float, axis: int) -> np.ndarray:
    """Sums of ``image`` over a centred window of ``width`` (in the units of ``step``, the
    sample spacing) along ``axis``: differences of the cumulative sum at +-width / 2,
    interpolated linearly between samples."""
    cum = np.concatenate([np.zeros_like(np.take(image, [0], axis=axis)),
                          np.cumsum(image, axis=axis)], axis=axis)
    n = image.shape[axis]
    # the cumulative sum's k-th entry is the sum below the sample edge (k - 0.5) step
    edges = np.arange(cum.shape[axis]) - 0.5
    centres = np.arange(n)

    def at(pos: np.ndarray) -> np.ndarray:
        pos = np.clip(pos, edges[0], edges[-1])
        k = np.clip(np.floor(pos - edges[0]).astype(int), 0, cum.shape[axis] - 2)
        w = (pos - edges[k]).reshape([-1 if a == axis else 1 for a in range(image.ndim)])
        lo, hi = np.take(cum, k, axis=axis), np.take(cum, k + 1, axis=axis)
        return lo + w * (hi - lo)

    half = 0.5 * width / step
    return at(centres + half) - at(centres - half)


@functools.lru_cache(maxsize=64)  # a radial profile's 12 rungs and a tilt's profile
def gaussian_epsf(sigma_x: float, sigma_y: float, correlation: float, smear_px: float
                  ) -> EffectivePsf:
    """The effective PSF of a Gaussian with correlated x and y: an ellipse at any angle.

    Parameters
    ----------
    sigma_x, sigma_y : float
        Standard deviations along x and y, pixels.
    correlation : float
        Their correlation coefficient, -1 < rho < 1 (rho = 0: the axis-aligned Gaussian).
    smear_px : float
        Drift along x during the exposure, pixels.
    """
    if not (sigma_x > 0 and sigma_y > 0 and -1.0 < correlation < 1.0):
        raise ValueError(f"need sigma_x, sigma_y > 0 and |correlation| < 1, got {sigma_x}, "
                         f"{sigma_y}, {correlation}")
    det = 1.0 - correlation * correlation
    norm = 1.0 / (2.0 * math.pi * sigma_x * sigma_y * math.sqrt(det))

    def intensity(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        a, b = u / sigma_x, v / sigma_y
        return norm * np.exp(-(a * a - 2.0 * correlation * a * b + b * b) / (2.0 * det))

    return EffectivePsf.from_intensity(intensity, smear_px)


def mixture_epsf(weights: Seq[float], smear_px: float, widths: Seq[float]) -> EffectivePsf:
    """The effective PSF of a circular sum of Gaussians, sum_j w_j G(s_j) (its coefficients
    linear in the weights, each Gaussian's rendered once, :func:`gaussian_epsf`)."""
    if len(weights) != len(widths):
        raise ValueError(f"{len(weights)} weights for {len(widths)} widths")
    coefficients = sum(float(w) * gaussian_epsf(float(s), float(s), 0.0, float(smear_px))
                       .coefficients for w, s in zip(weights, widths, strict=True))
    return EffectivePsf.from_array(coefficients)


@dataclasses.dataclass(frozen=True)
class HeldPsf:
    """An optical PSF the trajectory fit holds, by its effective PSF: what a configuration
    (``PsfFitConfig.epsf``) carries, a few numbers instead of the effective PSF's 61 x 61
    coefficients, which every process renders once and keeps (:meth:`effective`). Checked
    on construction: it may come from a calibration file or a task's JSON.

    Attributes
    ----------
    model : {"gaussian", "radial"}
        A Gaussian with correlated x and y (an ellipse at any angle), or a circular sum of
        Gaussians (giirs.radial_profile).
    smear_px : float
        Drift along x during the exposure, pixels (integrated into the effective PSF).
    sigma_x, sigma_y, correlation : float
        The Gaussian's widths (pixels) and x-y correlation.
    widths, weights : tuple of float
        The radial profile's Gaussians (pixels) and their weights (summing to 1).
    """

    model: str
    smear_px: float
    sigma_x: float = 0.0
    sigma_y: float = 0.0
    correlation: float = 0.0
    widths: tuple[float, ...] = ()
    weights: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        def number(name: str, value: Any, lo: float, hi: float) -> float:
            if isinstance(value, bool) or not isinstance(value, int | float) \
                    or not math.isfinite(value) or not lo <= value <= hi:
                raise ValueError(f"held PSF: {name} must be a number in {lo}..{hi}, "
                                 f"got {value!r}")
            return float(value)

        if self.model not in ("gaussian", "radial"):
            raise ValueError(f"held PSF: model must be 'gaussian' or 'radial', got "
                             f"{self.model!r}")
        object.__setattr__(self, "smear_px", number("smear_px", self.smear_px, *SMEAR_RANGE_PX))
        for name in ("widths", "weights"):  # (lists in a JSON form)
            if isinstance(getattr(self, name), list):
                object.__setattr__(self, name, tuple(getattr(self, name)))
        if self.model == "gaussian":
            if self.widths or self.weights:
                raise ValueError("held PSF: a Gaussian has no radial widths or weights")
            for name in ("sigma_x", "sigma_y"):
                object.__setattr__(self, name, number(name, getattr(self, name),
                                                      *WIDTH_RANGE_PX))
            object.__setattr__(self, "correlation",
                               number("correlation", self.correlation, -0.99, 0.99))
            return
        for name, rng in (("widths", WIDTH_RANGE_PX), ("weights",
                                                       (-MAX_RADIAL_WEIGHT, MAX_RADIAL_WEIGHT))):
            values = getattr(self, name)
            if not isinstance(values, list | tuple) or not 1 <= len(values) <= 30:
                raise ValueError(f"held PSF: {name} must be a list of 1-30 numbers")
            object.__setattr__(self, name, tuple(number(name, v, *rng) for v in values))
        if len(self.widths) != len(self.weights) or abs(sum(self.weights) - 1.0) > 1e-6:
            raise ValueError("held PSF: one weight per width, the weights summing to 1")

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> HeldPsf:
        """The held PSF a ``dataclasses.asdict`` mapping describes (ValueError naming what
        is wrong, unknown keys included)."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(doc) - names)
        if unknown:
            raise ValueError(f"held PSF: unknown key(s) {', '.join(map(repr, unknown))}")
        return cls(**doc)

    def effective(self) -> EffectivePsf:
        """The effective PSF (rendered on first use in a process, then kept)."""
        return _render(self)


@functools.lru_cache(maxsize=16)
def _render(held: HeldPsf) -> EffectivePsf:
    if held.model == "gaussian":
        return gaussian_epsf(held.sigma_x, held.sigma_y, held.correlation, held.smear_px)
    return mixture_epsf(held.weights, held.smear_px, held.widths)
