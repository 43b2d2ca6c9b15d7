"""The parameters of star recognition, shared by both recognisers."""

from __future__ import annotations

import dataclasses
import math

from giirs import instrument

__all__ = ["METHODS", "RecognitionConfig"]

#: Recognisers by name: ours (pointing prior and voting) and the paper's (Section III-C).
METHODS: tuple[str, ...] = ("prior", "paper")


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
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")

    @property
    def match_tol_px(self) -> float:
        """Matching threshold in pixels (sqrt(2) for the paper's 0.00454 deg)."""
        return math.radians(self.match_tol_deg) / instrument.PIXEL_ANGLE_RAD

    @property
    def candidate_margin_px(self) -> float:
        """How far outside the frame a catalogue star is still a candidate, pixels.

        The pointing-error range for the paper's method; ours adds the match tolerance, so
        that a star shifted by the largest allowed error still matches within it.
        """
        extra = self.match_tol_px if self.method == "prior" else 0.0
        return self.max_pointing_error_px + extra
