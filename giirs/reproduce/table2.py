"""Paper Table 2: how many observable stars share the GIIRS field of view.

Observable stars: Hipparcos stars brighter than V = 7.0 (GIIRS sensitivity) with declination in
the star-sensing band [-11.5, 11.5] deg (the paper counts 2797 from SAO). The paper's Table 2
gives the number of 'IFOVs' holding 1..9 stars (2730, 1309, 294, 55, 11, 9, 10, 4, 1: 4423 in
all, the '4423 constellations' of Section IV-D), without saying how the IFOVs are chosen. We
compute three definitions:

* ``constellations`` -- every distinct set of stars that one pointing of the 0.82 x 1.06 deg
  field can hold together (each non-empty cell of the arrangement of star-centred field
  rectangles). Its total is the number of distinct recognition problems, which is what the
  paper's "4423 constellations" suggests; this is our main column.
* ``star_centred`` -- one field centred on every observable star.
* ``grid`` -- a tiling of the band by non-overlapping fields (field-sized LOS steps), non-empty
  fields only.

Fields are axis-aligned in the local (RA cos(dec), Dec) plane, x (0.82 deg, 256 px) along right
ascension and y (1.06 deg, 330 px) along declination (DESIGN.md section 1).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from giirs import instrument
from giirs.catalog.apparent import apparent_radec
from giirs.catalog.double_stars import merge_double_stars
from giirs.catalog.loaders import GuideCatalog, default_catalog
from giirs.field import CatalogStars
from giirs.reproduce import Reproduction

__all__ = [
    "PAPER_TABLE2",
    "FIELD_WIDTH_DEG",
    "FIELD_HEIGHT_DEG",
    "observable_stars",
    "constellations",
    "merged_observable",
    "star_centred_counts",
    "grid_counts",
    "run",
]

#: Paper Table 2: number of IFOVs holding 1..9 stars.
PAPER_TABLE2: dict[int, int] = {1: 2730, 2: 1309, 3: 294, 4: 55, 5: 11, 6: 9, 7: 10, 8: 4, 9: 1}
#: Paper: observable stars below magnitude 7.0 in the band (SAO).
PAPER_N_OBSERVABLE = 2797
#: Field extent along x (right ascension) and y (declination), degrees.
FIELD_WIDTH_DEG: float = float(np.degrees(instrument.N_X * instrument.PIXEL_ANGLE_RAD))
FIELD_HEIGHT_DEG: float = float(np.degrees(instrument.N_Y * instrument.PIXEL_ANGLE_RAD))
#: Epoch of the positions used for the statistics (any recent date gives the same table).
DATE_OBS = "2020-01-01T00:00:00"


def observable_stars(
    catalog: GuideCatalog | None = None,
    *,
    mag_limit: float = 7.0,
    dec_limit: float = 11.5,
    band: str = "V",
    date_obs: str = DATE_OBS,
) -> CatalogStars:
    """Stars brighter than ``mag_limit`` with |apparent declination| <= ``dec_limit``, at their
    apparent places at ``date_obs``."""
    catalog = catalog if catalog is not None else default_catalog()
    mag = catalog.magnitude(band)
    near = np.flatnonzero((mag < mag_limit) & (np.abs(catalog.dec) <= dec_limit + 0.1))
    ra, dec = apparent_radec(catalog.subset(near), date_obs)
    keep = np.abs(dec) <= dec_limit
    rows = near[keep]
    return CatalogStars(rows=rows, hip=catalog.hip[rows], magnitude=mag[rows], ra=ra[keep],
                        dec=dec[keep])


def _components(ra: np.ndarray, dec: np.ndarray, w: float, h: float) -> np.ndarray:
    """Labels of groups of stars whose fields can overlap (|du| < w and |dv| < h)."""
    a, d = np.radians(ra), np.radians(dec)
    unit = np.stack([np.cos(a) * np.cos(d), np.sin(a) * np.cos(d), np.sin(d)], axis=-1)
    chord = 2.0 * np.sin(np.radians(np.hypot(w, h)) / 2.0)
    pairs = cKDTree(unit).query_pairs(chord, output_type="ndarray")
    n = len(ra)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def _local_uv(ra: np.ndarray, dec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local plane coordinates (deg): u = dRA cos(mean dec), v = dec, RA wrap handled."""
    dra = (ra - ra[0] + 180.0) % 360.0 - 180.0
    return dra * np.cos(np.radians(dec.mean())), dec


