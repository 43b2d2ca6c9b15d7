"""Point-spread functions of the simulator beyond the fit's 0.3 px Gaussian (issue 11, item 1).

The pipeline's fit assumes the pixel-integrated Gaussian of :mod:`giirs.psf`. Real optics are
not that: focus and temperature change the width, astigmatism makes it elliptical, scattering
adds a halo, and a circular aperture with a central obstruction gives an Airy pattern. Each
family here is a small frozen dataclass with its surface intensity I(u, v) per px^2 (unit
energy over the plane, u along x and v along y from the instantaneous centre):

* :class:`GaussianPsf` (``gaussian:SIGMA``): I = exp(-r^2 / 2 s^2) / (2 pi s^2).
* :class:`EllipticalPsf` (``elliptical:SA,SB,ANGLE``): standard deviations s_a along the axis at
  ANGLE degrees from +x towards +y and s_b across it.
* :class:`HaloPsf` (``halo:SC,SH,F``): core + halo as a sum of two Gaussians,
  (1 - F) G(s_c) + F G(s_h).
* :class:`MoffatPsf` (``moffat:ALPHA,BETA``): core + halo of Moffat (1969),
  I = (beta - 1) / (pi alpha^2) (1 + r^2 / alpha^2)^-beta, beta > 1.
* :class:`AiryPsf` (``airy:R0[,EPS]``): Fraunhofer pattern of an annular pupil (obstruction
  ratio EPS), I = k^2 (1 - eps^2) / (4 pi) a(v)^2 with v = k r, k = j_1,1 / R0 (j_1,1 = 3.8317,
  R0 the first dark ring of the unobstructed aperture, 1.22 lambda / D over the plate scale)
  and a(v) = [2 J1(v) / v - eps^2 2 J1(eps v) / (eps v)] / (1 - eps^2). We do not know
  GIIRS's optics well enough to derive R0, so it is a parameter; R0 = 0.87 px has the core
  width (FWHM 0.73 px) of the 0.3 px Gaussian (FWHM 0.71 px), i.e. lambda / D = 40 microrad at
  psi = 56 microrad/px (lambda = 10 um with D = 0.25 m, say).

Pixel integration (exact closed forms for the Gaussian sums, Gauss-Legendre quadrature for
the others, both with the exposure smear) is in :mod:`giirs.simulate.psf_render`.

The exposure smear is set in the scene (``SceneConfig.exposure``; ``giirs simulate --smear F``
sets tau = F / f, so 1 = the whole frame period, 0 = none). Energy beyond a family's stamp
(:attr:`reach_px`) is lost, as off the detector; for the Airy pattern, whose wings fall as
1 / r^3, that is ~1-2 % (the truth's per-frame flux records what was rendered).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, ClassVar

import numpy as np
from scipy.optimize import brentq
from scipy.special import j1

__all__ = [
    "GaussianPsf",
    "EllipticalPsf",
    "HaloPsf",
    "MoffatPsf",
    "AiryPsf",
    "PsfFamily",
    "FAMILIES",
    "SPEC_HELP",
    "PsfSpecError",
    "parse_psf_spec",
    "psf_from_dict",
]

#: Radius step of the tabulated Airy intensity, pixels (linear interpolation: error
#: h^2 / 8 max|I''| < 1e-6 per px^2; tabulating saves the Bessel functions at every node).
AIRY_TABLE_STEP_PX = 1e-3
#: The stamp of a Gaussian family reaches this many of its widest sigma (and the scene adds a
#: pixel), where a Gaussian's tail is below 1e-11 of its energy.
GAUSS_REACH_SIGMAS = 7.0
#: The Moffat stamp reaches the radius outside which this fraction of the energy lies.
MOFFAT_TAIL = 1e-4
#: The Airy stamp reaches this many first-zero radii R0 (energy beyond: ~2 / (pi v), ~1.5 %).
AIRY_REACH_ZEROS = 9.0
#: No stamp reaches farther than this, pixels (rendering cost grows with its area).
MAX_REACH_PX = 12.0
#: First zero of J1: the dark ring of the unobstructed Airy pattern is at v = J11.
J11 = 3.8317059702075125


class PsfSpecError(ValueError):
    """A ``--psf`` specification that cannot be read; the message says what is expected."""


class _Family:
    """Shared behaviour: dictionary form, spec text, stamp reach and width."""

    name: ClassVar[str]
    #: Names of the parameters in the order of the spec text.
    _params: ClassVar[tuple[str, ...]]
    #: How many trailing parameters a spec may leave out (they keep their defaults).
    _optional: ClassVar[int] = 0
    #: The parameters that are lengths (pixels): :meth:`scaled` multiplies them.
    _lengths: ClassVar[tuple[str, ...]] = ()

    def scaled(self, factor: float) -> Any:
        """The same PSF with every length multiplied by ``factor`` (a focus or width change)."""
        return dataclasses.replace(self, **{p: getattr(self, p) * factor for p in self._lengths})

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready ``{"family": name, <parameter>: value, ...}``."""
        return {"family": self.name, **{p: float(getattr(self, p)) for p in self._params}}

    @property
    def spec(self) -> str:
        """The ``--psf`` text of this PSF, e.g. ``"gaussian:0.3"``."""
        return f"{self.name}:" + ",".join(f"{getattr(self, p):g}" for p in self._params)

    def separable_terms(self) -> tuple[tuple[float, float, float], ...] | None:
        """(weight, sigma_x, sigma_y) of Gaussians aligned with the pixels that sum to this PSF,
        or None when it is not such a sum."""
        return None

    @property
    def reach_px(self) -> float:
        """Radius the rendered stamp covers around the centre, pixels."""
        raise NotImplementedError

    @property
    def scale_px(self) -> float:
        """Smallest length scale of the intensity, pixels (sets the quadrature step)."""
        raise NotImplementedError

    @property
    def fwhm_px(self) -> float:
        """Full width at half maximum of the intensity (geometric mean of the axes), pixels."""
        peak = float(self.intensity(np.zeros(1), np.zeros(1))[0])
        half = lambda r: float(self.intensity(np.array([r]), np.zeros(1))[0]) - 0.5 * peak  # noqa: E731
        return 2.0 * brentq(half, 1e-9, self.reach_px)

    @property
    def width_px(self) -> float:
        """The Gaussian sigma of the same FWHM (FWHM / 2.3548), pixels: one axis for all."""
        return self.fwhm_px / (2.0 * math.sqrt(2.0 * math.log(2.0)))

    def intensity(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Surface intensity at offsets (u, v) from the centre, per px^2 (unit energy)."""
        raise NotImplementedError


def _gauss2(u: np.ndarray, v: np.ndarray, sx: float, sy: float) -> np.ndarray:
    return np.exp(-0.5 * ((u / sx) ** 2 + (v / sy) ** 2)) / (2.0 * math.pi * sx * sy)


def _positive(name: str, **values: float) -> None:
    for key, value in values.items():
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name}: {key} must be a positive number, got {value}")


@dataclasses.dataclass(frozen=True)
class GaussianPsf(_Family):
    """Circular Gaussian of standard deviation ``sigma`` px (the fit's model, any width)."""

    sigma: float = 0.3
    name: ClassVar[str] = "gaussian"
    _params: ClassVar[tuple[str, ...]] = ("sigma",)
    _lengths: ClassVar[tuple[str, ...]] = ("sigma",)

    def __post_init__(self) -> None:
        _positive(self.name, sigma=self.sigma)

    def separable_terms(self):
        return ((1.0, self.sigma, self.sigma),)

    reach_px = property(lambda self: GAUSS_REACH_SIGMAS * self.sigma)
    scale_px = property(lambda self: self.sigma)
    fwhm_px = property(lambda self: 2.0 * math.sqrt(2.0 * math.log(2.0)) * self.sigma)

    def intensity(self, u, v):
        return _gauss2(u, v, self.sigma, self.sigma)


@dataclasses.dataclass(frozen=True)
class EllipticalPsf(_Family):
    """Elliptical Gaussian: ``sigma_a`` along the axis at ``angle`` deg from +x towards +y,
    ``sigma_b`` across it (astigmatism, a tilted focal plane)."""

    sigma_a: float = 0.35
    sigma_b: float = 0.25
    angle: float = 30.0
    name: ClassVar[str] = "elliptical"
    _params: ClassVar[tuple[str, ...]] = ("sigma_a", "sigma_b", "angle")
    _lengths: ClassVar[tuple[str, ...]] = ("sigma_a", "sigma_b")

    def __post_init__(self) -> None:
        _positive(self.name, sigma_a=self.sigma_a, sigma_b=self.sigma_b)
        if not math.isfinite(self.angle):
            raise ValueError(f"{self.name}: angle must be finite, got {self.angle}")

    def separable_terms(self):
        turns = self.angle / 90.0
        if turns != round(turns):
            return None
        a, b = (self.sigma_a, self.sigma_b) if round(turns) % 2 == 0 else (self.sigma_b,
                                                                          self.sigma_a)
        return ((1.0, a, b),)

    reach_px = property(lambda self: GAUSS_REACH_SIGMAS * max(self.sigma_a, self.sigma_b))
    scale_px = property(lambda self: min(self.sigma_a, self.sigma_b))
    fwhm_px = property(lambda self: 2.0 * math.sqrt(2.0 * math.log(2.0) * self.sigma_a
                                                    * self.sigma_b))

    def intensity(self, u, v):
        c, s = math.cos(math.radians(self.angle)), math.sin(math.radians(self.angle))
        return _gauss2(c * u + s * v, -s * u + c * v, self.sigma_a, self.sigma_b)


@dataclasses.dataclass(frozen=True)
class HaloPsf(_Family):
    """Core + halo as two concentric Gaussians: (1 - ``fraction``) G(``sigma_core``) +
    ``fraction`` G(``sigma_halo``) (scattered light around a sharp core)."""

    sigma_core: float = 0.3
    sigma_halo: float = 1.2
    fraction: float = 0.1
    name: ClassVar[str] = "halo"
    _params: ClassVar[tuple[str, ...]] = ("sigma_core", "sigma_halo", "fraction")
    _lengths: ClassVar[tuple[str, ...]] = ("sigma_core", "sigma_halo")

    def __post_init__(self) -> None:
        _positive(self.name, sigma_core=self.sigma_core, sigma_halo=self.sigma_halo)
        if not 0.0 <= self.fraction < 1.0:
            raise ValueError(f"{self.name}: fraction must be in [0, 1), got {self.fraction}")

    def separable_terms(self):
        f = self.fraction
        return ((1.0 - f, self.sigma_core, self.sigma_core), (f, self.sigma_halo, self.sigma_halo))

    reach_px = property(lambda self: min(GAUSS_REACH_SIGMAS * max(self.sigma_core,
                                                                  self.sigma_halo),
                                         MAX_REACH_PX))
    scale_px = property(lambda self: min(self.sigma_core, self.sigma_halo))

    def intensity(self, u, v):
        f = self.fraction
        return ((1.0 - f) * _gauss2(u, v, self.sigma_core, self.sigma_core)
                + f * _gauss2(u, v, self.sigma_halo, self.sigma_halo))


@dataclasses.dataclass(frozen=True)
class MoffatPsf(_Family):
    """Moffat profile (1 + r^2 / ``alpha``^2)^-``beta``: a core with power-law wings."""

    alpha: float = 0.69
    beta: float = 3.0
    name: ClassVar[str] = "moffat"
    _params: ClassVar[tuple[str, ...]] = ("alpha", "beta")
    _lengths: ClassVar[tuple[str, ...]] = ("alpha",)

    def __post_init__(self) -> None:
        _positive(self.name, alpha=self.alpha)
        if not (math.isfinite(self.beta) and self.beta > 1.0):
            raise ValueError(f"{self.name}: beta must be > 1 (finite energy), got {self.beta}")

    @property
    def reach_px(self) -> float:
        # energy outside radius R: (1 + R^2 / alpha^2)^(1 - beta)
        r = self.alpha * math.sqrt(MOFFAT_TAIL ** (1.0 / (1.0 - self.beta)) - 1.0)
        return min(max(r, 4.0 * self.alpha), MAX_REACH_PX)

    scale_px = property(lambda self: self.alpha / math.sqrt(self.beta))
    fwhm_px = property(lambda self: 2.0 * self.alpha * math.sqrt(2.0 ** (1.0 / self.beta) - 1.0))

    def intensity(self, u, v):
        a2 = self.alpha**2
        return (self.beta - 1.0) / (math.pi * a2) * (1.0 + (u * u + v * v) / a2) ** -self.beta


@dataclasses.dataclass(frozen=True)
class AiryPsf(_Family):
    """Diffraction by a circular aperture with a central obstruction: first dark ring of the
    unobstructed pattern at ``first_zero`` px, obstruction ratio ``obstruction`` (0..1)."""

    first_zero: float = 0.87
    obstruction: float = 0.0
    name: ClassVar[str] = "airy"
    _params: ClassVar[tuple[str, ...]] = ("first_zero", "obstruction")
    _lengths: ClassVar[tuple[str, ...]] = ("first_zero",)
    _optional: ClassVar[int] = 1

    def __post_init__(self) -> None:
        _positive(self.name, first_zero=self.first_zero)
        if not 0.0 <= self.obstruction < 1.0:
            raise ValueError(f"{self.name}: obstruction must be in [0, 1), got "
                             f"{self.obstruction}")

    reach_px = property(lambda self: min(AIRY_REACH_ZEROS * self.first_zero, MAX_REACH_PX))
    scale_px = property(lambda self: 0.5 * math.pi * self.first_zero / J11)

    def intensity(self, u, v):
        return self.radial(np.hypot(u, v))

    def fast_intensity(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """:meth:`intensity` interpolated in a table of the radial profile (for rendering)."""
        r, table = _airy_table(self)
        return np.interp(np.hypot(u, v), r, table)

    def radial(self, r: np.ndarray) -> np.ndarray:
        """Intensity at radius ``r`` px, per px^2."""
        k, eps = J11 / self.first_zero, self.obstruction
        x = k * np.asarray(r, dtype=float)
        safe = np.where(x > 0, x, 1.0)
        amp = np.where(x > 0, 2.0 * j1(safe) / safe, 1.0)  # 2 J1(v) / v -> 1 at v = 0
        if eps > 0:
            ex = eps * safe
            amp = amp - eps**2 * np.where(x > 0, 2.0 * j1(ex) / ex, 1.0)
            amp = amp / (1.0 - eps**2)
        return k * k * (1.0 - eps**2) / (4.0 * math.pi) * amp * amp


@functools.lru_cache(maxsize=16)
def _airy_table(family: AiryPsf) -> tuple[np.ndarray, np.ndarray]:
    """Radii (to beyond the stamp's corners) and the Airy intensity there."""
    r = np.arange(0.0, math.sqrt(2.0) * (family.reach_px + 2.0), AIRY_TABLE_STEP_PX)
    return r, family.radial(r)


PsfFamily = GaussianPsf | EllipticalPsf | HaloPsf | MoffatPsf | AiryPsf
#: The families by name (the spec's prefix and the dictionary's ``family``).
FAMILIES: dict[str, type] = {c.name: c for c in (GaussianPsf, EllipticalPsf, HaloPsf,
                                                  MoffatPsf, AiryPsf)}
#: What ``--psf`` accepts (for help texts and errors).
SPEC_HELP = ("gaussian:SIGMA | elliptical:SIGMA_A,SIGMA_B,ANGLE_DEG | halo:SIGMA_CORE,"
             "SIGMA_HALO,FRACTION | moffat:ALPHA,BETA | airy:FIRST_ZERO_PX[,OBSTRUCTION] "
             "(lengths in pixels)")


def parse_psf_spec(text: str) -> PsfFamily:
    """The PSF of a ``--psf`` text such as ``gaussian:0.25`` or ``elliptical:0.35,0.25,30``.

    Raises
    ------
    PsfSpecError
        Unknown family, wrong number of parameters, a non-number or an invalid value; the
        message quotes the text and says what is expected.
    """
    name, _, args = text.strip().partition(":")
    family = FAMILIES.get(name.strip().lower())
    if family is None:
        raise PsfSpecError(f"unknown PSF family {name!r} in {text!r}; expected {SPEC_HELP}")
    fields = list(family._params)
    n_required = len(fields) - family._optional
    parts = args.split(",") if args.strip() else []
    if not n_required <= len(parts) <= len(fields):
        n = f"{n_required}" if not family._optional else f"{n_required} to {len(fields)}"
        raise PsfSpecError(f"{text!r}: {name} takes {n} parameter(s) "
                           f"({', '.join(fields)}); expected {SPEC_HELP}")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise PsfSpecError(f"{text!r}: parameters must be numbers; expected {SPEC_HELP}") \
            from None
    try:
        return family(**dict(zip(fields, values, strict=False)))
    except ValueError as exc:
        raise PsfSpecError(f"{text!r}: {exc}") from None


def psf_from_dict(data: dict[str, Any]) -> PsfFamily:
    """The PSF of :meth:`to_dict` data (e.g. read back from a truth sidecar)."""
    if not isinstance(data, dict) or data.get("family") not in FAMILIES:
        raise ValueError(f"not a PSF dictionary (family one of {sorted(FAMILIES)}): {data!r}")
    family = FAMILIES[data["family"]]
    names = {f.name for f in dataclasses.fields(family)}
    extra = set(data) - names - {"family"}
    if extra:
        raise ValueError(f"{data['family']} PSF has no parameter(s) {sorted(extra)}")
    return family(**{k: float(v) for k, v in data.items() if k in names})
