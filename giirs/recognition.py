"""Star recognition: which catalogue star is each detected star, and which is the predicted one.

Two methods share one interface (:func:`recognise`, selected by ``RecognitionConfig.method``):

``"paper"`` -- :func:`recognise_paper`, the method of Zhang et al. (2019), Section III-C:
    angular distances in the image (Eq. 10, d = psi * pixel distance) and in the catalogue
    (Eq. 11), star triangles with their stars sorted by y (by declination, decreasing, for the
    catalogue: y grows as declination falls), matched when all three distances agree within
    0.00454 deg (sqrt(2) pixels); two stars are matched by their one distance, and a single
    detected star is taken as the predicted star. The paper reports 93.75-100 % success.

``"prior"`` (default) -- :func:`recognise_prior`, ours. Navigation needs better than the paper's
    ~95 %, and the instrument knows roughly where it points: LOS_RA/LOS_DEC and DATE-OBS give the
    predicted pixel position of every catalogue star (apparent place, Eq. 15-18, the line of
    sight advancing at the sidereal rate to t_ref). The unknown is a pointing error of up to
    ``max_pointing_error_px``. Every (detected star, candidate) pair proposes an offset; each
    offset hypothesis is refined, the detected stars are matched one-to-one to the shifted
    predictions, and the hypothesis is scored by a log-likelihood: a reward per match minus the
    position residuals, the magnitude residuals (measured flux -> magnitude by Eq. 19 against the
    catalogue, loose tolerances, relative between stars and absolute), the pointing-error prior,
    unmatched detections and bright predicted stars that should have been seen but were not.
    Because the field is not rotated, a pair of stars is matched by its separation *vector*,
    not only its length. The best interpretation's posterior against all conflicting
    interpretations (and against "nothing matches") is the confidence; below
    ``min_confidence`` the method refuses (status ``not_recognised``, with the reason) instead of
    guessing.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
from scipy.optimize import linear_sum_assignment

from giirs import instrument, projection
from giirs.catalog.apparent import apparent_radec
from giirs.catalog.loaders import GuideCatalog, default_catalog
from giirs.catalog.partition import ConeSearch
from giirs.geometry import on_detector

__all__ = [
    "RecognitionConfig",
    "Identification",
    "Recognition",
    "FieldPrediction",
    "image_distance_deg",
    "catalog_distance_deg",
    "predict_field",
    "merge_double_candidates",
    "recognise",
    "recognise_prior",
    "recognise_paper",
]

#: Half diagonal of the 256 x 330 frame, pixels (radius of the circle covering the field).
_HALF_DIAGONAL_PX = math.hypot(instrument.N_X / 2.0, instrument.N_Y / 2.0)
#: Largest catalogue-to-apparent shift (proper motion of the fastest stars over ~35 yr plus
#: aberration), pixels: candidates are searched this much wider on catalogue positions.
_APPARENT_MARGIN_PX = 40.0


@dataclasses.dataclass(frozen=True)
class RecognitionConfig:
    """Parameters of star recognition.

    Attributes
    ----------
    method : str
        ``"prior"`` (ours, default) or ``"paper"`` (Section III-C).
    match_tol_deg : float
        Matching threshold of distances / positions, degrees (paper: 0.00454 = sqrt(2) px).
    max_pointing_error_px : float
        Largest pointing error allowed for, pixels: catalogue stars are candidates if their
        predicted position is within this margin of the frame.
    mag_limit : float
        Faintest catalogue magnitude considered (GIIRS sensitivity: 7.0).
    band : str
        Catalogue band matching the detector's magnitude scale of Eq. 19 (``"V"`` or ``"Hp"``).
    position_sigma_px : float
        Scatter of measured-minus-predicted positions once the offset is removed, pixels.
    match_reward : float
        Log-likelihood gain per matched star (a chance coincidence within the tolerance is
        ~1e-4 likely in these sparse fields, log(1e4) ~ 9).
    unmatched_penalty : float
        Log-likelihood cost of a detection left unmatched (false detection or uncatalogued).
    missing_mag : float
        Predicted in-frame stars brighter than this should have been detected ...
    missing_penalty : float
        ... and cost this much when no detection matches them.
    edge_margin_px : float
        Stars predicted within this distance of the frame edge are not counted as missing.
    use_magnitudes : bool
        Use the measured fluxes (Eq. 19) in the score.
    mag_sigma_rel : float
        Tolerance of magnitude differences between matched stars, mag.
    mag_sigma_abs : float
        Tolerance of the absolute magnitude scale (flux calibration), mag.
    min_confidence : float
        Refuse when the best interpretation's posterior is below this.
    double_star_px : float
        Catalogue stars closer than this make one spot (chapter 2.2.2): they become one
        synthetic candidate at the photocentre with the summed flux, identified by its
        brightest component (0 disables).
    """

    method: str = "prior"
    match_tol_deg: float = 0.00454
    max_pointing_error_px: float = 20.0
    mag_limit: float = 7.0
    band: str = "V"
    position_sigma_px: float = 0.5
    match_reward: float = 9.0
    unmatched_penalty: float = 3.0
    missing_mag: float = 6.5
    missing_penalty: float = 3.0
    edge_margin_px: float = 3.0
    use_magnitudes: bool = True
    mag_sigma_rel: float = 0.5
    mag_sigma_abs: float = 1.0
    min_confidence: float = 0.99
    double_star_px: float = 2.0

    def __post_init__(self) -> None:
        if self.method not in ("prior", "paper"):
            raise ValueError(f"method must be 'prior' or 'paper', got {self.method!r}")

    @property
    def match_tol_px(self) -> float:
        """Matching threshold in pixels (sqrt(2) for the paper's 0.00454 deg)."""
        return math.radians(self.match_tol_deg) / instrument.PIXEL_ANGLE_RAD


@dataclasses.dataclass(frozen=True)
class Identification:
    """A detected star identified with a catalogue star.

    Attributes
    ----------
    star : int
        Index into the detected stars (x, y, flux).
    hip : int
        Hipparcos number (-1 for catalogues without one).
    catalog_id : str
        ``"HIP 12345"``.
    magnitude : float
        Catalogue magnitude in the configured band.
    confidence : float
        Posterior probability of this identification, 0..1.
    predicted_x, predicted_y : float
        Predicted pixel position at t_ref from the catalogue, the apparent place and the nominal
        line of sight (no pointing correction).
    """

    star: int
    hip: int
    catalog_id: str
    magnitude: float
    confidence: float
    predicted_x: float
    predicted_y: float


@dataclasses.dataclass(frozen=True)
class Recognition:
    """Outcome of star recognition.

    Attributes
    ----------
    status : str
        ``"ok"`` or ``"not_recognised"``.
    reason : str
        Why not, in one line (empty when ok, or a note when a rule was applied).
    identifications : tuple of Identification
        The identified detected stars.
    target : int or None
        Index into the detected stars of the predicted star (TARGHIP), if identified.
    confidence : float
        Posterior of the adopted interpretation, 0..1.
    """

    status: str
    reason: str
    identifications: tuple[Identification, ...]
    target: int | None
    confidence: float

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def catalog_ids(self, n_stars: int) -> list[str | None]:
        """Catalogue id of each of ``n_stars`` detected stars (None where unidentified)."""
        ids: list[str | None] = [None] * n_stars
        for ident in self.identifications:
            ids[ident.star] = ident.catalog_id
        return ids


@dataclasses.dataclass(frozen=True)
class FieldPrediction:
    """Catalogue stars predicted in and around the field at t_ref.

    Attributes
    ----------
    rows : ndarray of int
        Rows in the catalogue.
    hip : ndarray of int
        Hipparcos numbers.
    magnitude : ndarray
        Magnitudes in the configured band.
    ra, dec : ndarray
        Apparent places at DATE-OBS, degrees.
    x, y : ndarray
        Predicted pixel positions at t_ref under the nominal line of sight.
    """

    rows: np.ndarray
    hip: np.ndarray
    magnitude: np.ndarray
    ra: np.ndarray
    dec: np.ndarray
    x: np.ndarray
    y: np.ndarray

    def __len__(self) -> int:
        return int(self.rows.size)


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


# -- the prior: predicted field ------------------------------------------------------------------
@functools.lru_cache(maxsize=8)
def _bright_index(catalog: GuideCatalog, mag_limit: float, band: str) -> tuple:
    """Rows brighter than ``mag_limit`` and a cone-search index over them (cached)."""
    mag = catalog.magnitude(band)
    rows = np.flatnonzero(np.isfinite(mag) & (mag < mag_limit))
    search = ConeSearch(catalog.unit_vectors[rows], max_radius_deg=1.5)
    return rows, search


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
    rows_all, search = _bright_index(catalog, float(mag_limit), band)
    ra_t, dec_t = projection.los_at(los_ra, los_dec, t_ref)
    radius_px = _HALF_DIAGONAL_PX + margin_px + _APPARENT_MARGIN_PX
    radius = math.degrees(radius_px * instrument.PIXEL_ANGLE_RAD)
    if radius <= search.max_radius_deg:
        local = search.cone(float(ra_t), float(dec_t), radius)
    else:  # very large margins: test every bright star
        q = projection.radec_to_unit(float(ra_t), float(dec_t))
        local = np.flatnonzero(catalog.unit_vectors[rows_all] @ q >= math.cos(math.radians(radius)))
    rows = rows_all[local]
    sub = catalog.subset(rows)
    ra, dec = apparent_radec(sub, date_obs, sat_lon)
    x, y = projection.radec_to_pixel(ra, dec, float(ra_t), dec_t)
    inside = on_detector(x, y, margin=-margin_px)
    mag = sub.magnitude(band)
    order = np.flatnonzero(inside)[np.argsort(mag[inside], kind="stable")]
    return FieldPrediction(rows=rows[order], hip=sub.hip[order], magnitude=mag[order],
                           ra=ra[order], dec=dec[order], x=x[order], y=y[order])


def merge_double_candidates(field: FieldPrediction, max_sep_px: float) -> FieldPrediction:
    """Merge predicted stars closer than ``max_sep_px`` into synthetic stars (chapter 2.2.2).

    Components are grouped around the brightest remaining star; the synthetic star sits at the
    flux-weighted photocentre (Eq. 2.11, nearer the brighter) with the magnitude of the summed
    flux (Eq. 2.10 with Pogson's 10^(-0.4 m)) and keeps the brightest component's identity.
    """
    if max_sep_px <= 0 or len(field) < 2:
        return field
    d = np.hypot(field.x[:, None] - field.x[None, :], field.y[:, None] - field.y[None, :])
    if not np.any(np.triu(d < max_sep_px, 1)):
        return field
    used = np.zeros(len(field), bool)
    keep, x, y, ra, dec, mag = [], [], [], [], [], []
    for i in range(len(field)):  # field is sorted brightest first
        if used[i]:
            continue
        group = np.flatnonzero(~used & (d[i] < max_sep_px))
        used[group] = True
        f = 10.0 ** (-0.4 * field.magnitude[group])
        w = f / f.sum()
        keep.append(i)
        x.append(float(w @ field.x[group]))
        y.append(float(w @ field.y[group]))
        ra.append(float(w @ field.ra[group]))
        dec.append(float(w @ field.dec[group]))
        mag.append(float(-2.5 * np.log10(f.sum())))
    k = np.array(keep)
    return FieldPrediction(rows=field.rows[k], hip=field.hip[k], magnitude=np.array(mag),
                           ra=np.array(ra), dec=np.array(dec), x=np.array(x), y=np.array(y))


def _measured_magnitudes(flux: np.ndarray | None, n: int) -> np.ndarray:
    if flux is None:
        return np.full(n, np.nan)
    flux = np.asarray(flux, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        mag = np.where(flux > 0, instrument.magnitude_from_energy(np.where(flux > 0, flux, 1.0)),
                       np.nan)
    return mag


def _empty(reason: str) -> Recognition:
    return Recognition("not_recognised", reason, (), None, 0.0)


def _result(
    assign: dict[int, int], field: FieldPrediction, catalog: GuideCatalog,
    target_hip: int | None, conf_star: dict[int, float], confidence: float, note: str = "",
) -> Recognition:
    """Build the Recognition of an adopted assignment (detected index -> field index)."""
    idents = tuple(
        Identification(
            star=int(j), hip=int(field.hip[k]), catalog_id=catalog.catalog_id(int(field.rows[k])),
            magnitude=float(field.magnitude[k]), confidence=float(conf_star.get(j, confidence)),
            predicted_x=float(field.x[k]), predicted_y=float(field.y[k]),
        )
        for j, k in sorted(assign.items())
    )
    target = None
    if target_hip is not None:
        target = next((i.star for i in idents if i.hip == int(target_hip)), None)
        if target is None:
            names = ", ".join(i.catalog_id for i in idents) or "none"
            reason = f"predicted star HIP {target_hip} not among the identified ({names})"
            return Recognition("not_recognised", reason, idents, None, confidence)
    return Recognition("ok", note, idents, target, confidence)


# -- ours: prior + offset voting -----------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class _Hypothesis:
    assign: tuple[tuple[int, int], ...]  # (detected, field) pairs
    offset: tuple[float, float]
    score: float


def _match(
    x: np.ndarray, y: np.ndarray, fx: np.ndarray, fy: np.ndarray, offset: np.ndarray, tol: float
) -> list[tuple[int, int]]:
    """One-to-one matching of detections to shifted predictions within ``tol`` pixels."""
    d = np.hypot(x[:, None] - (fx[None, :] + offset[0]), y[:, None] - (fy[None, :] + offset[1]))
    cost = np.where(d <= tol, d, 1e6)
    r, c = linear_sum_assignment(cost)
    return [(int(a), int(b)) for a, b in zip(r, c, strict=True) if d[a, b] <= tol]


def _score(
    pairs: list[tuple[int, int]], offset: np.ndarray, x: np.ndarray, y: np.ndarray,
    m_meas: np.ndarray, field: FieldPrediction, cfg: RecognitionConfig,
) -> float:
    """Log-likelihood score of an interpretation (see the module docstring)."""
    sigma_point = max(cfg.max_pointing_error_px / 2.0, 1e-6)
    s = -0.5 * float(offset @ offset) / sigma_point**2
    s -= cfg.unmatched_penalty * (len(x) - len(pairs))
    if pairs:
        j = np.array([p[0] for p in pairs])
        k = np.array([p[1] for p in pairs])
        r2 = (x[j] - field.x[k] - offset[0]) ** 2 + (y[j] - field.y[k] - offset[1]) ** 2
        s += cfg.match_reward * len(pairs) - 0.5 * float(r2.sum()) / cfg.position_sigma_px**2
        if cfg.use_magnitudes:
            dm = m_meas[j] - field.magnitude[k]
            dm = dm[np.isfinite(dm)]
            if dm.size:
                zp = float(dm.mean())
                s -= 0.5 * float(((dm - zp) ** 2).sum()) / cfg.mag_sigma_rel**2
                s -= 0.5 * zp**2 / cfg.mag_sigma_abs**2
    matched = {p[1] for p in pairs}
    px, py = field.x + offset[0], field.y + offset[1]
    e = cfg.edge_margin_px
    seen = ((px >= e) & (px <= instrument.N_X - 1 - e) & (py >= e) & (py <= instrument.N_Y - 1 - e)
            & (field.magnitude < cfg.missing_mag))
    missing = sum(1 for k in np.flatnonzero(seen) if int(k) not in matched)
    return s - cfg.missing_penalty * missing


def _hypotheses(
    x: np.ndarray, y: np.ndarray, m_meas: np.ndarray, field: FieldPrediction,
    cfg: RecognitionConfig,
) -> list[_Hypothesis]:
    """All distinct interpretations proposed by (detection, candidate) pairs, best first."""
    tol = cfg.match_tol_px
    ox = x[:, None] - field.x[None, :]
    oy = y[:, None] - field.y[None, :]
    ok = np.hypot(ox, oy) <= cfg.max_pointing_error_px + tol
    best: dict[tuple[tuple[int, int], ...], _Hypothesis] = {}
    for j, k in zip(*np.nonzero(ok), strict=True):
        offset = np.array([ox[j, k], oy[j, k]])
        pairs = _match(x, y, field.x, field.y, offset, tol)
        for _ in range(2):  # refine the offset on all matches, then re-match
            if not pairs:
                break
            jj = np.array([p[0] for p in pairs])
            kk = np.array([p[1] for p in pairs])
            offset = np.array([np.mean(x[jj] - field.x[kk]), np.mean(y[jj] - field.y[kk])])
            pairs = _match(x, y, field.x, field.y, offset, tol)
        if not pairs or np.hypot(*offset) > cfg.max_pointing_error_px + tol:
            continue
        key = tuple(sorted(pairs))
        h = _Hypothesis(key, (float(offset[0]), float(offset[1])),
                        _score(pairs, offset, x, y, m_meas, field, cfg))
        if key not in best or h.score > best[key].score:
            best[key] = h
    return sorted(best.values(), key=lambda h: -h.score)


def _conflicts(a: _Hypothesis, b: _Hypothesis) -> bool:
    """Two interpretations disagree about some detected or some catalogue star."""
    da, db = dict(a.assign), dict(b.assign)
    ca = {k: j for j, k in a.assign}
    cb = {k: j for j, k in b.assign}
    return (any(j in db and db[j] != k for j, k in da.items())
            or any(k in cb and cb[k] != j for k, j in ca.items()))


def recognise_prior(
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
    config: RecognitionConfig = RecognitionConfig(),
) -> Recognition:
    """Our recognition: pointing prior + offset hypotheses + likelihood voting.

    Parameters are those of :func:`recognise`. Refuses (``not_recognised``) when no
    interpretation explains the detections better than chance or when a conflicting one is
    nearly as likely (confidence < ``min_confidence``).
    """
    x, y = np.asarray(x, float).ravel(), np.asarray(y, float).ravel()
    if x.size == 0:
        return _empty("no detected stars")
    catalog = catalog if catalog is not None else default_catalog()
    field = predict_field(los_ra, los_dec, date_obs, t_ref, sat_lon=sat_lon, catalog=catalog,
                          mag_limit=config.mag_limit, band=config.band,
                          margin_px=config.max_pointing_error_px + config.match_tol_px)
    if len(field) == 0:
        return _empty(f"no catalogue star brighter than {config.mag_limit} near the field")
    field = merge_double_candidates(field, config.double_star_px)
    m_meas = _measured_magnitudes(flux, x.size)
    hyps = _hypotheses(x, y, m_meas, field, config)
    null_score = -config.unmatched_penalty * x.size
    if not hyps or hyps[0].score <= null_score:
        return _empty("no catalogue star matches within the pointing-error range")
    best = hyps[0]
    rivals = [h for h in hyps[1:] if _conflicts(best, h)]
    weights = np.exp(np.array([h.score - best.score for h in rivals] + [null_score - best.score]))
    confidence = float(1.0 / (1.0 + weights.sum()))
    # Per star: posterior mass of the interpretations that agree with the best about it.
    all_w = np.exp(np.array([h.score - best.score for h in hyps]))
    conf_star = {}
    for j, k in best.assign:
        agree = sum(w for h, w in zip(hyps, all_w, strict=True) if dict(h.assign).get(j) == k)
        conf_star[j] = float(agree / (all_w.sum() + math.exp(null_score - best.score)))
    assign = dict(best.assign)
    if confidence >= config.min_confidence:
        return _result(assign, field, catalog, target_hip, conf_star, confidence)

    if x.size == 1 and target_hip is not None:
        return _single_star_rule(x, y, m_meas, field, catalog, int(target_hip), hyps, config)
    alt = rivals[0] if rivals else None
    names = _describe(best, field, catalog)
    other = _describe(alt, field, catalog) if alt is not None else "no match"
    return Recognition(
        "not_recognised",
        f"ambiguous: {names} (confidence {confidence:.3f}) vs {other} "
        f"(delta log-likelihood {best.score - (alt.score if alt else null_score):.1f})",
        (), None, confidence,
    )


def _describe(h: _Hypothesis, field: FieldPrediction, catalog: GuideCatalog) -> str:
    return "{" + ", ".join(f"{j}->{catalog.catalog_id(int(field.rows[k]))}"
                           for j, k in h.assign) + "}"


def _single_star_rule(
    x: np.ndarray, y: np.ndarray, m_meas: np.ndarray, field: FieldPrediction,
    catalog: GuideCatalog, target_hip: int, hyps: list[_Hypothesis], cfg: RecognitionConfig,
) -> Recognition:
    """The paper's rule for one detected star (it is the predicted one), checked by the prior.

    Refused when the target is predicted beyond the pointing-error range of the star, or when
    its magnitude is inconsistent (off by more than 3 ``mag_sigma_abs``) *and* it is more than
    half that range away; otherwise taken as the predicted star. (A faint measured flux alone
    is no reason: the lens hood shades the corners of the frame.)
    """
    where = np.flatnonzero(field.hip == target_hip)
    if where.size == 0:
        return _empty(f"predicted star HIP {target_hip} is not predicted near the field")
    k = int(where[0])
    offset = math.hypot(x[0] - field.x[k], y[0] - field.y[k])
    dm = m_meas[0] - field.magnitude[k]
    far = offset > cfg.max_pointing_error_px + cfg.match_tol_px
    inconsistent = np.isfinite(dm) and abs(dm) > 3.0 * cfg.mag_sigma_abs
    if far or (inconsistent and offset > cfg.max_pointing_error_px / 2.0):
        return _empty(
            f"single star {offset:.1f} px from the predicted HIP {target_hip}"
            + (f", magnitude off by {dm:+.1f}" if np.isfinite(dm) else ""))
    total = sum(math.exp(h.score - hyps[0].score) for h in hyps)
    mine = sum(math.exp(h.score - hyps[0].score) for h in hyps if dict(h.assign).get(0) == k)
    conf = float(mine / total) if total > 0 else 0.0
    return _result({0: k}, field, catalog, target_hip, {0: conf}, conf,
                   note="single star taken as the predicted one (paper rule, checked by prior)")


# -- the paper's method --------------------------------------------------------------------------
def recognise_paper(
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
    config: RecognitionConfig = RecognitionConfig(method="paper"),
) -> Recognition:
    """Star recognition of Zhang et al. (2019), Section III-C, as published.

    The catalogue of the target region is the set of stars brighter than ``mag_limit`` whose
    predicted position lies within ``max_pointing_error_px`` of the frame. Three or more
    detected stars: every image triangle (stars sorted by y ascending) is compared with every
    catalogue triangle (sorted by declination descending) and matches when the three pairs of
    angular distances (Eq. 10 vs Eq. 11) agree within ``match_tol_deg``; each matched triangle
    votes for its three star correspondences, and each detected star takes its most-voted
    catalogue star. Two stars: the one image distance is compared with every catalogue pair,
    same sorting and threshold; the closest match is taken. One star: it is the predicted star.
    ``flux`` is not used (the paper prefers positions to energies).
    """
    x, y = np.asarray(x, float).ravel(), np.asarray(y, float).ravel()
    if x.size == 0:
        return _empty("no detected stars")
    catalog = catalog if catalog is not None else default_catalog()
    field = predict_field(los_ra, los_dec, date_obs, t_ref, sat_lon=sat_lon, catalog=catalog,
                          mag_limit=config.mag_limit, band=config.band,
                          margin_px=config.max_pointing_error_px)
    field = merge_double_candidates(field, config.double_star_px)
    if x.size == 1:
        if target_hip is None:
            return Recognition("ok", "single star (no predicted star given)", (), 0, 1.0)
        where = np.flatnonzero(field.hip == int(target_hip))
        if where.size == 0:
            where = np.array([-1])
        k = int(where[0])
        ident = Identification(
            star=0, hip=int(target_hip), catalog_id=f"HIP {int(target_hip)}",
            magnitude=float(field.magnitude[k]) if k >= 0 else float("nan"), confidence=1.0,
            predicted_x=float(field.x[k]) if k >= 0 else float("nan"),
            predicted_y=float(field.y[k]) if k >= 0 else float("nan"),
        )
        return Recognition("ok", "single star taken as the predicted one", (ident,), 0, 1.0)
    if len(field) < 2:
        return _empty("fewer than two catalogue stars in the target region")
    tol = config.match_tol_deg
    img_order = np.argsort(y, kind="stable")          # y ascending
    cat_order = np.argsort(-field.dec, kind="stable")  # declination descending
    d_img = image_distance_deg(x[:, None], y[:, None], x[None, :], y[None, :])
    d_cat = catalog_distance_deg(field.ra[:, None], field.dec[:, None],
                                 field.ra[None, :], field.dec[None, :])
    if x.size == 2:
        i, j = img_order
        best, best_err = None, tol
        for a in range(len(cat_order)):
            for b in range(a + 1, len(cat_order)):
                m, n = cat_order[a], cat_order[b]
                err = abs(d_img[i, j] - d_cat[m, n])
                if err < best_err:
                    best, best_err = (m, n), err
        if best is None:
            return _empty("no catalogue pair matches the image distance")
        assign = {int(i): int(best[0]), int(j): int(best[1])}
        return _result(assign, field, catalog, target_hip, {}, 1.0)
    votes = _triangle_votes(img_order, cat_order, d_img, d_cat, tol)
    if votes.max() == 0:
        return _empty("no catalogue triangle matches")
    assign = {}
    taken: set[int] = set()
    for flat in np.argsort(-votes, axis=None, kind="stable"):
        j, k = np.unravel_index(flat, votes.shape)
        if votes[j, k] == 0:
            break
        if j not in assign and k not in taken:
            assign[int(j)] = int(k)
            taken.add(int(k))
    return _result(assign, field, catalog, target_hip, {}, 1.0)


def _triangle_votes(
    img_order: np.ndarray, cat_order: np.ndarray, d_img: np.ndarray, d_cat: np.ndarray,
    tol: float,
) -> np.ndarray:
    """Votes (detected x catalogue) from matched sorted triangles (paper Section III-C)."""
    from itertools import combinations

    votes = np.zeros((d_img.shape[0], d_cat.shape[0]), dtype=int)
    cat_tris = np.array(list(combinations(cat_order, 3)), dtype=int)  # keeps dec-descending order
    if cat_tris.size == 0:
        return votes
    m, n, p = cat_tris.T
    c1, c2, c3 = d_cat[m, n], d_cat[n, p], d_cat[m, p]
    for i, j, k in combinations(img_order, 3):  # keeps y-ascending order
        hit = ((np.abs(d_img[i, j] - c1) < tol) & (np.abs(d_img[j, k] - c2) < tol)
               & (np.abs(d_img[i, k] - c3) < tol))
        for t in np.flatnonzero(hit):
            votes[i, m[t]] += 1
            votes[j, n[t]] += 1
            votes[k, p[t]] += 1
    return votes


def recognise(
    x: np.ndarray,
    y: np.ndarray,
    flux: np.ndarray,
    *,
    los_ra: float,
    los_dec: float,
    date_obs: str,
    t_ref: float,
    target_hip: int | None,
    sat_lon: float = 104.7,
    catalog: GuideCatalog | None = None,
    config: RecognitionConfig = RecognitionConfig(),
) -> Recognition:
    """Identify the detected stars and the predicted star (paper Section III-C, improved).

    Parameters
    ----------
    x, y : ndarray
        Measured pixel positions of the detected stars at ``t_ref`` (DESIGN.md section 1).
    flux : ndarray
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
        ``config.method`` picks ``"prior"`` (:func:`recognise_prior`) or ``"paper"``
        (:func:`recognise_paper`).

    Returns
    -------
    Recognition
        Status, reason, identifications, target index and confidence.
    """
    fn = recognise_prior if config.method == "prior" else recognise_paper
    return fn(x, y, flux, los_ra=los_ra, los_dec=los_dec, date_obs=date_obs, t_ref=t_ref,
              target_hip=target_hip, sat_lon=sat_lon, catalog=catalog, config=config)
