"""Apparent places of catalogue stars as seen by the geostationary instrument.

Convention (DESIGN.md section 2): the apparent direction of a star at ``DATE-OBS`` is its
catalogue position (ICRS, epoch J1991.25 for Hipparcos) moved by

1. space motion from the catalogue epoch to DATE-OBS (rigorous, :func:`erfa.pmsafe`, radial
   velocity 0 -- it is not in Hipparcos; the error is < 1 mas for every star),
2. parallax for the observer's barycentric position (at most 0.77"; tiny but free),
3. gravitational light deflection by the Sun (a few mas away from the Sun),
4. aberration for the observer's barycentric velocity = Earth's orbital velocity (annual
   aberration, up to 20.5") + the satellite's geocentric velocity (orbital aberration: a
   geostationary satellite co-rotates with the Earth, |v| = omega r = 3.07 km/s, up to 2.1"),

expressed on ICRS-aligned axes (no precession, no nutation): exactly astropy's GCRS frame with
``obsgeoloc``/``obsgeovel`` of the satellite. We evaluate it with the same ERFA routines astropy
uses (``apcs`` + ``atciqz``) but build the star-independent context once per (DATE-OBS,
longitude) and then transform any number of stars in one vectorised call (a field of tens of
stars in well under a millisecond, the whole equatorial band in a few ms). The test suite checks
the result against astropy's full ``SkyCoord.apply_space_motion(...).transform_to(GCRS(...))``
to better than 1 mas.

Detector scale: psi = 56 microrad = 11.55" per pixel, so annual aberration moves stars by up to
1.78 px and orbital aberration by up to 0.18 px (see :func:`effect_shifts` and docs/catalog.md).
"""

from __future__ import annotations

import functools
import re
import warnings
from collections.abc import Sequence

import erfa
import numpy as np
from astropy.time import Time

from giirs import instrument
from giirs.catalog.hipparcos import HIP2_EPOCH_JYEAR
from giirs.catalog.loaders import GuideCatalog

__all__ = [
    "ARCSEC_PER_PIXEL",
    "satellite_gcrs_posvel",
    "apparent_radec",
    "apparent_unit_vectors",
    "effect_shifts",
    "make_apparent_fn",
]

_MAS_TO_RAD = np.pi / (180.0 * 3600.0 * 1000.0)
#: Angular size of one detector pixel, arcseconds (psi = 56 microrad).
ARCSEC_PER_PIXEL: float = float(np.degrees(instrument.PIXEL_ANGLE_RAD) * 3600.0)

StarInput = GuideCatalog | Sequence[np.ndarray | float]


#: Earth's rotation rate, radians per second of UT1 (IERS: 1.00273781191135448 turns a day), the
#: rate astropy's ``EarthLocation.get_gcrs_posvel`` turns the satellite's position into velocity.
EARTH_ROTATION_RAD_S = 2.0 * np.pi * 1.00273781191135448 / 86400.0
_ISO_UTC = re.compile(r"^(\d{4})-(\d{2})-(\d{2})[T ](\d{2}):(\d{2}):(\d{2}(?:\.\d*)?)$")


def _utc_jd(date_obs: str | Time) -> tuple[float, float]:
    """The two-part Julian date of a UTC time: ERFA's calendar conversion for the ISO text of a
    DATE-OBS (a tenth of a millisecond instead of a quarter for astropy's ``Time``), astropy
    for anything else."""
    match = _ISO_UTC.match(date_obs.strip()) if isinstance(date_obs, str) else None
    if match is None:
        t = (date_obs if isinstance(date_obs, Time) else Time(date_obs, scale="utc")).utc
        return float(t.jd1), float(t.jd2)
    year, month, day, hour, minute = (int(v) for v in match.groups()[:5])
    return erfa.dtf2d("UTC", year, month, day, hour, minute, float(match.group(6)))


def _tt_tdb(utc1: float, utc2: float) -> tuple[float, float, float, float]:
    """TT and TDB two-part Julian dates of a UTC one; TDB - TT is ERFA's ``dtdb`` at the
    geocentre, as astropy's ``Time.tdb`` takes it without a location."""
    tt1, tt2 = erfa.taitt(*erfa.utctai(utc1, utc2))
    return tt1, tt2, tt1, tt2 + erfa.dtdb(tt1, tt2, 0.0, 0.0, 0.0, 0.0) / 86400.0


