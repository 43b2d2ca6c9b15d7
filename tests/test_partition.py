"""Catalogue partitions (chapter 2.1) and the cone search against brute force."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from giirs.catalog import cone_search, cone_search_batch
from giirs.catalog.loaders import default_catalog
from giirs.catalog.partition import (
    ConeCover,
    ConeSearch,
    CubePartition,
    DeclinationZones,
    SphereRectangles,
    brute_force_cone,
)


def _random_unit(n, seed=0):
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.mark.parametrize("n", [1, 4, 9])
def test_cube_covers_sphere_once(n):
    cube = CubePartition(n)
    unit = np.concatenate([_random_unit(20_000), np.eye(3), -np.eye(3),
                           np.array([[1, 1, 1], [-1, 1, -1]]) / np.sqrt(3)])
    block = cube.assign(unit)
    assert block.min() >= 0 and block.max() < 6 * n * n
    tab = cube.table(unit)
    assert tab["member_num"].sum() == len(unit)
    assert np.array_equal(np.sort(tab["members"]), np.arange(len(unit)))  # each star once
    # Central axes are unit vectors assigned to their own block.
    assert np.array_equal(cube.assign(cube.centers), np.arange(cube.n_blocks))


def test_neighbours_symmetric_and_counts():
    cube = CubePartition(9)
    nb = cube.neighbours
    assert len(nb) == 486
    for b, row in enumerate(nb):
        assert b not in row
        for o in row:
            assert b in nb[o]
    counts = np.array([len(r) for r in nb])
    assert set(counts) == {7, 8} and (counts == 7).sum() == 24  # 3 blocks at each cube corner
    # Equal-angle blocks: widths vary by < 30 % (tangent-plane blocks: factor 2.6).
    assert np.degrees(cube.min_width_rad) > 0.7 * 10.0


def test_chapter_partition_statistics():
    unit = default_catalog().brighter_than(6.0).unit_vectors
    num = np.bincount(CubePartition(9).assign(unit), minlength=486)
    assert num.sum() == len(unit)  # every star in one block
    # The chapter (SAO): at most 39 stars in a block. Catalogues that agree on the total
    # still differ star by star near the limit, so a block's count agrees to its Poisson
    # error, sqrt(39) = 6.2: two of them.
    assert num.max() == pytest.approx(39, abs=2 * np.sqrt(39))


def test_cone_search_equals_brute_force_catalogue():
    unit = default_catalog().unit_vectors
    search = ConeSearch(unit, 0.67)
    corners = np.array([[1, 1, 1], [-1, 1, 1], [1, -1, -1], [0, 0, 1], [1, 0, 0]]) / np.array(
        [[np.sqrt(3)]] * 3 + [[1.0]] * 2)
    jitter = np.random.default_rng(3).normal(scale=0.01, size=(5, 40, 3))
    q = np.concatenate([_random_unit(300, 1), (corners[:, None, :] + jitter).reshape(-1, 3)])
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    for radius in (0.67, 0.3):
        offsets, idx = search.query_unit(q, radius)
        bf = brute_force_cone(unit, q, radius)
        for k in range(len(q)):
            assert np.array_equal(idx[offsets[k]:offsets[k + 1]], bf[k])
    bf = brute_force_cone(unit, q[:50], 0.67)
    kd = cKDTree(unit).query_ball_point(q[:50], 2 * np.sin(np.radians(0.67) / 2))
    for k in range(50):
        assert np.array_equal(np.sort(kd[k]), bf[k])


def test_cone_search_api():
    a = cone_search(83.82, -5.39, 0.67)  # Orion Nebula: many stars
    assert a.size > 5
    batch = cone_search_batch(np.array([83.82, 10.0]), np.array([-5.39, 0.0]), 0.67)
    assert np.array_equal(batch[0], a)
    with pytest.raises(ValueError):
        ConeSearch(_random_unit(100), 0.5).query_unit(_random_unit(1), 1.0)


def test_other_partitions():
    zones = DeclinationZones(18)
    assert list(zones.assign(np.array([-90, -85, 0, 89.9, 90]))) == [0, 0, 9, 17, 17]
    assert list(zones.zones_for(0.5, 1.0)) == [8, 9]
    rect = SphereRectangles(40, 20)
    k = rect.assign(np.array([0.0, 359.9, 4.5]), np.array([-90.0, 89.9, 0.0]))
    assert list(k) == [0, 799, 10 * 40 + 0]
    cover = ConeCover(n=9, fov_radius_deg=5.0)
    unit = _random_unit(2000, 5)
    members = cover.members(unit)
    # Any 5-deg field around a boresight lies inside the cone of the boresight's block.
    q = _random_unit(20, 6)
    blocks = cover.cube.assign(q)
    for qq, b in zip(q, blocks, strict=True):
        inside = np.flatnonzero(unit @ qq >= np.cos(np.radians(5.0)))
        assert set(inside) <= set(members[b])
