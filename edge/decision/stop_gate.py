"""DistGate: a STOP needs depth evidence of the goal near the robot (paper Appendix, DistGate)."""

from __future__ import annotations

from dataclasses import dataclass

from edge.config.schema import StopGateConfig


@dataclass(frozen=True)
class GateDecision:
    allowed: bool
    reason: str  # "ok", "too_far", "no_projection", "no_projection_allowed"


def check_stop(projection_distance_m: float | None, cfg: StopGateConfig) -> GateDecision:
    """Reject a STOP whose goal projection is farther than the limit, or absent (the patched rule).

    With ``require_projection`` false this is the paper's unpatched gate, which lets a STOP
    through when the GoalProjector has nothing at all.
    """
    if projection_distance_m is None:
        if cfg.require_projection:
            return GateDecision(False, "no_projection")
        return GateDecision(True, "no_projection_allowed")
    if projection_distance_m > cfg.max_stop_distance_m:
        return GateDecision(False, "too_far")
    return GateDecision(True, "ok")