def satellite_gcrs_posvel(
    date_obs: str | Time, sat_lon_deg: float = instrument.FY4A_LONGITUDE_DEG
) -> tuple[np.ndarray, np.ndarray]:
    """Geocentric position and velocity of the geostationary satellite in GCRS.

    The satellite sits at r = 42 164 km above the equator at the sub-satellite longitude, fixed
    in ITRS. The IAU 2000B celestial-to-intermediate matrix (``erfa.c2i00b``: the pole to
    1 mas, 0.2 m at the satellite, in a seventh of the time of IAU 2006/2000A) and the
    Earth rotation angle (``erfa.era00``) turn it into GCRS, and its velocity is the Earth's
    rotation about the intermediate pole, omega x r (about 3.07 km/s): astropy's
    ``EarthLocation.get_gcrs_posvel`` in 0.15 ms instead of 2 ms, without its Earth
    orientation tables. UT1 is taken as UTC and the polar motion as zero: that turns the
    satellite about the pole by < 15" (< 1.5 km along its orbit, < 0.1 m/s; the difference to
    astropy is tested), which changes its aberration by < 1e-4" and the parallax of the
    nearest star by less, and keeps the pipeline offline for any date.

    Parameters
    ----------
    date_obs : str or Time
        Time (ISO string, UTC).
    sat_lon_deg : float
        Sub-satellite longitude, degrees east.

    Returns
    -------
    pos, vel : ndarray, shape (3,)
        GCRS position (m) and velocity (m/s).
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", erfa.ErfaWarning)  # "dubious year": future leap seconds
        utc1, utc2 = _utc_jd(date_obs)
        tt1, tt2, _, _ = _tt_tdb(utc1, utc2)
    return _satellite(tt1, tt2, utc1, utc2, sat_lon_deg)


def _satellite(tt1: float, tt2: float, ut1: float, ut2: float, sat_lon_deg: float
               ) -> tuple[np.ndarray, np.ndarray]:
    gcrs_to_cirs = erfa.c2i00b(tt1, tt2)
    gcrs_to_itrs = erfa.c2tcio(gcrs_to_cirs, erfa.era00(ut1, ut2), np.eye(3))
    lon = np.radians(sat_lon_deg)
    r = instrument.GEO_RADIUS_M
    pos = gcrs_to_itrs.T @ np.array([r * np.cos(lon), r * np.sin(lon), 0.0])
    # omega x r about the intermediate pole (the third row of the GCRS-to-CIRS matrix),
    # written out: np.cross's generality costs more than the rest of the function
    (px, py, pz), (kx, ky, kz) = pos, gcrs_to_cirs[2]
    vel = EARTH_ROTATION_RAD_S * np.array([ky * pz - kz * py, kz * px - kx * pz,
                                           kx * py - ky * px])
    return pos, vel


@functools.lru_cache(maxsize=64)
def _context(date_obs: str, sat_lon_deg: float | None) -> tuple[np.ndarray, float, float]:
    """Star-independent ERFA astrometry context (``astrom``) and the TDB date, cached.

    ``sat_lon_deg=None`` places the observer at the geocentre (annual effects only). The
    Earth's barycentric and heliocentric position and velocity come from ``erfa.epv00``, the
    ephemeris astropy's GCRS uses by default ("builtin"); all of it in ERFA takes ~0.3 ms
    where astropy's objects took 3 ms, paid once per DATE-OBS, so once per sequence.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", erfa.ErfaWarning)  # "dubious year": future leap seconds
        utc1, utc2 = _utc_jd(date_obs)
        tt1, tt2, tdb1, tdb2 = _tt_tdb(utc1, utc2)
    heliocentric, barycentric = erfa.epv00(tdb1, tdb2)  # au, au / day
    if sat_lon_deg is None:
        pos, vel = np.zeros(3), np.zeros(3)
    else:
        pos, vel = _satellite(tt1, tt2, utc1, utc2, sat_lon_deg)
    # ERFA apcs takes the observer's geocentric pv in m and m/s, the Earth's in au and au/day.
    pv_obs = np.array((pos, vel), dtype=erfa.dt_pv)
    astrom = erfa.apcs(tdb1, tdb2, pv_obs, barycentric, heliocentric["p"])
    return astrom, float(tdb1), float(tdb2)


