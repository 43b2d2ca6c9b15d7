"""The star sensor's imaging model (chapter 2.13-2.20) against analytic truth and astropy."""

import astropy.units as u
import numpy as np
import pytest
from astropy.coordinates import SkyCoord, SkyOffsetFrame
from astropy.wcs import WCS

from giirs.projection import radec_to_unit
from giirs.starsensor.projection import (
    FIG_2_11_ATTITUDE,
    SECTION_2_5_3,
    TABLE_2_3,
    Attitude,
    Distortion,
    attitude_matrix,
    distort,
    image_to_radec,
    radec_to_image,
    sensor_vectors,
    undistort,
)

RNG = np.random.default_rng(11)
ATTITUDES = [(249.2104, -12.0386, 13.3845), (0.0, 0.0, 0.0), (123.4, 67.8, -140.0),
             (300.0, -89.0, 45.0)] + [tuple(v) for v in np.c_[RNG.uniform(0, 360, 6),
                                                               RNG.uniform(-90, 90, 6),
                                                               RNG.uniform(-180, 180, 6)]]
LENS = Distortion(q1=2e-9, q2=-1e-15, q3=1e-22, p1=3e-7, p2=-2e-7, p3=1e-8)


def _sep_deg(ra1, dec1, ra2, dec2):
    a, b = radec_to_unit(ra1, dec1), radec_to_unit(ra2, dec2)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, -1)))


@pytest.mark.parametrize("att", ATTITUDES)
def test_m_is_a_rotation(att):
    m = attitude_matrix(*att)
    np.testing.assert_allclose(m.T @ m, np.eye(3), atol=1e-14)
    assert np.linalg.det(m) == pytest.approx(1.0, abs=1e-14)


def test_m_matches_the_chapters_entries_with_c1_c2_corrected():
    a, d, p = np.radians(FIG_2_11_ATTITUDE.ra), np.radians(FIG_2_11_ATTITUDE.dec), \
        np.radians(FIG_2_11_ATTITUDE.roll)
    sa, ca, sd, cd, sp, cp = np.sin(a), np.cos(a), np.sin(d), np.cos(d), np.sin(p), np.cos(p)
    written = np.array([
        [sa * cp - ca * sd * sp, -sa * sp - ca * sd * cp, -ca * cd],
        [-ca * cp - sa * sd * sp, ca * sp - sa * sd * cp, -sa * cd],
        [cd * sp, cd * cp, -sd],  # the chapter prints cos(alpha_0) for cos(delta_0) here
    ])
    np.testing.assert_allclose(FIG_2_11_ATTITUDE.matrix(), written, atol=1e-15)
    misprinted = written.copy()
    misprinted[2, :2] = [ca * sp, ca * cp]
    assert np.abs(misprinted.T @ misprinted - np.eye(3)).max() > 0.1  # not a rotation


@pytest.mark.parametrize("att", ATTITUDES)
def test_boresight_lands_on_the_principal_point(att):
    sensor = TABLE_2_3.replace(principal_point=(500.25, 530.75), distortion=LENS)
    s = sensor_vectors(radec_to_unit(att[0], att[1]), attitude_matrix(*att))
    np.testing.assert_allclose(s, [0, 0, -1], atol=1e-14)  # the chapter's M: boresight on -z
    x, y = radec_to_image(att[0], att[1], Attitude(*att), sensor)
    assert (x, y) == pytest.approx(sensor.principal_point, abs=1e-9)


def test_table_2_3_preset_is_a_12_degree_field():
    assert TABLE_2_3.shape == (1024, 1024)
    assert TABLE_2_3.fov_deg == pytest.approx((12.0, 12.0), abs=0.001)
    assert SECTION_2_5_3.fov_deg == pytest.approx((12.0, 12.0), abs=0.01)
    # half-diagonal: atan(sqrt(2) tan 6 deg), 0.03 deg under the chapter's 6 sqrt(2)
    assert TABLE_2_3.field_radius_deg == pytest.approx(
        np.degrees(np.arctan(np.sqrt(2) * np.tan(np.radians(6.0)))), abs=1e-3)


