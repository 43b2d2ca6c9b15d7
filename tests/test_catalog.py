"""Hipparcos-2 parsing, the binary cache, GuideCatalog selections and the table loaders."""

from __future__ import annotations

import numpy as np
import pytest

from giirs.catalog import hipparcos
from giirs.catalog.loaders import GuideCatalog, default_catalog, load_table

#: Accuracy of V estimated from Hp and B-V (Bessell 2000, Table 2), magnitudes.
V_ACCURACY_MAG = 0.03
#: Relative change of a star count per magnitude of limit: N ~ exp(1.08 Mv) (chapter Eq. 2.1).
COUNT_PER_MAG = 1.08
#: So a count to a V limit is known to this fraction (the V scale's accuracy, through Eq. 2.1).
COUNT_REL = COUNT_PER_MAG * V_ACCURACY_MAG


@pytest.fixture(scope="module")
def cat() -> GuideCatalog:
    return default_catalog()


def test_entry_count_and_sirius(cat):
    assert len(cat) == hipparcos.HIP2_N_ENTRIES == 117_955
    # Sirius as published in ESA I/311, to the digits quoted here.
    i = cat.index_of(32349)
    assert cat.ra[i] == pytest.approx(101.2885, abs=1e-3)
    assert cat.dec[i] == pytest.approx(-16.7131, abs=1e-3)
    assert cat.hp[i] == pytest.approx(-1.0876, abs=1e-4)
    assert cat.pmra[i] == pytest.approx(-546.01) and cat.pmdec[i] == pytest.approx(-1223.07)
    assert cat.parallax[i] == pytest.approx(379.21)
    assert cat.catalog_id(i) == "HIP 32349"


def test_v_estimate_on_constant_bright_stars(cat):
    # Published V: Pollux 1.14, Procyon 0.37, Arcturus -0.05.
    for hip, v in ((37826, 1.14), (37279, 0.37), (69673, -0.05)):
        assert cat.v[cat.index_of(hip)] == pytest.approx(v, abs=V_ACCURACY_MAG)
    assert int((cat.v < 6.0).sum()) == pytest.approx(5103, rel=COUNT_REL)  # chapter (SAO): 5103


def test_cache_roundtrip_and_rebuild(tmp_path, monkeypatch):
    src = hipparcos.hip2_path().read_bytes()
    small = tmp_path / "hip2.dat"
    small.write_bytes(src[: 277 * 50])
    monkeypatch.setenv("GIIRS_CACHE", str(tmp_path / "cache"))
    a = hipparcos.load_hip2(small)
    assert len(list((tmp_path / "cache").glob("hip2-*.npz"))) == 1
    b = hipparcos.load_hip2(small)  # from the cache
    assert all(np.array_equal(a[k], b[k]) for k in a)
    small.write_bytes(src[: 277 * 40])  # source changed: new digest, new cache
    c = hipparcos.load_hip2(small)
    assert len(c["hip"]) == 40
    assert len(list((tmp_path / "cache").glob("hip2-*.npz"))) == 2


def test_cache_is_read_without_parsing(monkeypatch):
    hipparcos.load_hip2()  # make sure the cache exists

    def no_parse(path):
        raise AssertionError("hip2.dat parsed again although its cache is valid")

    monkeypatch.setattr(hipparcos, "parse_hip2", no_parse)
    cols = hipparcos.load_hip2()
    assert len(cols["hip"]) == hipparcos.HIP2_N_ENTRIES


def test_bad_file(tmp_path):
    bad = tmp_path / "bad.dat"
    bad.write_bytes(b"x" * 1000)
    with pytest.raises(ValueError, match="bad.dat"):
        hipparcos.parse_hip2(bad)


def test_selections(cat):
    bright = cat.brighter_than(7.0)
    assert np.all(bright.v < 7.0) and len(bright) > 15_000
    assert np.all(cat.brighter_than(7.0, band="Hp").hp < 7.0)
    band = bright.dec_band(-11.5, 11.5)
    assert np.all(np.abs(band.dec) <= 11.5)
    assert len(band) == int(np.sum(np.abs(bright.dec) <= 11.5))  # all of them
    assert len(band) == pytest.approx(2797, rel=COUNT_REL)  # paper (SAO): 2797
    with pytest.raises(ValueError):
        cat.magnitude("B")
    df = band.to_pandas()
    assert list(df.columns[:3]) == ["hip", "ra", "dec"] and len(df) == len(band)


@pytest.mark.parametrize("fmt,suffix", [("ascii.csv", ".csv"), ("fits", ".fits"),
                                        ("votable", ".xml")])
def test_load_table_formats(tmp_path, fmt, suffix):
    from astropy import units as u
    from astropy.table import Table

    t = Table({"SAO": [1, 2, 3], "RAdeg": [10.0, 20.0, 30.0] * u.deg,
               "DEdeg": [-1.0, 0.0, 1.0] * u.deg, "Vmag": [5.0, 6.0, 7.0]})
    path = tmp_path / f"sao{suffix}"
    t.write(path, format=fmt)
    cat = load_table(path, format=fmt)
    assert np.allclose(cat.ra, [10, 20, 30]) and np.allclose(cat.v, [5, 6, 7])
    assert cat.catalog_id(1) == "SAO 2"
    assert np.all(cat.pmra == 0) and cat.epoch == 2000.0


def test_load_table_mapping(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("name,alpha,delta,mag\nA,1.0,2.0,4.5\nB,3.0,4.0,5.5\n")
    cat = load_table(path, columns={"ra": "alpha", "dec": "delta", "v": "mag", "id": "name"})
    assert cat.catalog_id(0) == "A" and cat.dec[1] == 4.0