def _star_arrays(stars: StarInput) -> tuple[np.ndarray, ...]:
    """(ra, dec, pmra, pmdec, parallax, epoch) from a catalogue or a tuple of arrays."""
    if isinstance(stars, GuideCatalog):
        return stars.ra, stars.dec, stars.pmra, stars.pmdec, stars.parallax, stars.epoch
    items = list(stars)
    if len(items) not in (2, 4, 5):
        raise ValueError("give (ra, dec), (ra, dec, pmra, pmdec) or (ra, dec, pmra, pmdec, plx)")
    ra, dec = (np.asarray(v, dtype=float) for v in items[:2])
    zero = np.zeros(np.broadcast(ra, dec).shape)
    pmra = np.asarray(items[2], dtype=float) if len(items) > 2 else zero
    pmdec = np.asarray(items[3], dtype=float) if len(items) > 3 else zero
    plx = np.asarray(items[4], dtype=float) if len(items) > 4 else zero
    return ra, dec, pmra, pmdec, plx, HIP2_EPOCH_JYEAR


def _propagate(
    ra: np.ndarray, dec: np.ndarray, pmra: np.ndarray, pmdec: np.ndarray, plx: np.ndarray,
    epoch: float, jd1: float, jd2: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Space motion to the observation epoch (radians out) and the parallax (arcsec)."""
    a, d = np.radians(ra), np.radians(dec)
    moving = (pmra != 0) | (pmdec != 0)
    plx_as = np.where(plx > 0, plx, 0.0) / 1000.0  # none (NaN) or negative: no parallax
    if np.any(moving):
        ep1 = erfa.epj2jd(epoch)
        # pmsafe wants d(alpha)/dt in rad/yr, not mu_alpha* = d(alpha)/dt cos(delta).
        pr = pmra * _MAS_TO_RAD / np.cos(d)
        pd = pmdec * _MAS_TO_RAD
        with warnings.catch_warnings():
            # "distance overridden": ERFA substitutes a minimum parallax for distant stars.
            warnings.simplefilter("ignore", erfa.ErfaWarning)
            a2, d2, _, _, plx2, _ = erfa.pmsafe(a, d, pr, pd, plx_as, 0.0, *ep1, jd1, jd2)
        a = np.where(moving, a2, a)
        d = np.where(moving, d2, d)
        plx_as = np.where(moving, plx2, plx_as)
    return a, d, plx_as


def _apply(a: np.ndarray, d: np.ndarray, plx_as: np.ndarray, astrom: np.ndarray) -> tuple:
    """Parallax (geometric shift to the observer), then light deflection and aberration."""
    if np.any(plx_as > 0):
        # Position in au relative to the barycentre, shifted to the observer (astrom['eb']).
        dist_au = np.where(plx_as > 0, 1.0 / np.where(plx_as > 0, plx_as, 1.0) * 206264.806, 0.0)
        vec = erfa.s2c(a, d)
        shifted = vec * dist_au[..., None] - astrom["eb"]
        far = plx_as <= 0
        vec = np.where(far[..., None], vec, shifted)
        a, d = erfa.c2s(vec)
    ri, di = erfa.atciqz(a, d, astrom)
    return ri, di


def apparent_radec(
    stars: StarInput,
    date_obs: str,
    sat_lon_deg: float | None = instrument.FY4A_LONGITUDE_DEG,
) -> tuple[np.ndarray, np.ndarray]:
    """Apparent right ascension and declination seen from the satellite at ``date_obs``.

    Parameters
    ----------
    stars : GuideCatalog or tuple of arrays
        A catalogue (its epoch is used) or ``(ra, dec)``, ``(ra, dec, pmra, pmdec)`` or
        ``(ra, dec, pmra, pmdec, parallax)``: degrees, mas/yr (mu_alpha* convention) and mas,
        ICRS at epoch J1991.25.
    date_obs : str
        ISO time, UTC (the sequence's ``DATE-OBS``).
    sat_lon_deg : float or None
        Sub-satellite longitude, degrees east (FY-4A: 104.7). ``None`` gives the geocentric
        apparent place (annual aberration only).

    Returns
    -------
    ra, dec : ndarray
        Apparent place, degrees, on ICRS-aligned axes (the frame of ``LOS_RA``/``LOS_DEC``),
        RA in [0, 360).
    """
    ra, dec, pmra, pmdec, plx, epoch = _star_arrays(stars)
    astrom, jd1, jd2 = _context(str(date_obs), None if sat_lon_deg is None else float(sat_lon_deg))
    a, d, plx_as = _propagate(ra, dec, pmra, pmdec, plx, epoch, jd1, jd2)
    ri, di = _apply(a, d, plx_as, astrom)
    return np.degrees(ri) % 360.0, np.degrees(di)


def apparent_unit_vectors(
    stars: StarInput, date_obs: str, sat_lon_deg: float | None = instrument.FY4A_LONGITUDE_DEG
) -> np.ndarray:
    """Unit vectors (n, 3) of :func:`apparent_radec`."""
    ra, dec = apparent_radec(stars, date_obs, sat_lon_deg)
    return erfa.s2c(np.radians(ra), np.radians(dec))


def _sep_arcsec(a1: np.ndarray, d1: np.ndarray, a2: np.ndarray, d2: np.ndarray) -> np.ndarray:
    return np.degrees(erfa.seps(a1, d1, a2, d2)) * 3600.0


def effect_shifts(
    stars: StarInput, date_obs: str, sat_lon_deg: float = instrument.FY4A_LONGITUDE_DEG
) -> dict[str, np.ndarray]:
    """How far each apparent-place effect moves each star, arcseconds.

    Parameters
    ----------
    stars : GuideCatalog or tuple of arrays
        As :func:`apparent_radec`.
    date_obs : str
        ISO time, UTC.
    sat_lon_deg : float
        Sub-satellite longitude, degrees east.

    Returns
    -------
    dict of ndarray
        ``proper_motion`` (catalogue epoch -> date_obs), ``annual`` (Earth's velocity, with the
        tiny parallax and light deflection), ``orbital`` (the satellite's geocentric velocity and
        position), ``total``. Divide by :data:`ARCSEC_PER_PIXEL` for pixels.
    """
    ra, dec, pmra, pmdec, plx, epoch = _star_arrays(stars)
    a0, d0 = np.radians(ra), np.radians(dec)
    geo, jd1, jd2 = _context(str(date_obs), None)
    sat, _, _ = _context(str(date_obs), float(sat_lon_deg))
    a1, d1, plx_as = _propagate(ra, dec, pmra, pmdec, plx, epoch, jd1, jd2)
    ag, dg = _apply(a1, d1, plx_as, geo)
    asat, dsat = _apply(a1, d1, plx_as, sat)
    return {
        "proper_motion": _sep_arcsec(a0, d0, a1, d1),
        "annual": _sep_arcsec(a1, d1, ag, dg),
        "orbital": _sep_arcsec(ag, dg, asat, dsat),
        "total": _sep_arcsec(a0, d0, asat, dsat),
    }


def make_apparent_fn(
    sat_lon_deg: float = instrument.FY4A_LONGITUDE_DEG,
    catalog: GuideCatalog | None = None,
    match_arcsec: float = 0.5,
):
    """A ``f(ra, dec, date_obs) -> (ra, dec)`` for the simulator (``giirs.simulate``).

    Positions that coincide (within ``match_arcsec``) with a catalogue star at the catalogue
    epoch get that star's proper motion and parallax; other positions are treated as fixed
    (no proper motion) and receive aberration and light deflection only.

    Parameters
    ----------
    sat_lon_deg : float
        Sub-satellite longitude, degrees east.
    catalog : GuideCatalog, optional
        Default: Hipparcos.
    match_arcsec : float
        Identification radius, arcseconds.

    Returns
    -------
    callable
        ``f(ra_deg, dec_deg, date_obs) -> (ra_deg, dec_deg)``, vectorised.
    """
    from scipy.spatial import cKDTree

    from giirs.catalog.loaders import default_catalog

    cat = catalog if catalog is not None else default_catalog()
    tree = cKDTree(cat.unit_vectors)
    chord = 2.0 * np.sin(np.radians(match_arcsec / 3600.0) / 2.0)

    def apparent(ra: np.ndarray, dec: np.ndarray, date_obs: str) -> tuple[np.ndarray, np.ndarray]:
        ra, dec = np.atleast_1d(np.asarray(ra, float)), np.atleast_1d(np.asarray(dec, float))
        a, d = np.radians(ra), np.radians(dec)
        q = np.stack([np.cos(a) * np.cos(d), np.sin(a) * np.cos(d), np.sin(d)], axis=-1)
        dist, row = tree.query(q, distance_upper_bound=chord)
        hit = np.isfinite(dist)
        rows = np.where(hit, row, 0)
        pmra = np.where(hit, cat.pmra[rows], 0.0)
        pmdec = np.where(hit, cat.pmdec[rows], 0.0)
        plx = np.where(hit, cat.parallax[rows], 0.0)
        return apparent_radec((ra, dec, pmra, pmdec, plx), date_obs, sat_lon_deg)

    return apparent