def constellations(
    ra: np.ndarray, dec: np.ndarray, width_deg: float = FIELD_WIDTH_DEG,
    height_deg: float = FIELD_HEIGHT_DEG, *, centres: bool = False,
) -> list[tuple[int, ...]] | tuple[list[tuple[int, ...]], np.ndarray]:
    """All distinct non-empty star sets that one field pointing can contain.

    A star is in the field centred at c when |u - u_c| < w/2 and |v - v_c| < h/2, i.e. when c is
    inside the w x h rectangle centred on the star. The distinct star sets are the cells of
    the arrangement of those rectangles; every cell contains a point of the grid of midpoints
    between consecutive rectangle edges, so that grid enumerates them exactly (per group of
    mutually reachable stars).

    Parameters
    ----------
    ra, dec : ndarray
        Star positions, degrees.
    width_deg, height_deg : float
        Field extent along RA (x) and Dec (y), degrees.

    centres : bool
        Also return, for each constellation, a field centre (RA, Dec in degrees) that holds
        exactly it: the most interior grid point of its cell.

    Returns
    -------
    list of tuple of int
        Sorted star-index tuples, one per distinct constellation.
    ndarray, shape (k, 2)
        Only with ``centres=True``: the field centres.
    """
    labels = _components(ra, dec, width_deg, height_deg)
    order = np.argsort(labels, kind="stable")
    splits = np.flatnonzero(np.diff(labels[order])) + 1
    out: list[tuple[int, ...]] = []
    where: list[tuple[float, float]] = []
    for group in np.split(order, splits):
        if group.size == 1:
            out.append((int(group[0]),))
            where.append((float(ra[group[0]]), float(dec[group[0]])))
            continue
        u, v = _local_uv(ra[group], dec[group])
        ue = np.unique(np.concatenate([u - width_deg / 2, u + width_deg / 2]))
        ve = np.unique(np.concatenate([v - height_deg / 2, v + height_deg / 2]))
        um, vm = (ue[1:] + ue[:-1]) / 2.0, (ve[1:] + ve[:-1]) / 2.0
        pu, pv = (g.ravel() for g in np.meshgrid(um, vm, indexing="ij"))
        inside = ((np.abs(pu[:, None] - u[None, :]) < width_deg / 2)
                  & (np.abs(pv[:, None] - v[None, :]) < height_deg / 2))
        nonempty = inside.any(axis=1)
        cells, inverse = np.unique(inside[nonempty], axis=0, return_inverse=True)
        out.extend(tuple(int(s) for s in group[row]) for row in cells)
        if centres:
            # Most interior point of each cell: largest distance to the nearest rectangle edge.
            du = np.abs(np.abs(pu[:, None] - u[None, :]) - width_deg / 2).min(axis=1)
            dv = np.abs(np.abs(pv[:, None] - v[None, :]) - height_deg / 2).min(axis=1)
            margin = np.minimum(du, dv)[nonempty]
            cu, cv = pu[nonempty], pv[nonempty]
            cosd = np.cos(np.radians(dec[group].mean()))
            for c in range(len(cells)):
                pick = np.flatnonzero(inverse.ravel() == c)
                best = pick[np.argmax(margin[pick])]
                where.append((float((ra[group[0]] + cu[best] / cosd) % 360.0), float(cv[best])))
    return (out, np.array(where)) if centres else out


def star_centred_counts(
    ra: np.ndarray, dec: np.ndarray, width_deg: float = FIELD_WIDTH_DEG,
    height_deg: float = FIELD_HEIGHT_DEG,
) -> np.ndarray:
    """Number of stars in the field centred on each star (itself included)."""
    labels = _components(ra, dec, width_deg, height_deg)
    counts = np.ones(len(ra), dtype=int)
    for lab in np.unique(labels):
        group = np.flatnonzero(labels == lab)
        if group.size > 1:
            u, v = _local_uv(ra[group], dec[group])
            inside = ((np.abs(u[:, None] - u[None, :]) < width_deg / 2)
                      & (np.abs(v[:, None] - v[None, :]) < height_deg / 2))
            counts[group] = inside.sum(axis=1)
    return counts


def grid_counts(
    ra: np.ndarray, dec: np.ndarray, dec_limit: float = 11.5,
    width_deg: float = FIELD_WIDTH_DEG, height_deg: float = FIELD_HEIGHT_DEG,
) -> np.ndarray:
    """Star counts of the non-empty fields of a tiling of the band (rows of constant Dec)."""
    row = np.floor((dec + dec_limit) / height_deg).astype(int)
    centre_dec = -dec_limit + (row + 0.5) * height_deg
    # Fields along a row are width / cos(dec) wide in RA so that each spans 0.82 deg on the sky.
    n_cols = np.floor(360.0 * np.cos(np.radians(centre_dec)) / width_deg).astype(int)
    col = np.floor(ra / 360.0 * n_cols).astype(int)
    _, counts = np.unique(row * 100_000 + col, return_counts=True)
    return counts


