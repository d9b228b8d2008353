"""The one perception interface: the robot's ONNX models and the simulator's perception models
both implement it, so the agent cannot tell which one fed it.

Per frame it returns exactly what the mapping layer consumes: goal detections (full-resolution
masks with confidences and, for image and description goals, a per-candidate match score),
labelled detections of other objects (for the object memory) and a relevance of the view to the
goal in [0, 1] (the value map's mu_obs), each of them optional.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from edge.decision.goals import Goal
from edge.deferred import Deferred, ImageSource
from edge.mapping.goal_projector import GoalDetection, SourceFrame


@dataclass(frozen=True)
class PerceptionInput:
    """One synchronised camera frame at the camera's full resolution (camera.height x camera.width).

    ``instance`` exists only in simulation (ground-truth instance ids per pixel). Simulated
    perception models may use it solely to decide what a detector *could* see in the image;
    real perception ignores it.
    """

    rgb: ImageSource = Deferred(required=True)  # noqa: RUF009 (a descriptor); (H, W, 3) uint8 RGB
    depth: np.ndarray  # (H, W) float32 metres, 0 = no return
    stamp: float
    instance: np.ndarray | None = None


@dataclass(frozen=True)
class PerceptionOutput:
    """``goal_detections`` is None when the detector did not run on this frame (no evidence
    decays); an empty tuple means it ran and saw nothing.

    ``detected_on``: None when the detections (goal and object) are this frame's; else the older
    frame they were computed on (``perception.async_detector``), whose depth and pose the mapping
    layer projects them with. The relevance is always this frame's."""

    goal_detections: tuple[GoalDetection, ...] | None
    object_detections: tuple[GoalDetection, ...] = ()
    relevance: float | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    detected_on: SourceFrame | None = None


class Perception(Protocol):
    """``name`` and ``describe()`` go into every report (metrics.json ``run.perception``)."""

    name: str

    def describe(self) -> dict[str, Any]: ...

    def prepare_goal(self, goal: Goal) -> Goal:
        """Called once per goal before its first frame: set the detector's vocabulary, embed the
        goal (text or image) and return the goal the agent should carry (``Goal.embedding``
        filled where this perception has embeddings)."""
        ...

    def perceive(self, frame: PerceptionInput, goal: Goal, detect: bool) -> PerceptionOutput:
        """``detect``: whether the detector runs on this frame (every k-th frame on the robot)."""
        ...
