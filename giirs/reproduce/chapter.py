"""Chapter 2 (star catalogue processing): Table 2.1, the partition statistics, guide-star selection.

* Table 2.1 / Eq. 2.1: number of stars brighter than Mv over the whole sky, against the SAO
  J2000 counts of Table 2.1 and the empirical N = 6.57 exp(1.08 Mv).
* Section 2.1.3: inscribed-cube partition with N = 9 (486 sub-blocks) of the stars brighter
  than 6 Mv: stars per sub-block max / min / mean (chapter: 39 / 2 / 10.61).
* Section 2.2.1: stars per 12 x 12 deg field over random boresights (Fig. 2.5: max 63, min 2,
  mean 17.8) and uniform guide-star selection with C = 6 over 6 x 100 x 100 boresights
  (5103 -> 3360 stars; Fig. 2.6: max 28, min 2, mean 11.9 per field after selection).

Magnitudes are Hipparcos V estimated from Hp and B-V (Bessell 2000; giirs.catalog.hipparcos);
"brighter than m" is V < m. Fields are circles of the 12 x 12 deg field's solid angle (r = 6.77
deg; the chapter's FOV is "such as a circular FOV").
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from giirs.catalog.loaders import default_catalog
from giirs.catalog.partition import ConeSearch, CubePartition
from giirs.catalog.selection import equal_area_radius_deg, select_uniform
from giirs.reproduce import Reproduction, figures

__all__ = ["TABLE_2_1", "eq_2_1", "magnitude_counts", "partition_stats", "run"]

#: Chapter Table 2.1: magnitude -> total number of stars (SAO J2000).
TABLE_2_1: dict[float, int] = {
    3.0: 155, 3.5: 260, 4.0: 480, 4.5: 871, 5.0: 1571, 5.5: 2859, 6.0: 5103, 6.5: 9040,
    7.0: 15935, 7.5: 26584, 8.0: 46172,
}


def eq_2_1(mv: np.ndarray | float) -> np.ndarray:
    """Empirical total star count N = 6.57 exp(1.08 Mv) (chapter Eq. 2.1)."""
    return 6.57 * np.exp(1.08 * np.asarray(mv, float))


def magnitude_counts(mag: np.ndarray, limits: list[float] | None = None) -> pd.Series:
    """Number of stars brighter than (V <) each limit."""
    limits = limits if limits is not None else list(TABLE_2_1)
    mag = np.asarray(mag, float)
    return pd.Series([int((mag < m).sum()) for m in limits], index=limits)


def partition_stats(unit: np.ndarray, n: int = 9) -> dict[str, float]:
    """Stars per sub-block of the N x N inscribed-cube partition: blocks, max, min, mean."""
    num = np.bincount(CubePartition(n).assign(unit), minlength=6 * n * n)
    return {"blocks": 6 * n * n, "max": int(num.max()), "min": int(num.min()),
            "mean": float(num.mean())}


def _random_boresights(k: int, rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=(k, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def run(
    *, full: bool = False, seed: int = 0, out_dir: Path | None = None, progress: bool = True
) -> Reproduction:
    """Reproduce the chapter's catalogue statistics.

    Default: selection over 6 x 100 x 100 boresights and 10 000 random fields (seconds);
    ``full=True``: the chapter's 6 x 100 x 100 boresights and 100 000 random fields.
    """
    del progress
    rng = np.random.default_rng(seed)
    cat = default_catalog()
    mag = cat.magnitude("V")
    ours = magnitude_counts(mag)
    rows: list[tuple[str, float, float]] = []
    for m, count in TABLE_2_1.items():
        rows.append((f"N(V < {m:.1f})", count, float(ours[m])))
    bright = cat.brighter_than(6.0)
    part = partition_stats(bright.unit_vectors, 9)
    rows += [
        ("partition N=9: sub-blocks", 486, part["blocks"]),
        ("partition N=9: max stars per block", 39, part["max"]),
        ("partition N=9: min stars per block", 2, part["min"]),
        ("partition N=9: mean stars per block", 10.61, part["mean"]),
    ]
    radius = equal_area_radius_deg(12.0, 12.0)
    n_random = 100_000 if full else 10_000
    search = ConeSearch(bright.unit_vectors, radius)
    off, _ = search.query_unit(_random_boresights(n_random, rng), radius)
    per_field = np.diff(off)
    n_grid = 100  # the chapter's 60 000 boresights take ~1.5 s
    sel = select_uniform(bright.unit_vectors, bright.v, c=6, n=n_grid, fov_radius_deg=radius)
    kept = bright.subset(sel.keep)
    off2, _ = ConeSearch(kept.unit_vectors, radius).query_unit(
        _random_boresights(n_random, rng), radius)
    after = np.diff(off2)
    rows += [
        (f"random 12x12 fields ({n_random}): max stars", 63, int(per_field.max())),
        ("random fields: min stars", 2, int(per_field.min())),
        ("random fields: mean stars", 17.8, float(per_field.mean())),
        ("guide stars V<6 before selection", 5103, len(bright)),
        (f"after selection C=6, 6x{n_grid}x{n_grid} boresights", 3360, sel.n_selected),
        ("after selection: max stars per field", 28, int(after.max())),
        ("after selection: min stars per field", 2, int(after.min())),
        ("after selection: mean stars per field", 11.9, float(after.mean())),
    ]
    table = pd.DataFrame(rows, columns=["quantity", "chapter", "ours"]).set_index("quantity")
    table["Eq. 2.1"] = [float(eq_2_1(m)) for m in TABLE_2_1] + [np.nan] * (len(rows) - 11)
    notes = (
        "Catalogue: Hipparcos-2 (117 955 stars), V from Hp and B-V (Bessell 2000 Table 2, "
        "~0.02 mag); the chapter used SAO J2000. Fields: circles of the 12 x 12 deg solid angle "
        f"(r = {radius:.2f} deg). Partition: inscribed cube, equal-angle sub-blocks. "
        "Selection: the C = 6 brightest stars of every field around the 6 n^2 sub-block axes "
        "are kept; 'after selection' field statistics use random boresights like Fig. 2.6."
    )
    figures: dict[str, Path] = {}
    if out_dir is not None:
        figures = _figures(Path(out_dir), ours, per_field, after)
    rep = Reproduction("chapter", "Chapter 2: star catalogue, partition and guide-star selection",
                       table, notes, figures)
    if out_dir is not None:
        rep.write(out_dir)
    return rep


def _figures(out: Path, counts: pd.Series, before: np.ndarray, after: np.ndarray) -> dict:
    """Star counts vs magnitude (Table 2.1, Eq. 2.1) and Fig. 2.5 / 2.6 style histograms."""
    plt = figures.pyplot()
    mags = np.array(list(TABLE_2_1))
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.semilogy(mags, list(TABLE_2_1.values()), "o", label="Table 2.1 (SAO)")
    ax.semilogy(mags, counts.values, "s", mfc="none", label="Hipparcos V (ours)")
    grid = np.linspace(2.5, 8.5, 50)
    ax.semilogy(grid, eq_2_1(grid), "-", label="Eq. 2.1")
    ax.set_xlabel("limiting magnitude Mv")
    ax.set_ylabel("stars brighter, whole sky")
    ax.legend()
    f1 = figures.save(fig, out / "chapter_star_counts.png")
    fig, ax = plt.subplots(figsize=(5, 3.5))
    bins = np.arange(0, max(before.max(), after.max()) + 2) - 0.5
    ax.hist(before, bins=bins, density=True, histtype="step", label="before selection (Fig. 2.5)")
    ax.hist(after, bins=bins, density=True, histtype="step", label="after, C = 6 (Fig. 2.6)")
    ax.set_xlabel("guide stars in a 12 x 12 deg field")
    ax.set_ylabel("probability")
    ax.legend()
    f2 = figures.save(fig, out / "chapter_selection.png")
    return {"star_counts": f1, "selection": f2}
