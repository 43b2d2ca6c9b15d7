"""Parameters of both trajectory detectors (:mod:`giirs.detection`)."""

from __future__ import annotations

import dataclasses

from giirs.detection.point_source import CHECKS

__all__ = ["DetectionConfig"]


@dataclasses.dataclass(frozen=True)
class DetectionConfig:
    """Parameters of both detectors.

    Attributes
    ----------
    candidate_sigma : float
        Stack detector: peaks of the normalised co-moving stack above this become candidates
        (examined and logged; only those above ``accept_sigma`` can be accepted).
    accept_sigma : float
        Stack detector: a candidate must reach this signal-to-noise ratio in the co-moving
        stack (the matched filter). On 150 star-free sequences (sigma_n 0 to 30, stray light)
        the highest stack peak was 4.5.
    robust_fraction : float
        ... and its per-frame fluxes (the stack's weights, a local background plane off when
        the sky changes), with the two brightest frames left out, must still reach
        robust_fraction * accept_sigma. For stars the two statistics agree within about 10 %;
        a single-frame impulse hit (cosmic ray) makes a stack peak but no spread signal, and
        stray light that changes in time makes stack structure that a local plane explains.
    saturated_min_snr : float
        A track with saturated pixels is accepted only if its robust SNR reaches this: a star
        that saturates a 12-bit pixel is thousands of sigma strong.
    max_candidates : int
        At most this many candidates are examined (brightest first).
    min_visible_frames : int
        A track must lie inside the detector in at least this many frames.
    min_separation_px : float
        Candidates closer than this to a stronger one are duplicates.
    max_velocity_error : float
        Accepted tracks have |vx_fit / V_x - 1| below this (when enough frames measure it).
    max_vy_px_s : float
        Accepted tracks drift along y by less than this, pixels per second.
    max_straightness_px : float
        Accepted tracks have per-frame centres within this RMS of a straight line.
    min_concentration : float
        Point-like test: the fraction of the co-moving 3 x 3 peak energy that stands above the
        surrounding ring level.
    sidelobe_ratio : float
        A peak within ``SIDELOBE_REACH_PX`` of an accepted track whose stack peak is this many
        times higher is taken as that track's ripple (6.7 magnitudes fainter) and not examined.
    highpass_px : int
        Size of the box removed from the stack as residual smooth background, when the
        background changes during the sequence (stray light): odd, a box centred on its pixel.
    line_fraction : float
        Line detector: lines whose integral reaches this fraction of the strongest are kept.
    line_min_coverage : float
        Line detector: fraction of the line's l pixels that must be non-zero in the fused image.
    point_checks : tuple of str
        Stack detector: the point-source checks of :mod:`giirs.detection.point_source` that
        run (all by default; the stray-light ablation removes them one at a time).
    sky_maps : bool
        Stack detector under a changing sky: normalise the stack by the local noise and take
        no candidate next to an extended saturated structure (:mod:`giirs.detection.sky_map`).
    """

    candidate_sigma: float = 5.0
    accept_sigma: float = 6.5
    robust_fraction: float = 0.8
    saturated_min_snr: float = 100.0
    max_candidates: int = 40
    min_visible_frames: int = 6
    min_separation_px: float = 1.5
    max_velocity_error: float = 0.35
    max_vy_px_s: float = 0.35
    max_straightness_px: float = 1.0
    min_concentration: float = 0.5
    highpass_px: int = 15
    sidelobe_ratio: float = 500.0
    line_fraction: float = 0.5
    line_min_coverage: float = 0.5
    point_checks: tuple[str, ...] = CHECKS
    sky_maps: bool = True

    def __post_init__(self) -> None:
        checks = tuple(self.point_checks)  # JSON gives a list
        unknown = sorted(set(checks) - set(CHECKS))
        if unknown:
            raise ValueError(f"unknown point-source check(s) {unknown}; choose from {CHECKS}")
        object.__setattr__(self, "point_checks", checks)
        if (isinstance(self.highpass_px, bool) or not isinstance(self.highpass_px, int)
                or self.highpass_px < 1 or self.highpass_px % 2 != 1):
            raise ValueError(f"highpass_px must be a positive odd integer, got "
                             f"{self.highpass_px!r}")
