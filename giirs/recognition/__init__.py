"""Star recognition: which catalogue star is each detected star, and which is the predicted one.

:func:`recognise` is the one entry point. It predicts the candidates (catalogue stars brighter
than ``mag_limit`` whose apparent place, projected with the nominal line of sight at t_ref, lies
near the frame; :mod:`giirs.field`), merges the double stars among them into the single spots
the detector sees, and hands detections and candidates to the recogniser that
``RecognitionConfig.method`` names:

``"prior"`` (default) -- :func:`recognise_prior` (:mod:`giirs.recognition.prior`), ours: the
    pointing prior, an offset hypothesis per (detection, candidate) pair, likelihood voting, and
    a refusal instead of a guess when two interpretations are close.
``"paper"`` -- :func:`recognise_paper` (:mod:`giirs.recognition.paper`), Zhang et al. (2019),
    Section III-C: Eq. 10 / Eq. 11 distances, star triangles, distance pairs and the
    single-star rule.

Modules: ``config`` (:class:`RecognitionConfig`), ``outcome`` (:class:`Recognition`,
:class:`Identification` and the two ways a recogniser ends: adopt an assignment or refuse with
a reason), ``prior`` and ``paper`` (the recognisers).
"""

from __future__ import annotations

import numpy as np

from giirs import instrument
from giirs.catalog.loaders import GuideCatalog, default_catalog
from giirs.field import merge_double_candidates, predict_field
from giirs.recognition.config import METHODS, RecognitionConfig
from giirs.recognition.outcome import Identification, Recogniser, Recognition, refuse
from giirs.recognition.paper import recognise_paper
from giirs.recognition.prior import recognise_prior

__all__ = [
    "METHODS",
    "RecognitionConfig",
    "Identification",
    "Recognition",
    "Recogniser",
    "recognise",
    "recognise_prior",
    "recognise_paper",
]

_RECOGNISERS: dict[str, Recogniser] = {"prior": recognise_prior, "paper": recognise_paper}
_DEFAULT_CONFIG = RecognitionConfig()


def recognise(
    x: np.ndarray,
    y: np.ndarray,
    flux: np.ndarray | None,
    *,
    los_ra: float,
    los_dec: float,
    date_obs: str,
    t_ref: float,
    target_hip: int | None,
    sat_lon: float = instrument.FY4A_LONGITUDE_DEG,
    catalog: GuideCatalog | None = None,
    config: RecognitionConfig = _DEFAULT_CONFIG,
) -> Recognition:
    """Identify the detected stars and the predicted star (paper Section III-C, improved).

    Parameters
    ----------
    x, y : ndarray
        Measured pixel positions of the detected stars at ``t_ref`` (DESIGN.md section 1).
    flux : ndarray or None
        Their energies per frame, counts (Eq. 19 scale), or NaN / None when unknown.
    los_ra, los_dec : float
        Line of sight at the first frame (apparent place frame), degrees.
    date_obs : str
        DATE-OBS of the first frame, UTC ISO.
    t_ref : float
        Time of the positions, seconds after the first frame.
    target_hip : int or None
        Hipparcos number of the predicted star (TARGHIP), if any.
    sat_lon : float
        Sub-satellite longitude, degrees east.
    catalog : GuideCatalog, optional
        Default: Hipparcos.
    config : RecognitionConfig
        Default: ``RecognitionConfig()``. ``config.method`` picks ``"prior"``
        (:func:`recognise_prior`) or ``"paper"`` (:func:`recognise_paper`).

    Returns
    -------
    Recognition
        Status, reason, identifications, target index and confidence. Status ``ok`` means
        every identification has a finite predicted position, and so does the target's.
    """
    x, y = np.asarray(x, float).ravel(), np.asarray(y, float).ravel()
    if x.size == 0:
        return refuse("no detected stars")
    catalog = catalog if catalog is not None else default_catalog()
    field = predict_field(los_ra, los_dec, date_obs, t_ref, sat_lon=sat_lon, catalog=catalog,
                          mag_limit=config.mag_limit, band=config.band,
                          margin_px=config.candidate_margin_px)
    field = merge_double_candidates(field, config.double_star_px)
    return _RECOGNISERS[config.method](x, y, flux, field, target_hip=target_hip,
                                       catalog=catalog, config=config)
