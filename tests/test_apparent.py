"""Apparent places against astropy, and how far each effect moves a star on the detector."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from astropy import units as u
from astropy.coordinates import GCRS, CartesianRepresentation, Distance, EarthLocation, SkyCoord
from astropy.time import Time
from astropy.utils import iers

from giirs import instrument
from giirs.catalog import apparent as ap
from giirs.catalog.loaders import default_catalog

DATE = "2021-03-15T04:00:00"


def _astropy_satellite(date, lon_deg=instrument.FY4A_LONGITUDE_DEG):
    """The satellite's GCRS position and velocity by astropy alone (its bundled IERS table)."""
    lon, r = np.radians(lon_deg), instrument.GEO_RADIUS_M
    site = EarthLocation.from_geocentric(r * np.cos(lon), r * np.sin(lon), 0.0, unit=u.m)
    with iers.conf.set_temp("auto_download", False), \
            iers.conf.set_temp("auto_max_age", None), \
            iers.conf.set_temp("iers_degraded_accuracy", "ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # polar motion beyond the table: its 50-year mean
        pos, vel = site.get_gcrs_posvel(Time(date, scale="utc"))
    return pos.xyz.to_value(u.m), vel.xyz.to_value(u.m / u.s)


def _astropy(sub, date):
    """The apparent places by astropy alone, with its own satellite position and velocity."""
    t = Time(date, scale="utc")
    pos, vel = _astropy_satellite(date)
    c = SkyCoord(ra=sub.ra * u.deg, dec=sub.dec * u.deg,
                 pm_ra_cosdec=sub.pmra * u.mas / u.yr, pm_dec=sub.pmdec * u.mas / u.yr,
                 distance=Distance(parallax=sub.parallax * u.mas), radial_velocity=0 * u.km / u.s,
                 obstime=Time(1991.25, format="jyear", scale="tt"))
    frame = GCRS(obstime=t, obsgeoloc=CartesianRepresentation(pos * u.m),
                 obsgeovel=CartesianRepresentation(vel * u.m / u.s))
    return c.apply_space_motion(new_obstime=t).transform_to(frame)


@pytest.mark.parametrize("date", [DATE, "2017-09-01T12:00:00"])
def test_against_astropy_bright_stars(date):
    cat = default_catalog()
    rows = np.flatnonzero((cat.v < 2.5) & (cat.parallax > 0))
    sub = cat.subset(rows)
    ra, dec = ap.apparent_radec(sub, date)
    ref = _astropy(sub, date)
    ours = SkyCoord(ra=ra * u.deg, dec=dec * u.deg, frame=ref.frame)
    # 1 mas is 1e-4 px: far below anything the detector can see, well above float64 rounding.
    assert ref.separation(ours).to_value(u.mas).max() < 1.0


def test_sirius_and_satellite():
    cat = default_catalog()
    sirius = cat.subset([cat.index_of(32349)])
    ra, dec = ap.apparent_radec(sirius, DATE)
    ref = _astropy(sirius, DATE)
    assert ref.ra.deg == pytest.approx(ra[0], abs=1e-7)  # 0.36 mas, as above
    assert ref.dec.deg == pytest.approx(dec[0], abs=1e-7)
    pos, vel = ap.satellite_gcrs_posvel(DATE)
    assert np.linalg.norm(pos) == pytest.approx(42_164e3, rel=1e-6)
    assert np.linalg.norm(vel) == pytest.approx(3075, abs=5)  # omega r
    assert np.dot(pos, vel) == pytest.approx(0, abs=1e3 * 42_164e3 * 1e-6)


@pytest.mark.parametrize("date", ["2017-04-12T03:00:00", "2021-03-15T04:00:00.250",
                                  "2026-12-31T23:59:59.5"])
def test_satellite_against_astropy(date):
    # UT1 - UTC and the polar motion, which ours leaves out, turn the satellite about the pole
    # by < 15": < 2 km along the orbit, < 0.15 m/s of 3075 (aberration: < 1e-4")
    pos, vel = ap.satellite_gcrs_posvel(date)
    ref_pos, ref_vel = _astropy_satellite(date)
    assert np.linalg.norm(pos - ref_pos) < 2e3
    assert np.linalg.norm(vel - ref_vel) < 0.15
    # the same instant given as astropy Time, and a second lon
    pos_t, _ = ap.satellite_gcrs_posvel(Time(date, scale="utc"))
    assert np.linalg.norm(pos_t - pos) < 1e-3
    east, _ = ap.satellite_gcrs_posvel(date, instrument.FY4A_LONGITUDE_DEG + 90.0)
    assert abs(np.dot(east, pos)) < 1e-6 * 42_164e3**2


def test_tuple_input_and_geocentric():
    ra, dec = ap.apparent_radec((np.array([10.0, 200.0]), np.array([0.0, 5.0])), DATE)
    assert ra.shape == (2,)
    rg, dg = ap.apparent_radec((np.array([10.0]), np.array([0.0])), DATE, sat_lon_deg=None)
    sep = np.hypot((ra[0] - rg[0]) * np.cos(np.radians(dec[0])), dec[0] - dg[0]) * 3600
    assert 0.0 < sep < 2.2  # orbital aberration


def test_effect_sizes_in_pixels():
    cat = default_catalog().brighter_than(7.0).dec_band(-12, 12)
    lines = []
    for date in ("2017-01-01T00:00:00", "2026-12-31T00:00:00"):
        shifts = ap.effect_shifts(cat, date)
        px = {k: v / ap.ARCSEC_PER_PIXEL for k, v in shifts.items()}
        # 20.5" mean; 20.85" at perihelion (Earth at 30.3 km/s), plus tiny deflection/parallax.
        assert 15 < shifts["annual"].max() < 21.0
        assert 1.5 < shifts["orbital"].max() < 2.2
        lines.append(f"{date[:4]}: " + ", ".join(
            f"{k} max {v.max():.3f} px median {np.median(v):.3f} px" for k, v in px.items()))
    print("\n".join(lines))  # shown with pytest -s; the numbers are in docs/catalog.md


def test_apparent_fn_for_simulator():
    cat = default_catalog()
    i = cat.index_of(32349)
    f = ap.make_apparent_fn()
    ra, dec = f(np.array([cat.ra[i], 10.0]), np.array([cat.dec[i], 0.0]), DATE)
    ref_ra, ref_dec = ap.apparent_radec(cat.subset([i]), DATE)
    assert ra[0] == pytest.approx(ref_ra[0], abs=1e-9) and dec[0] == pytest.approx(ref_dec[0])
