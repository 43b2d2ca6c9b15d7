"""The paper's recogniser: star triangles, distance pairs and the single-star rule.

Zhang et al. (2019), Section III-C, as published: angular distances in the image (Eq. 10,
d = psi * pixel distance) and in the catalogue (Eq. 11) are compared within 0.00454 deg
(sqrt(2) pixels). Three or more detected stars: star triangles, their stars sorted by y
(by declination, decreasing, for the catalogue: y grows as declination falls), vote for their
correspondences (:func:`triangle_votes`). Two stars: matched by their one distance. One star:
it is the predicted star, provided the predicted star is a candidate of the field. The paper
reports 93.75-100 % success. The fluxes are not used (the paper prefers positions to energies).
"""

from __future__ import annotations

from itertools import combinations

import numpy as np

from giirs.catalog.loaders import GuideCatalog
from giirs.field import FieldPrediction, catalog_distance_deg, image_distance_deg
from giirs.recognition.config import RecognitionConfig
from giirs.recognition.outcome import Recognition, adopt, refuse

__all__ = ["recognise_paper", "triangle_votes"]


def recognise_paper(x: np.ndarray, y: np.ndarray, flux: np.ndarray | None,
                    field: FieldPrediction, *, target_hip: int | None, catalog: GuideCatalog,
                    config: RecognitionConfig) -> Recognition:
    """Star recognition of Zhang et al. (2019), Section III-C.

    A :class:`~giirs.recognition.outcome.Recogniser` (parameters there); ``flux`` is not used,
    and the candidates are those within ``max_pointing_error_px`` of the frame (the catalogue
    of the target region). Three or more stars: every image triangle (stars sorted by y
    ascending) is compared with every catalogue triangle (sorted by declination descending)
    and matches when the three pairs of angular distances (Eq. 10 vs Eq. 11) agree within
    ``match_tol_deg``; each detected star takes its most-voted catalogue star. Two stars: the
    closest catalogue pair within the threshold, same sorting. One star: the predicted star;
    refused when TARGHIP is not a candidate of the field (no predicted position to navigate
    by) or the star has no finite position.
    """
    del flux  # the paper's method uses positions only
    if x.size == 1:
        return _single_star(x, y, field, catalog, target_hip)
    if len(field) < 2:
        return refuse("fewer than two catalogue stars in the target region")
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
            return refuse("no catalogue pair matches the image distance")
        assign = {int(i): int(best[0]), int(j): int(best[1])}
        return adopt(assign, field, catalog, target_hip, 1.0)
    votes = triangle_votes(img_order, cat_order, d_img, d_cat, tol)
    if votes.max() == 0:
        return refuse("no catalogue triangle matches")
    assign = {}
    taken: set[int] = set()
    for flat in np.argsort(-votes, axis=None, kind="stable"):
        j, k = np.unravel_index(flat, votes.shape)
        if votes[j, k] == 0:
            break
        if j not in assign and k not in taken:
            assign[int(j)] = int(k)
            taken.add(int(k))
    return adopt(assign, field, catalog, target_hip, 1.0)


def _single_star(
    x: np.ndarray, y: np.ndarray, field: FieldPrediction, catalog: GuideCatalog,
    target_hip: int | None,
) -> Recognition:
    """The paper's rule for one detected star: it is the predicted star.

    The rule needs the predicted star's catalogue entry near the field: its predicted position
    is what the navigation offset is measured against.
    """
    if target_hip is None:
        return Recognition("ok", "single star (no predicted star given)", (), 0, 1.0)
    if not (np.isfinite(x[0]) and np.isfinite(y[0])):
        return refuse("single star without a finite position at t_ref")
    k = field.index_of(target_hip)
    if k is None:
        return refuse(f"single star, but the predicted star HIP {int(target_hip)} is not among "
                      f"the {len(field)} catalogue stars predicted near the field")
    return adopt({0: k}, field, catalog, target_hip, 1.0,
                 note="single star taken as the predicted one")


def triangle_votes(
    img_order: np.ndarray, cat_order: np.ndarray, d_img: np.ndarray, d_cat: np.ndarray,
    tol: float,
) -> np.ndarray:
    """Votes of matched sorted triangles (paper Section III-C).

    Parameters
    ----------
    img_order : ndarray of int
        Detected stars sorted by y ascending.
    cat_order : ndarray of int
        Candidates sorted by declination descending.
    d_img, d_cat : ndarray
        Pairwise angular distances of the detected stars (Eq. 10) and of the candidates
        (Eq. 11), degrees.
    tol : float
        Matching threshold, degrees.

    Returns
    -------
    ndarray of int, shape (detected, candidates)
        How many matched triangles put each detected star on each candidate.
    """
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