#: Double stars closer than this merge into one spot (the spot size d of Fig. 3), pixels.
MERGE_PX: float = 2.0


def merged_observable(
    merge_px: float = MERGE_PX, *, mag_limit: float = 7.0, dec_limit: float = 11.5,
    catalog: GuideCatalog | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Observable stars after merging double stars closer than ``merge_px`` pixels.

    Merging runs over stars down to ``mag_limit + 0.5`` (two faint stars can merge into a
    visible one), then the ``mag_limit`` cut is applied.

    Returns
    -------
    ra, dec, mag : ndarray
        Degrees, degrees, V.
    hip : ndarray of int
        Hipparcos number of the brightest component of each (synthetic) star.
    """
    obs = observable_stars(catalog, mag_limit=mag_limit + 0.5, dec_limit=dec_limit)
    sep = float(np.degrees(merge_px * instrument.PIXEL_ANGLE_RAD))
    ra, dec, mag, src = merge_double_stars(obs.ra, obs.dec, obs.magnitude, sep)
    keep = mag < mag_limit
    return ra[keep], dec[keep], mag[keep], obs.hip[src[keep]]


def _histogram(sizes: np.ndarray, n_max: int = 9) -> dict[int, int]:
    sizes = np.asarray(sizes)
    hist = {k: int((sizes == k).sum()) for k in range(1, n_max + 1)}
    hist[n_max + 1] = int((sizes > n_max).sum())
    return hist


def run(
    *, full: bool = False, seed: int = 0, out_dir: Path | None = None, progress: bool = True
) -> Reproduction:
    """Reproduce paper Table 2 from Hipparcos (``full`` changes nothing: it takes ~1 s)."""
    del seed, progress  # deterministic and fast
    obs = observable_stars()
    ra_m, dec_m, _, _ = merged_observable(MERGE_PX)
    h_merged = _histogram([len(c) for c in constellations(ra_m, dec_m)])
    h_cons = _histogram([len(c) for c in constellations(obs.ra, obs.dec)])
    h_star = _histogram(star_centred_counts(obs.ra, obs.dec))
    h_grid = _histogram(grid_counts(obs.ra, obs.dec))
    index = [*range(1, 10), ">9"]
    table = pd.DataFrame({
        "paper (SAO)": [*PAPER_TABLE2.values(), 0],
        "ours: constellations": list(h_merged.values()),
        "ours: constellations, no merging": list(h_cons.values()),
        "ours: star-centred": list(h_star.values()),
        "ours: LOS grid": list(h_grid.values()),
    }, index=pd.Index(index, name="Star No."))
    table.loc["total"] = table.sum()
    table.loc["observable stars"] = [PAPER_N_OBSERVABLE, len(ra_m), len(obs), len(obs), len(obs)]
    notes = (
        f"Observable stars: Hipparcos-2, V < 7.0 (V from Hp and B-V, Bessell 2000), "
        f"|Dec| <= 11.5 deg at {DATE_OBS}: {len(obs)} (paper, SAO: {PAPER_N_OBSERVABLE}). "
        f"Field {FIELD_WIDTH_DEG:.4f} deg (x, RA) x {FIELD_HEIGHT_DEG:.4f} deg (y, Dec). "
        "'constellations' = every distinct star set one pointing can hold (cells of the "
        "arrangement of star-centred field rectangles); its total is the number of distinct "
        "recognition problems and is the closest reading of the paper's 4423 constellations. "
        "'star-centred' = one field centred on each star; 'LOS grid' = non-overlapping tiling of "
        "the band, non-empty fields only. Main column: double stars closer than "
        f"{MERGE_PX:g} px (the spot size d) are merged into synthetic stars (chapter Eq. "
        "2.10-2.12, Pogson-corrected) among stars to V 7.5 before the V < 7.0 cut, as the "
        "detector cannot separate them (this removes the Trapezium's 10+ star fields: the "
        "paper's maximum is 9)."
    )
    rep = Reproduction("table2", "Table 2: star number in the IFOV of GIIRS", table, notes)
    if out_dir is not None:
        rep.write(out_dir)
    return rep