@pytest.mark.parametrize("att", ATTITUDES[:4])
def test_bright_star_lands_where_astropy_puts_it(att):
    """Zeta Oph (HIP 81377, ICRS J1991.25) in the Fig. 2.11 field and a star 4 deg off axis
    elsewhere: our projection against astropy's SkyOffsetFrame + gnomonic, and a TAN WCS."""
    attitude = Attitude(*att)
    if att == ATTITUDES[0]:
        ra, dec = 249.28974749, -10.56709152
    else:
        ra, dec = image_to_radec(200.0, 800.0, attitude, TABLE_2_3, distorted=False)
    x, y = map(float, radec_to_image(ra, dec, attitude, TABLE_2_3))
    frame = SkyOffsetFrame(origin=SkyCoord(att[0] * u.deg, att[1] * u.deg),
                           rotation=att[2] * u.deg)
    off = SkyCoord(ra * u.deg, dec * u.deg).transform_to(frame)
    lon, lat = off.lon.rad, off.lat.rad
    f = TABLE_2_3.focal_px
    u0, v0 = TABLE_2_3.principal_point
    assert x == pytest.approx(u0 + f * np.tan(lon), abs=1e-6)
    assert y == pytest.approx(v0 - f * np.tan(lat) / np.cos(lon), abs=1e-6)
    # the same through astropy.wcs with the header the FITS writer uses
    from giirs.starsensor.image import ImageConfig
    from giirs.starsensor.scene import StarImage, fits_header
    from giirs.truth import Truth

    header = fits_header(StarImage(np.zeros((2, 2)), Truth("t", (0.0,)), attitude, TABLE_2_3,
                                   ImageConfig()))
    p1, p2 = WCS({k: v for k, v in header.items() if k[:2] in ("WC", "CT", "CU", "CR", "CD")}
                 ).world_to_pixel_values(ra, dec)
    assert (float(p2), float(p1)) == pytest.approx((x, y), abs=1e-6)


def test_roll_zero_puts_east_along_x_and_south_along_y():
    att = Attitude(30.0, 20.0, 0.0)
    x0, y0 = map(float, radec_to_image(30.0, 20.0, att, TABLE_2_3))
    xe, ye = map(float, radec_to_image(30.1, 20.0, att, TABLE_2_3))
    xn, yn = map(float, radec_to_image(30.0, 20.1, att, TABLE_2_3))
    assert xe > x0 + 7 and abs(ye - y0) < 0.01  # the parallel of 20 deg curves slightly
    assert yn < y0 - 7 and abs(xn - x0) < 1e-6


@pytest.mark.parametrize("lens", [Distortion(), LENS])
def test_projection_inverts(lens):
    sensor = TABLE_2_3.replace(distortion=lens)
    att = FIG_2_11_ATTITUDE
    x = RNG.uniform(-0.5, 1023.5, 500)
    y = RNG.uniform(-0.5, 1023.5, 500)
    ra, dec = image_to_radec(x, y, att, sensor)
    x2, y2 = radec_to_image(ra, dec, att, sensor)
    np.testing.assert_allclose(x2, x, atol=1e-7)
    np.testing.assert_allclose(y2, y, atol=1e-7)
    ra2, dec2 = image_to_radec(x2, y2, att, sensor)
    assert _sep_deg(ra, dec, ra2, dec2).max() < 1e-9


def test_distortion_is_the_chapters_and_undistort_inverts_it():
    sensor = TABLE_2_3.replace(distortion=LENS)
    xb, yb = 400.0, -300.0  # from the principal point
    r2 = xb * xb + yb * yb
    q = LENS.q1 * r2 + LENS.q2 * r2**2 + LENS.q3 * r2**3
    dx = xb * q + (LENS.p1 * (r2 + 2 * xb * xb) + 2 * LENS.p2 * xb * yb) * (1 + LENS.p3 * r2)
    dy = yb * q + (LENS.p2 * (r2 + 2 * yb * yb) + 2 * LENS.p1 * xb * yb) * (1 + LENS.p3 * r2)
    u0, v0 = sensor.principal_point
    xd, yd = map(float, distort(u0 + xb, v0 + yb, sensor))
    assert (xd - u0 - xb, yd - v0 - yb) == pytest.approx((dx, dy), rel=1e-12)
    assert abs(dx) > 0.3  # a lens-sized effect, 500 px off axis
    assert tuple(map(float, undistort(xd, yd, sensor))) == pytest.approx((u0 + xb, v0 + yb),
                                                                       abs=1e-8)


def test_behind_the_sensor_is_nan():
    att = Attitude(10.0, 0.0, 0.0)
    x, y = radec_to_image(190.0, 0.0, att, TABLE_2_3)
    assert np.isnan(x) and np.isnan(y)


def test_bad_attitude_is_refused():
    with pytest.raises(ValueError):
        Attitude(0.0, 95.0, 0.0)
    with pytest.raises(ValueError):
        Attitude(np.nan, 0.0, 0.0)
