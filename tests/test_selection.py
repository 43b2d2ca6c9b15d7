"""Uniform guide-star selection (chapter 2.2.1)."""

from __future__ import annotations

import numpy as np
import pytest

from giirs.catalog.loaders import default_catalog
from giirs.catalog.selection import (
    brightest_per_field,
    equal_area_radius_deg,
    field_counts,
    select_uniform,
)


def test_brightest_per_field_small():
    mag = np.array([5.0, 3.0, 4.0, 6.0, 1.0])
    offsets = np.array([0, 4, 6])  # field 0: stars 0..3, field 1: stars 3, 4
    indices = np.array([0, 1, 2, 3, 3, 4])
    keep = brightest_per_field(offsets, indices, mag, c=2)
    assert list(np.flatnonzero(keep)) == [1, 2, 3, 4]
    assert list(field_counts(offsets, indices, keep)) == [3, 2]


@pytest.mark.parametrize(("w", "h"), [(12.0, 12.0), (0.82, 1.06), (30.0, 5.0)])
def test_equal_area_radius(w, h):
    # The cap 2 pi (1 - cos r) has the solid angle of the great-circle rectangle,
    # 4 arcsin(sin(w/2) sin(h/2)) (12 x 12 deg: 0.04371 sr; the chapter quotes 0.04376).
    r = np.radians(equal_area_radius_deg(w, h))
    rect = 4 * np.arcsin(np.sin(np.radians(w) / 2) * np.sin(np.radians(h) / 2))
    assert 2 * np.pi * (1 - np.cos(r)) == pytest.approx(rect, rel=1e-9)  # float64 arccos


def test_select_uniform_chapter():
    bright = default_catalog().brighter_than(6.0)
    radius = equal_area_radius_deg(12, 12)
    res = select_uniform(bright.unit_vectors, bright.v, c=6, n=40, fov_radius_deg=radius)
    # Boresights spread over the whole sky see, on average, the catalogue's stars times the
    # field's share of the sphere (the chapter: 17.8). Each star is counted by the ~33 of the
    # 9600 boresights within the radius, one more or less by where it falls among them (3 %);
    # over 5103 stars that averages to well under 1 %.
    share = (1 - np.cos(np.radians(radius))) / 2
    assert res.counts_before.mean() == pytest.approx(len(bright) * share, rel=0.01)
    assert res.n_selected < len(bright)  # dense fields are thinned
    assert np.all(res.counts_after <= res.counts_before)
    assert res.counts_after.max() < res.counts_before.max()
    # Every field keeps at least min(C, what it had).
    assert np.all(res.counts_after >= np.minimum(6, res.counts_before))
