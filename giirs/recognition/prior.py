"""Our recogniser: the pointing prior, offset hypotheses and likelihood voting.

Navigation needs better than the paper's ~95 %, and the instrument knows roughly where it
points: the predicted field (:mod:`giirs.field`) gives the pixel position of every candidate
catalogue star. The unknown is a pointing error of up to ``max_pointing_error_px``. Every
(detected star, candidate) pair proposes an offset; each offset hypothesis is refined, the
detected stars are matched one-to-one to the shifted predictions, and the hypothesis is scored
by a log-likelihood (:func:`score`): a reward per match minus the position residuals, the
magnitude residuals (measured flux -> magnitude by Eq. 19 against the catalogue, loose
tolerances, relative between stars and absolute), the pointing-error prior, unmatched
detections and bright predicted stars that should have been seen but were not. Because the
field is not rotated, a pair of stars is matched by its separation *vector*, not only its
length. The best interpretation's posterior against all conflicting interpretations (and
against "nothing matches") is the confidence; below ``min_confidence`` the recogniser refuses
(status ``not_recognised``, with the reason) instead of guessing. One detected star with a
predicted star (TARGHIP) falls back on the paper's rule, checked against the prior
(:func:`single_star_rule`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.optimize import linear_sum_assignment

from giirs import instrument
from giirs.catalog.loaders import GuideCatalog
from giirs.field import FieldPrediction
from giirs.recognition.config import RecognitionConfig
from giirs.recognition.outcome import Recognition, adopt, refuse

__all__ = ["Hypothesis", "hypotheses", "recognise_prior", "score", "single_star_rule"]

#: Assignment cost of a (detection, candidate) pair beyond the match tolerance: far above any
#: real distance, so the assignment never takes it when a real match exists.
_UNMATCHABLE_COST = 1e6
#: Offset refinements on all matches (then re-matching); the second rarely changes anything.
_REFINE_PASSES = 2
#: The pointing-error range spans this many standard deviations of the pointing prior.
_POINTING_RANGE_SIGMAS = 2.0
#: Smallest standard deviation of the pointing prior, pixels (a zero range would divide by 0).
_MIN_POINTING_SIGMA_PX = 1e-6
#: One detected star: a magnitude off by more than this many ``mag_sigma_abs`` is inconsistent.
_SINGLE_STAR_MAG_SIGMAS = 3.0


@dataclasses.dataclass(frozen=True)
class Hypothesis:
    """One interpretation of the detections.

    Attributes
    ----------
    assign : tuple of (int, int)
        (detected star, field candidate) pairs, sorted.
    offset : (float, float)
        Pointing offset, measured minus predicted, pixels.
    score : float
        Log-likelihood (:func:`score`).
    """

    assign: tuple[tuple[int, int], ...]
    offset: tuple[float, float]
    score: float


def _measured_magnitudes(flux: np.ndarray | None, n: int) -> np.ndarray:
    """Eq. 19 magnitudes of the measured fluxes (NaN where unknown or not positive)."""
    if flux is None:
        return np.full(n, np.nan)
    flux = np.asarray(flux, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        mag = np.where(flux > 0, instrument.magnitude_from_energy(np.where(flux > 0, flux, 1.0)),
                       np.nan)
    return mag


def _match(
    x: np.ndarray, y: np.ndarray, fx: np.ndarray, fy: np.ndarray, offset: np.ndarray, tol: float
) -> list[tuple[int, int]]:
    """One-to-one matching of detections to shifted predictions within ``tol`` pixels."""
    d = np.hypot(x[:, None] - (fx[None, :] + offset[0]), y[:, None] - (fy[None, :] + offset[1]))
    cost = np.where(d <= tol, d, _UNMATCHABLE_COST)
    r, c = linear_sum_assignment(cost)
    return [(int(a), int(b)) for a, b in zip(r, c, strict=True) if d[a, b] <= tol]


def score(
    pairs: list[tuple[int, int]], offset: np.ndarray, x: np.ndarray, y: np.ndarray,
    m_meas: np.ndarray, field: FieldPrediction, cfg: RecognitionConfig,
) -> float:
    """Log-likelihood of an interpretation (see the module docstring).

    Parameters
    ----------
    pairs : list of (int, int)
        (detected star, field candidate) matches.
    offset : ndarray, shape (2,)
        Pointing offset, pixels.
    x, y : ndarray
        Detected positions at t_ref, pixels.
    m_meas : ndarray
        Measured magnitudes (NaN where unknown).
    field : FieldPrediction
        The candidates.
    cfg : RecognitionConfig

    Returns
    -------
    float
        Higher is more likely; ``-unmatched_penalty * len(x)`` is "nothing matches".
    """
    sigma_point = max(cfg.max_pointing_error_px / _POINTING_RANGE_SIGMAS, _MIN_POINTING_SIGMA_PX)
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


def hypotheses(
    x: np.ndarray, y: np.ndarray, m_meas: np.ndarray, field: FieldPrediction,
    cfg: RecognitionConfig,
) -> list[Hypothesis]:
    """All distinct interpretations proposed by (detection, candidate) pairs, best first.

    Each pair within the pointing-error range proposes the offset that puts the candidate on
    the detection; the offset is refined on all one-to-one matches within the tolerance. Of
    hypotheses with the same matches the best-scoring is kept.
    """
    ox = x[:, None] - field.x[None, :]
    oy = y[:, None] - field.y[None, :]
    ok = np.hypot(ox, oy) <= cfg.max_pointing_error_px + cfg.match_tol_px
    if x.size == 1:
        return _one_detection(x, y, m_meas, field, cfg, ox[0], oy[0], ok[0])
    return _matched(x, y, m_meas, field, cfg, ox, oy, ok)


def _one_detection(x: np.ndarray, y: np.ndarray, m_meas: np.ndarray, field: FieldPrediction,
                   cfg: RecognitionConfig, ox: np.ndarray, oy: np.ndarray, ok: np.ndarray
                   ) -> list[Hypothesis]:
    """:func:`hypotheses` of one detection (most sequences; ``ox``, ``oy``, ``ok``: its row of
    the pair offsets), without assignments: the offset that puts candidate k on it matches it
    to k (at distance 0, no other candidate nearer), and refining on that one match leaves
    the offset as it is; so each candidate in range is one interpretation, the one
    :func:`_matched` finds (``tests/test_recognition.py``)."""
    found = [Hypothesis(((0, int(k)),), (float(ox[k]), float(oy[k])),
                        score([(0, int(k))], np.array([ox[k], oy[k]]), x, y, m_meas, field,
                              cfg))
             for k in np.flatnonzero(ok)]
    return sorted(found, key=lambda h: -h.score)


def _matched(x: np.ndarray, y: np.ndarray, m_meas: np.ndarray, field: FieldPrediction,
             cfg: RecognitionConfig, ox: np.ndarray, oy: np.ndarray, ok: np.ndarray
             ) -> list[Hypothesis]:
    """:func:`hypotheses` by one-to-one matching from every pair's offset (``ox``, ``oy``: the
    offsets of every (detection, candidate) pair; ``ok``: those within range)."""
    tol = cfg.match_tol_px
    best: dict[tuple[tuple[int, int], ...], Hypothesis] = {}
    for j, k in zip(*np.nonzero(ok), strict=True):
        offset = np.array([ox[j, k], oy[j, k]])
        pairs = _match(x, y, field.x, field.y, offset, tol)
        for _ in range(_REFINE_PASSES):
            if not pairs:
                break
            jj = np.array([p[0] for p in pairs])
            kk = np.array([p[1] for p in pairs])
            offset = np.array([np.mean(x[jj] - field.x[kk]), np.mean(y[jj] - field.y[kk])])
            pairs = _match(x, y, field.x, field.y, offset, tol)
        if not pairs or np.hypot(*offset) > cfg.max_pointing_error_px + tol:
            continue
        key = tuple(sorted(pairs))
        h = Hypothesis(key, (float(offset[0]), float(offset[1])),
                       score(pairs, offset, x, y, m_meas, field, cfg))
        if key not in best or h.score > best[key].score:
            best[key] = h
    return sorted(best.values(), key=lambda h: -h.score)


def _conflicts(a: Hypothesis, b: Hypothesis) -> bool:
    """Two interpretations disagree about some detected or some catalogue star."""
    da, db = dict(a.assign), dict(b.assign)
    ca = {k: j for j, k in a.assign}
    cb = {k: j for j, k in b.assign}
    return (any(j in db and db[j] != k for j, k in da.items())
            or any(k in cb and cb[k] != j for k, j in ca.items()))


def _describe(h: Hypothesis, field: FieldPrediction, catalog: GuideCatalog) -> str:
    return "{" + ", ".join(f"{j}->{catalog.catalog_id(int(field.rows[k]))}"
                           for j, k in h.assign) + "}"


def recognise_prior(x: np.ndarray, y: np.ndarray, flux: np.ndarray | None,
                    field: FieldPrediction, *, target_hip: int | None, catalog: GuideCatalog,
                    config: RecognitionConfig) -> Recognition:
    """Our recognition: pointing prior + offset hypotheses + likelihood voting.

    A :class:`~giirs.recognition.outcome.Recogniser` (parameters there). Refuses
    (``not_recognised``) when no interpretation explains the detections better than chance or
    when a conflicting one is nearly as likely (confidence below ``min_confidence``).
    """
    if len(field) == 0:
        return refuse(f"no catalogue star brighter than {config.mag_limit} near the field")
    m_meas = _measured_magnitudes(flux, x.size)
    hyps = hypotheses(x, y, m_meas, field, config)
    null_score = -config.unmatched_penalty * x.size
    if not hyps or hyps[0].score <= null_score:
        return refuse("no catalogue star matches within the pointing-error range")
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
    if confidence >= config.min_confidence:
        return adopt(dict(best.assign), field, catalog, target_hip, confidence, conf_star)
    if x.size == 1 and target_hip is not None:
        return single_star_rule(x, y, m_meas, field, catalog, int(target_hip), hyps, config)
    alt = rivals[0] if rivals else None
    names = _describe(best, field, catalog)
    other = _describe(alt, field, catalog) if alt is not None else "no match"
    return refuse(
        f"ambiguous: {names} (confidence {confidence:.3f}) vs {other} "
        f"(delta log-likelihood {best.score - (alt.score if alt else null_score):.1f})",
        confidence)


def single_star_rule(
    x: np.ndarray, y: np.ndarray, m_meas: np.ndarray, field: FieldPrediction,
    catalog: GuideCatalog, target_hip: int, hyps: list[Hypothesis], cfg: RecognitionConfig,
) -> Recognition:
    """The paper's rule for one detected star (it is the predicted one), checked by the prior.

    Refused when the target is not a candidate or is predicted beyond the pointing-error range
    of the star, or when its magnitude is inconsistent (off by more than 3 ``mag_sigma_abs``)
    *and* it is more than half that range (one sigma of the pointing prior) away; otherwise
    taken as the predicted star. (A faint measured flux alone is no reason: the lens hood
    shades the corners of the frame.)
    """
    k = field.index_of(target_hip)
    if k is None:
        return refuse(f"predicted star HIP {target_hip} is not predicted near the field")
    offset = math.hypot(x[0] - field.x[k], y[0] - field.y[k])
    dm = m_meas[0] - field.magnitude[k]
    far = offset > cfg.max_pointing_error_px + cfg.match_tol_px
    inconsistent = np.isfinite(dm) and abs(dm) > _SINGLE_STAR_MAG_SIGMAS * cfg.mag_sigma_abs
    if far or (inconsistent and offset > cfg.max_pointing_error_px / _POINTING_RANGE_SIGMAS):
        return refuse(
            f"single star {offset:.1f} px from the predicted HIP {target_hip}"
            + (f", magnitude off by {dm:+.1f}" if np.isfinite(dm) else ""))
    total = sum(math.exp(h.score - hyps[0].score) for h in hyps)
    mine = sum(math.exp(h.score - hyps[0].score) for h in hyps if dict(h.assign).get(0) == k)
    conf = float(mine / total) if total > 0 else 0.0
    return adopt({0: k}, field, catalog, target_hip, conf, {0: conf},
                 note="single star taken as the predicted one (paper rule, checked by prior)")
