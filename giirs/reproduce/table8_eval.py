"""Execution success of one simulated sequence (DESIGN.md section 4) for Table 8.

A sensing task succeeds when the status is ok, the predicted star is identified (the target
carries the ``TARGHIP`` catalogue id) and its fitted centroid at t_ref lies within
:data:`SUCCESS_RADIUS_PX` of the truth. A *wrong centroid* is the silent failure: status ok
but the target's centroid more than that far from the truth (or no true star at all). The
evaluation of a sequence is a small flat record (:class:`Outcome`), cached as JSON.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from giirs.pipeline import PipelineConfig, process
from giirs.sequence import Sequence
from giirs.truth import Truth

__all__ = ["SUCCESS_RADIUS_PX", "METHODS", "Outcome", "evaluate", "method_config"]

#: DESIGN.md section 4: the fitted centroid at t_ref must lie this close to the truth, pixels.
SUCCESS_RADIUS_PX = 0.5
#: The two methods of Table 8: our implementation of the paper's, and ours.
METHODS: tuple[str, ...] = ("paper", "ours")


def method_config(method: str) -> PipelineConfig:
    """``PipelineConfig.paper()`` for ``"paper"``, the default ``PipelineConfig()`` for ours."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    return PipelineConfig.paper() if method == "paper" else PipelineConfig()


@dataclasses.dataclass(frozen=True)
class Outcome:
    """One sequence through one method.

    Attributes
    ----------
    sequence, method, status, reason : str
    local_time_h, strength : float
        Local solar time and stray-light strength of the simulation.
    midnight : bool
        Inside Table 8's 22:30-01:30 window.
    has_star : bool
        The sequence holds a true target star.
    success : bool
        Execution success (module docstring).
    wrong : bool
        Status ok but the target more than ``SUCCESS_RADIUS_PX`` off (or no true star).
    error_px : float
        Distance of the reported target at t_ref from the truth (NaN without one).
    false_tracks : int
        Reported stars that are no true star (none within the match radius of a true track).
    elapsed_ms : float
    rejected : dict
        Candidates rejected by reason (``extra["rejected_candidates"]``).
    """

    sequence: str
    method: str
    status: str
    reason: str
    local_time_h: float
    strength: float
    midnight: bool
    has_star: bool
    success: bool
    wrong: bool
    error_px: float
    false_tracks: int
    elapsed_ms: float
    rejected: dict = dataclasses.field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["error_px"] = None if not np.isfinite(self.error_px) else self.error_px
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Outcome:
        d = dict(d)
        d["error_px"] = float("nan") if d.get("error_px") is None else float(d["error_px"])
        return cls(**d)


#: A reported star is a true one when its median distance to a true track is within this.
MATCH_PX = 1.5


def _is_true_track(star, truth: Truth) -> bool:
    for s in truth.stars:
        d = [np.hypot(f.x - s.x[f.i], f.y - s.y[f.i]) for f in star.frames]
        if d and float(np.median(d)) <= MATCH_PX:
            return True
    return False


def evaluate(sequence: Sequence, truth: Truth, method: str,
             config: PipelineConfig | None = None) -> Outcome:
    """Run ``method`` (or ``config``, recorded under the name ``method``) on a simulated
    sequence and judge its result against the truth."""
    result = process(sequence, config if config is not None else method_config(method))
    params = truth.params
    error = float("nan")
    identified = False
    if result.status == "ok" and result.target is not None:
        star = result.stars[result.target]
        t_ref = star.fit.t_ref
        x, y = star.fit.at(t_ref)
        if truth.stars:
            true = truth.stars[0]
            xt = float(np.interp(t_ref, truth.times, true.x))
            yt = float(np.interp(t_ref, truth.times, true.y))
            error = float(np.hypot(x - xt, y - yt))
        identified = (sequence.target_hip is None
                      or star.catalog_id == f"HIP {int(sequence.target_hip)}")
    ok = result.status == "ok"
    close = bool(np.isfinite(error) and error <= SUCCESS_RADIUS_PX)
    return Outcome(
        sequence=sequence.seq_id, method=method, status=result.status, reason=result.reason,
        local_time_h=float(params.get("local_time_h", float("nan"))),
        strength=float(params.get("glare_strength", params.get("straylight_strength", 0.0))),
        midnight=bool(params.get("midnight", False)), has_star=bool(truth.stars),
        success=ok and identified and close, wrong=ok and not close, error_px=error,
        false_tracks=sum(not _is_true_track(s, truth) for s in result.stars),
        elapsed_ms=1000.0 * float(result.extra.get("elapsed_s", float("nan"))),
        rejected=dict(result.extra.get("rejected_candidates", {})))
