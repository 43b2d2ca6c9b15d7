"""The predicted star field: which catalogue stars the instrument should see, and where.

From the line of sight (LOS_RA, LOS_DEC), DATE-OBS and a time t_ref, every catalogue star
brighter than a limit is brought to its apparent place (``giirs.catalog.apparent``) and projected
into the detector with the line of sight advanced to t_ref at the sidereal rate (Eq. 15-18,
:func:`giirs.projection.los_at`). This is the prior of both recognisers
(:mod:`giirs.recognition`) and the predicted position of the navigation offset
(:mod:`giirs.navigation`).

Also here: stars too close to be told apart become one synthetic star (chapter 2.2.2), and the
angular distances of the paper's recogniser, in the image (Eq. 10) and in the catalogue
(Eq. 11).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from giirs import instrument, projection
from giirs.catalog.apparent import apparent_radec
from giirs.catalog.loaders import GuideCatalog, default_catalog
from giirs.geometry import on_detector

__all__ = [
    "CatalogStars",
    "FieldPrediction",
    "image_distance_deg",
    "catalog_distance_deg",
    "predict_field",
    "double_star_groups",
    "merge_double_candidates",
]

#: Half diagonal of the 256 x 330 frame, pixels (radius of the circle covering the field).
_HALF_DIAGONAL_PX = math.hypot(instrument.N_X / 2.0, instrument.N_Y / 2.0)
#: Largest catalogue-to-apparent shift (proper motion of the fastest stars over ~35 yr plus
#: aberration), pixels: candidates are searched this much wider on catalogue positions.
_APPARENT_MARGIN_PX = 40.0

@dataclasses.dataclass(frozen=True)
class CatalogStars:
    """A selection of catalogue stars at their apparent places.

    Attributes
    ----------
    rows : ndarray of int
        Rows in the catalogue.
    hip : ndarray of int
        Hipparcos numbers.
    magnitude : ndarray
        Magnitudes in the selection's band.
    ra, dec : ndarray
        Apparent places, degrees.
    """

    rows: np.ndarray
    hip: np.ndarray
    magnitude: np.ndarray
    ra: np.ndarray
    dec: np.ndarray

    def __len__(self) -> int:
        return int(self.rows.size)

    def index_of(self, hip: int) -> int | None:
        """Position of Hipparcos star ``hip`` in the selection, or None when it is not in it."""
        where = np.flatnonzero(self.hip == int(hip))
        return int(where[0]) if where.size else None


@dataclasses.dataclass(frozen=True)
class FieldPrediction(CatalogStars):
    """Catalogue stars predicted in and around the field at t_ref, brightest first.

    Attributes
    ----------
    rows, hip, magnitude, ra, dec
        As in :class:`CatalogStars` (apparent places at DATE-OBS).
    x, y : ndarray
        Predicted pixel positions at t_ref under the nominal line of sight.
    """

    x: np.ndarray
    y: np.ndarray


# -- Eq. 10 and 11 -----------------------------------------------------------------------------
def image_distance_deg(
    x1: np.ndarray | float, y1: np.ndarray | float, x2: np.ndarray | float,
    y2: np.ndarray | float, pixel_angle_rad: float = instrument.PIXEL_ANGLE_RAD,
) -> np.ndarray:
    """Angular distance of two star spots, d = psi sqrt(dx^2 + dy^2) (Eq. 10), degrees."""
    return np.degrees(pixel_angle_rad * np.hypot(np.subtract(x1, x2), np.subtract(y1, y2)))


def catalog_distance_deg(
    ra1: np.ndarray | float, dec1: np.ndarray | float, ra2: np.ndarray | float,
    dec2: np.ndarray | float,
) -> np.ndarray:
    """Angular distance of two catalogue stars by Eq. 11, degrees.

    d = arccos(sin d_m sin d_n + cos d_m cos d_n cos(a_m - a_n)); in float64 this is good to
    ~1e-8 rad (2e-4 px) at the sub-degree separations of a GIIRS field.
    """
    a1, d1, a2, d2 = (np.radians(np.asarray(v, float)) for v in (ra1, dec1, ra2, dec2))
    c = np.sin(d1) * np.sin(d2) + np.cos(d1) * np.cos(d2) * np.cos(a1 - a2)
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


# -- the predicted field -------------------------------------------------------------------------
@functools.lru_cache(maxsize=8)
def _bright_stars(catalog: GuideCatalog, mag_limit: float, band: str
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Rows brighter than ``mag_limit`` and their unit vectors (contiguous), cached.

    One field is one cone: a dot product with all of them (some 16 000 below V 7) takes
    0.02 ms, a seventh of a query of the cube partition (``giirs.catalog.ConeSearch``, made for
    many cones at once).
    """
    mag = catalog.magnitude(band)
    rows = np.flatnonzero(np.isfinite(mag) & (mag < mag_limit))
    return rows, np.ascontiguousarray(catalog.unit_vectors[rows])


