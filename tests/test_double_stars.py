"""Double stars and the synthetic star (chapter 2.2.2): the physics, not the misprints."""

from __future__ import annotations

import numpy as np
import pytest
from astropy import units as u
from astropy.coordinates import SkyCoord

from giirs.catalog.double_stars import (
    double_star_distance_px,
    double_star_threshold_deg,
    find_double_stars,
    flux_ratio,
    merge_double_stars,
    synthetic_magnitude,
    synthetic_star,
)
from giirs.projection import radec_to_unit


def test_eq_2_6_chapter_example():
    # d = 2 sigma sqrt(2 ln(2A / T)) = 3.85 px (the chapter: "d ~ 4"), to the digits shown.
    d = double_star_distance_px(80, 255, 1.0)
    assert d == pytest.approx(2 * np.sqrt(2 * np.log(2 * 255 / 80)), rel=1e-12)
    assert d == pytest.approx(3.85, abs=0.005)
    # In degrees with the chapter's 12 deg / 1024 px pixels (0.047 deg for its rounded 4 px).
    angle = np.radians(12 / 1024)
    assert double_star_threshold_deg(80, 255, 1.0, pixel_angle_rad=angle) \
        == pytest.approx(np.degrees(d * angle), rel=1e-12)
    with pytest.raises(ValueError):
        double_star_distance_px(100, 40, 1.0)


def test_pogson():
    assert flux_ratio(1.0, 6.0) == pytest.approx(100.0)
    assert synthetic_magnitude(5.0, 5.0) == pytest.approx(5.0 - 2.5 * np.log10(2.0))


@pytest.mark.parametrize("m1,m2", [(4.0, 6.0), (6.5, 5.0), (5.0, 5.0)])
def test_synthetic_star_physics(m1, m2):
    a1, d1, a2, d2 = 100.0, 1.0, 100.01, 1.005
    ra, dec, m = synthetic_star(a1, d1, m1, a2, d2, m2)
    assert m < min(m1, m2)  # brighter than either
    flux = 10 ** (-0.4 * np.array([m1, m2]))
    assert 10 ** (-0.4 * m) == pytest.approx(flux.sum(), rel=1e-12)  # summed flux
    c1, c2, c = (SkyCoord(a * u.deg, d * u.deg) for a, d in ((a1, d1), (a2, d2), (ra, dec)))
    phi, phi1, phi2 = (x.to_value(u.deg) for x in (c1.separation(c2), c1.separation(c),
                                                   c2.separation(c)))
    assert phi1 + phi2 == pytest.approx(phi, abs=1e-10)  # on the arc
    assert flux[0] * phi1 == pytest.approx(flux[1] * phi2, rel=1e-8)  # Eq. 2.11, lever rule
    if m1 != m2:
        nearer_first = phi1 < phi2
        assert nearer_first == (m1 < m2)  # nearer the brighter


def test_find_and_merge():
    ra = np.array([10.0, 10.001, 20.0, 30.0, 30.0005])
    dec = np.array([0.0, 0.0, 0.0, 5.0, 5.0])
    mag = np.array([5.0, 6.0, 4.0, 7.0, 7.0])
    pairs = find_double_stars(radec_to_unit(ra, dec), 0.002)
    assert pairs.tolist() == [[0, 1], [3, 4]]
    r2, d2, m2, src = merge_double_stars(ra, dec, mag, 0.002)
    assert len(r2) == 3 and sorted(src.tolist()) == [0, 2, 3]
    assert m2.min() == pytest.approx(4.0) and np.all(m2 <= mag[src])
