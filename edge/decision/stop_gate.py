"""DistGate: a STOP needs depth evidence of the goal near the robot (paper Appendix, DistGate)."""

from __future__ import annotations

from dataclasses import dataclass

from edge.config.schema import StopGateConfig


@dataclass(frozen=True)
class GateDecision:
    allowed: bool
    reason: str  # "ok", "too_far", "no_projection", "no_projection_allowed", "low_match"


def check_stop(
    projection_distance_m: float | None,
    cfg: StopGateConfig,
    match_score: float | None = None,
    min_match: float = 0.0,
) -> GateDecision:
    """Reject a STOP whose goal projection is farther than the limit, or absent (the patched rule).

    With ``require_projection`` false this is the paper's unpatched gate, which lets a STOP
    through when the GoalProjector has nothing at all. ``match_score``: the best match score of
    the detections backing the goal near the robot (image and description goals; None where the
    perception has no matcher); below ``min_match`` the STOP would be on a wrong instance, the
    paper's dominant failure, and is rejected unless ``cfg.reject_low_match`` is off (the paper).
    """
    if cfg.reject_low_match and match_score is not None and match_score < min_match:
        return GateDecision(False, "low_match")
    if projection_distance_m is None:
        if cfg.require_projection:
            return GateDecision(False, "no_projection")
        return GateDecision(True, "no_projection_allowed")
    if projection_distance_m > cfg.max_stop_distance_m:
        return GateDecision(False, "too_far")
    return GateDecision(True, "ok")