def predict_field(
    los_ra: float,
    los_dec: float,
    date_obs: str,
    t_ref: float,
    *,
    sat_lon: float = instrument.FY4A_LONGITUDE_DEG,
    catalog: GuideCatalog | None = None,
    mag_limit: float = 7.0,
    band: str = "V",
    margin_px: float = 20.0,
) -> FieldPrediction:
    """Catalogue stars whose predicted position at t_ref is within ``margin_px`` of the frame.

    Parameters
    ----------
    los_ra, los_dec : float
        Line of sight at the first frame (apparent, degrees; DESIGN.md section 2).
    date_obs : str
        DATE-OBS (UTC ISO) of the first frame; the apparent places are computed for it (they
        change by < 1e-4 px during a sequence).
    t_ref : float
        Time of the positions, seconds after the first frame; the line of sight advances at the
        sidereal rate (:func:`giirs.projection.los_at`).
    sat_lon : float
        Sub-satellite longitude, degrees east.
    catalog : GuideCatalog, optional
        Default: Hipparcos (:func:`default_catalog`).
    mag_limit : float
        Faintest magnitude kept.
    band : str
        ``"V"`` or ``"Hp"``.
    margin_px : float
        Margin around the frame, pixels.

    Returns
    -------
    FieldPrediction
        The candidate stars, sorted by magnitude (brightest first).
    """
    catalog = catalog if catalog is not None else default_catalog()
    rows_all, units = _bright_stars(catalog, float(mag_limit), band)
    ra_t, dec_t = projection.los_at(los_ra, los_dec, t_ref)
    radius_px = _HALF_DIAGONAL_PX + margin_px + _APPARENT_MARGIN_PX
    boresight = projection.radec_to_unit(float(ra_t), float(dec_t))
    cos_radius = math.cos(radius_px * instrument.PIXEL_ANGLE_RAD)
    rows = rows_all[np.flatnonzero(units @ boresight >= cos_radius)]
    sub = catalog.subset(rows)
    ra, dec = apparent_radec(sub, date_obs, sat_lon)
    x, y = projection.radec_to_pixel(ra, dec, float(ra_t), dec_t)
    inside = on_detector(x, y, margin=-margin_px)
    mag = sub.magnitude(band)
    order = np.flatnonzero(inside)[np.argsort(mag[inside], kind="stable")]
    return FieldPrediction(rows=rows[order], hip=sub.hip[order], magnitude=mag[order],
                           ra=ra[order], dec=dec[order], x=x[order], y=y[order])


def double_star_groups(field: FieldPrediction, max_sep_px: float) -> list[np.ndarray]:
    """Indices of the predicted stars that make one spot, brightest first (chapter 2.2.2).

    Each group is the brightest star not yet grouped and every other ungrouped star closer
    than ``max_sep_px`` to it (``field`` is sorted brightest first); a star far from all
    others is a group of its own.
    """
    n = len(field)
    if max_sep_px <= 0 or n < 2:
        return [np.array([i]) for i in range(n)]
    d = np.hypot(field.x[:, None] - field.x[None, :], field.y[:, None] - field.y[None, :])
    used = np.zeros(n, bool)
    groups = []
    for i in range(n):
        if not used[i]:
            group = np.flatnonzero(~used & (d[i] < max_sep_px))
            used[group] = True
            groups.append(group)
    return groups


def merge_double_candidates(field: FieldPrediction, max_sep_px: float) -> FieldPrediction:
    """Merge predicted stars closer than ``max_sep_px`` into synthetic stars (chapter 2.2.2).

    Components are grouped around the brightest remaining star (:func:`double_star_groups`);
    the synthetic star sits at the flux-weighted photocentre (Eq. 2.11, nearer the brighter)
    with the magnitude of the summed flux (Eq. 2.10 with Pogson's 10^(-0.4 m)) and keeps the
    brightest component's identity. A field without close pairs is returned as it is.
    """
    groups = double_star_groups(field, max_sep_px)
    if len(groups) == len(field):
        return field
    keep, x, y, ra, dec, mag = [], [], [], [], [], []
    for group in groups:
        f = 10.0 ** (-0.4 * field.magnitude[group])
        w = f / f.sum()
        keep.append(group[0])
        x.append(float(w @ field.x[group]))
        y.append(float(w @ field.y[group]))
        ra.append(float(w @ field.ra[group]))
        dec.append(float(w @ field.dec[group]))
        mag.append(float(-2.5 * np.log10(f.sum())))
    k = np.array(keep)
    return FieldPrediction(rows=field.rows[k], hip=field.hip[k], magnitude=np.array(mag),
                           ra=np.array(ra), dec=np.array(dec), x=np.array(x), y=np.array(y))
