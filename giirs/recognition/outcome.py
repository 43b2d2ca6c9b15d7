"""What a recogniser is given and what it returns.

A recogniser (:class:`Recogniser`) takes the detected stars and the predicted field and returns
a :class:`Recognition`: the identified stars and the predicted star among them, or a refusal.
Both recognisers end in one of two ways: :func:`refuse` (status ``not_recognised`` and the
reason, nothing identified) or :func:`adopt` (an assignment of detected stars to predicted
catalogue stars, which still refuses when the predicted star, TARGHIP, is not among them).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Protocol

import numpy as np

from giirs.catalog.loaders import GuideCatalog
from giirs.field import FieldPrediction

if TYPE_CHECKING:
    from giirs.recognition.config import RecognitionConfig

__all__ = ["Identification", "Recognition", "Recogniser", "adopt", "refuse"]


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


def refuse(reason: str, confidence: float = 0.0) -> Recognition:
    """Nothing identified: status ``not_recognised`` with the one-line ``reason``."""
    return Recognition("not_recognised", reason, (), None, confidence)


def adopt(
    assign: dict[int, int], field: FieldPrediction, catalog: GuideCatalog,
    target_hip: int | None, confidence: float, conf_star: dict[int, float] | None = None,
    note: str = "",
) -> Recognition:
    """The Recognition of an adopted assignment.

    Parameters
    ----------
    assign : dict
        Detected star index -> index into ``field``.
    field : FieldPrediction
        The candidates the assignment refers to.
    catalog : GuideCatalog
        Names the candidates (``field.rows``).
    target_hip : int or None
        TARGHIP: status ``not_recognised`` when given and not among the identified stars.
    confidence : float
        Posterior of the assignment as a whole, 0..1.
    conf_star : dict, optional
        Per detected star, the posterior of its identification (default: ``confidence``).
    note : str
        Reason text of an ok outcome (a rule that was applied).
    """
    conf_star = conf_star or {}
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


class Recogniser(Protocol):
    """How :func:`giirs.recognition.recognise` calls a recogniser.

    Parameters
    ----------
    x, y : ndarray
        Detected positions at t_ref, pixels (one or more stars, DESIGN.md section 1).
    flux : ndarray or None
        Their energies per frame, counts (Eq. 19 scale); None or NaN where unknown.
    field : FieldPrediction
        The candidates: catalogue stars brighter than ``config.mag_limit`` predicted within
        ``config.candidate_margin_px`` of the frame, double stars merged.
    target_hip : int or None
        Hipparcos number of the predicted star (TARGHIP), if any.
    catalog : GuideCatalog
        The catalogue of ``field`` (it names the candidates).
    config : RecognitionConfig

    Returns
    -------
    Recognition
    """

    def __call__(self, x: np.ndarray, y: np.ndarray, flux: np.ndarray | None,
                 field: FieldPrediction, *, target_hip: int | None, catalog: GuideCatalog,
                 config: RecognitionConfig) -> Recognition: ...
