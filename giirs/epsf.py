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
from typing import Any

import numpy as np

__all__ = ["EffectivePsf", "cubic_basis", "lattice_basis", "gaussian_epsf", "OVERSAMPLING",
           "HALF_SIZE_PX", "RENDER_STEP_PX"]

#: Knots per pixel: 5 left a 0.3 px Gaussian's effective PSF 2e-3 of its peak off and biased
#: the brightest stars by ~2e-4 px (2x their bound at sigma_n = 0); 8 brings them to ~1.1x.
OVERSAMPLING = 8
#: E vanishes beyond +-HALF_SIZE_PX: the PSF fit's region reaches 3.5 px from the star across
#: the track and the smeared spot ~3 px along it.
HALF_SIZE_PX = 4.0
#: Sampling step of an optical PSF rendered into an effective PSF, pixels (its narrowest
#: Gaussian, 0.2 px, is then sampled at 10 points per sigma).
RENDER_STEP_PX = 0.02
#: Plausible file values (the coefficients come from outside: checked before use).
OVERSAMPLING_RANGE, HALF_SIZE_RANGE = (1, 20), (1.0, 10.0)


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


@dataclasses.dataclass(frozen=True)
class EffectivePsf:
    """An effective PSF E(u, v): B-spline coefficients on a square of knots.

    Attributes
    ----------
    coefficients : tuple of tuple of float
        C_ab, shape (n, n) with n = 2 half_size oversampling - 3; first index along x (the
        drift), second along y. Plain tuples, so that the configuration holding them stays
        frozen, hashable and JSON-ready.
    oversampling : int
        Knots per pixel.
    half_size : float
        E vanishes beyond +-half_size pixels on either axis.
    """

    coefficients: tuple[tuple[float, ...], ...]
    oversampling: int = OVERSAMPLING
    half_size: float = HALF_SIZE_PX

    def __post_init__(self) -> None:
        if isinstance(self.oversampling, bool) or not isinstance(self.oversampling, int) \
                or not OVERSAMPLING_RANGE[0] <= self.oversampling <= OVERSAMPLING_RANGE[1]:
            raise ValueError(f"oversampling must be an integer in {OVERSAMPLING_RANGE}, "
                             f"got {self.oversampling!r}")
        if not (isinstance(self.half_size, int | float) and not isinstance(self.half_size, bool)
                and HALF_SIZE_RANGE[0] <= self.half_size <= HALF_SIZE_RANGE[1]):
            raise ValueError(f"half_size must be {HALF_SIZE_RANGE[0]}..{HALF_SIZE_RANGE[1]} px, "
                             f"got {self.half_size!r}")
        knots = 2.0 * self.half_size * self.oversampling
        if abs(knots - round(knots)) > 1e-9:
            raise ValueError("half_size must be a whole number of knot spacings")
        n = int(round(knots)) - 3
        try:
            c = np.array(self.coefficients, dtype=float)
        except (TypeError, ValueError):
            raise ValueError("coefficients must be a square table of numbers") from None
        if c.shape != (n, n) or not np.all(np.isfinite(c)):
            raise ValueError(f"coefficients must be a finite {n} x {n} table for oversampling "
                             f"{self.oversampling} and half_size {self.half_size}, got shape "
                             f"{c.shape}")
        if not c.sum() > 0:
            raise ValueError("coefficients must have a positive sum (the PSF's energy)")
        c.flags.writeable = False
        object.__setattr__(self, "coefficients", tuple(map(tuple, c.tolist())))
        object.__setattr__(self, "_c", c)  # the array, for evaluation (not a field)

    @classmethod
    def from_array(cls, c: np.ndarray, oversampling: int = OVERSAMPLING,
                   half_size: float = HALF_SIZE_PX) -> EffectivePsf:
        return cls(tuple(map(tuple, np.asarray(c, float).tolist())), oversampling, half_size)

    @property
    def array(self) -> np.ndarray:
        """C_ab as a read-only array."""
        return self._c

    @property
    def spacing(self) -> float:
        """Knot spacing, pixels."""
        return 1.0 / self.oversampling

    @property
    def centres(self) -> np.ndarray:
        """Centre of each basis function, pixels (the same on both axes)."""
        return -self.half_size + self.spacing * (np.arange(self._c.shape[0]) + 2.0)

    def basis(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """B_a(u) and dB_a/du, shape u.shape + (n,) (:func:`cubic_basis`)."""
        return cubic_basis(u, self.spacing, self.half_size, self._c.shape[0])

    def __call__(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """E at offsets (u, v) from the star (broadcast), per unit energy."""
        u, v = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float))
        bu, _ = self.basis(u)
        bv, _ = self.basis(v)
        return np.einsum("...a,ab,...b->...", bu, self._c, bv)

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
        knots = (self.spacing, self.half_size, self._c.shape[0])
        bx, dbx = lattice_basis(rows[0] - np.asarray(xc, float).ravel(), rows.size, *knots)
        by, dby = lattice_basis(cols[0] - np.asarray(yc, float).ravel(), cols.size, *knots)
        n, w, count = by.shape
        # U = By C^T as one matrix product over every frame's columns, then per frame
        # Bx U^T: the cheapest order for a region longer than it is wide
        u = (by.reshape(-1, count) @ self._c.T).reshape(n, w, count).transpose(0, 2, 1)
        du = (dby.reshape(-1, count) @ self._c.T).reshape(n, w, count).transpose(0, 2, 1)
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
        return float(self._c.sum()) * self.spacing**2

    def centroid(self) -> tuple[float, float]:
        """(u, v) centroid of E, pixels: where the star is by this module's convention."""
        c, centres = self._c, self.centres
        total = float(c.sum())
        return float(centres @ c.sum(axis=1)) / total, float(c.sum(axis=0) @ centres) / total

    def normalised(self) -> EffectivePsf:
        """The same shape with unit integral."""
        return EffectivePsf.from_array(self._c / self.integral(), self.oversampling,
                                       self.half_size)

    def to_dict(self) -> dict[str, Any]:
        return {"oversampling": self.oversampling, "half_size": self.half_size,
                "coefficients": [list(row) for row in self.coefficients]}

    @classmethod
    def from_dict(cls, doc: Any) -> EffectivePsf:
        """The ePSF a :meth:`to_dict` document describes (ValueError naming what is wrong)."""
        if not isinstance(doc, Mapping):
            raise ValueError(f"an effective PSF must be an object, got {type(doc).__name__}")
        unknown = sorted(set(doc) - {"oversampling", "half_size", "coefficients"})
        if unknown:
            raise ValueError(f"unknown effective-PSF key(s): {', '.join(map(repr, unknown))}")
        rows = doc.get("coefficients")
        if not isinstance(rows, list | tuple) or not all(isinstance(r, list | tuple) for r in rows):
            raise ValueError("coefficients must be a list of rows")
        if any(isinstance(v, bool) or not isinstance(v, int | float) for r in rows for v in r):
            raise ValueError("coefficients must be numbers")
        return cls(tuple(tuple(float(v) for v in r) for r in rows),
                   doc.get("oversampling", OVERSAMPLING), doc.get("half_size", HALF_SIZE_PX))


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
