"""Navigation output: how far the predicted star is from where the catalogue says it should be.

For the predicted star (TARGHIP) the pipeline has its measured centroid at t_ref (trajectory
fit) and its predicted position (catalogue -> apparent place at DATE-OBS -> Eq. 15-18 with the
nominal line of sight at t_ref). Their difference is the pointing (navigation) error that image
navigation corrects: along x (east-west, right ascension) and y (north-south, declination), in
pixels and in microradians (psi = 56 microrad per pixel).
"""

from __future__ import annotations

import math

from giirs import instrument
from giirs.catalog.loaders import GuideCatalog, default_catalog
from giirs.field import predict_field

__all__ = ["SEARCH_MARGIN_PX", "navigation_offset", "predicted_position"]

#: How far outside the frame :func:`predicted_position` looks for the star, pixels: well
#: beyond any pointing error, so that a far-off prediction is still reported.
SEARCH_MARGIN_PX = 200.0


def navigation_offset(
    measured_x: float, measured_y: float, predicted_x: float, predicted_y: float
) -> dict[str, float]:
    """Offset of the measured centroid from the predicted position.

    Parameters
    ----------
    measured_x, measured_y : float
        Measured centroid at t_ref, pixels.
    predicted_x, predicted_y : float
        Predicted position at t_ref, pixels.

    Returns
    -------
    dict
        ``measured_x, measured_y, predicted_x, predicted_y`` (pixels), ``dx_px, dy_px``
        (measured - predicted, pixels; +x is the drift direction, towards smaller right
        ascension, +y towards smaller declination) and ``dx_urad, dy_urad`` (the same in
        microradians, d * psi).
    """
    dx = float(measured_x) - float(predicted_x)
    dy = float(measured_y) - float(predicted_y)
    urad = instrument.PIXEL_ANGLE_RAD * 1e6
    return {
        "measured_x": float(measured_x),
        "measured_y": float(measured_y),
        "predicted_x": float(predicted_x),
        "predicted_y": float(predicted_y),
        "dx_px": dx,
        "dy_px": dy,
        "dx_urad": dx * urad,
        "dy_urad": dy * urad,
    }


def predicted_position(hip: int, *, los_ra: float, los_dec: float, date_obs: str, t_ref: float,
                       sat_lon: float = instrument.FY4A_LONGITUDE_DEG,
                       catalog: GuideCatalog | None = None) -> tuple[float, float]:
    """Predicted pixel position of Hipparcos star ``hip`` at t_ref (nominal line of sight).

    Parameters are those of :func:`giirs.field.predict_field` (the star, of any magnitude,
    must be within :data:`SEARCH_MARGIN_PX` of the frame).

    Raises
    ------
    KeyError
        If the star is not within the frame (plus the margin) or not in the catalogue.
    """
    catalog = catalog if catalog is not None else default_catalog()
    catalog.index_of(hip)  # KeyError for unknown stars
    field = predict_field(los_ra, los_dec, date_obs, t_ref, sat_lon=sat_lon, catalog=catalog,
                          mag_limit=math.inf, margin_px=SEARCH_MARGIN_PX)
    k = field.index_of(hip)
    if k is None:
        raise KeyError(f"HIP {hip} is not near the field of LOS ({los_ra}, {los_dec})")
    return float(field.x[k]), float(field.y[k])
