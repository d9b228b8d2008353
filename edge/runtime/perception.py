"""Which perception the runtime runs: the robot's ONNX models (``edge.perception.build_perception``,
provided by the perception package), none (mapping and exploration only), or in simulation the
simulator's own perception (EpisodeSim's)."""

from __future__ import annotations

from typing import Any

from edge.config.schema import EdgeConfig
from edge.decision.goals import Goal
from edge.perception.interface import Perception, PerceptionInput, PerceptionOutput
from edge.runtime.errors import ModelLoadError


class NullPerception:
    """No detector and no relevance: the value map records coverage only, the agent explores."""

    name = "none"

    def describe(self) -> dict[str, Any]:
        return {"name": "NONE", "summary": "none (no detector, no relevance)", "params": {}}

    def prepare_goal(self, goal: Goal) -> Goal:
        return goal

    def perceive(self, frame: PerceptionInput, goal: Goal, detect: bool) -> PerceptionOutput:
        return PerceptionOutput(goal_detections=None)


def build_robot_perception(cfg: EdgeConfig) -> Perception:
    """The perception ``perception.backend`` names; ModelLoadError (exit 4) when it cannot be built."""
    backend = cfg.perception.backend
    if backend == "none":
        return NullPerception()
    if backend == "sim":
        raise ModelLoadError(
            "perception.backend 'sim' is the simulated perception, built from the simulator's scene: it"
            " exists only with --source sim"
        )
    try:
        from edge.perception import build_perception
    except ImportError:
        raise ModelLoadError(
            f"perception.backend {backend!r} needs edge.perception.build_perception, which this build "
            "does not have; install the ONNX perception package or set perception.backend: none"
        ) from None
    try:
        perception = build_perception(cfg)
    except Exception as exc:  # ModelError and whatever a damaged model file raises
        raise ModelLoadError(f"perception ({backend}) failed to load: {exc}") from None
    if cfg.perception.async_detector:  # the robot process only: simulation and replays stay lockstep
        from edge.perception.async_detector import AsyncDetector

        perception = AsyncDetector(perception)
    return perception
