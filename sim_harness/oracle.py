"""ORACLE perception for simulation (the ``ideal`` preset): goal masks read from the instance
image, not from a model; an ablation, never the default.

Reported as ORACLE everywhere. Object subtasks see every instance of the category (and its
children); image and description subtasks only the exact instance, at any range and on every
object; relevance is high when a goal instance is anywhere in the frame. ``miss_rate`` drops
true detections and ``false_positive_rate`` adds a confident detection of a wrong visible object.
The honest presets are in ``sim_harness.sim_perception``.
"""

from __future__ import annotations

import numpy as np

from edge.decision.goals import Goal
from edge.mapping.goal_projector import GoalDetection
from edge.perception.interface import PerceptionInput, PerceptionOutput
from sim_harness.episodes import Subtask
from sim_harness.perception_models import OracleConfig, Preset
from sim_harness.scene import Scene

__all__ = ["OracleConfig", "OraclePerception"]


class OraclePerception:
    """Implements ``edge.perception.Perception`` (after ``begin_subtask`` gives it the ground truth)."""

    name = "oracle"

    def __init__(self, cfg: OracleConfig, seed: int, objects: bool = True):
        self.cfg = cfg
        self.rng = np.random.default_rng(seed)
        self.want_objects = objects
        self._subtask: Subtask | None = None
        self._scene: Scene | None = None

    # --- the Perception interface ------------------------------------------------------------

    def describe(self) -> dict:
        return Preset("ideal", self.cfg).describe()

    def begin_subtask(self, subtask: Subtask, scene: Scene) -> None:
        self._subtask, self._scene = subtask, scene

    def prepare_goal(self, goal: Goal) -> Goal:
        return goal

    def perceive(self, frame: PerceptionInput, goal: Goal, detect: bool) -> PerceptionOutput:
        if self._subtask is None or frame.instance is None:
            raise RuntimeError("OraclePerception needs begin_subtask() and frames with instance ids")
        sub, scene = self._subtask, self._scene
        return PerceptionOutput(
            goal_detections=self.detect(frame.instance, sub, scene) if detect else None,
            object_detections=self.objects(frame.instance, scene) if detect and self.want_objects else (),
            relevance=self.relevance(frame.instance, sub),
        )

    # --- the oracle itself -------------------------------------------------------------------

    def goal_ids(self, subtask: Subtask) -> set[int]:
        return {g.object_id for g in subtask.instances}

    def detect(self, instance: np.ndarray, subtask: Subtask, scene: Scene) -> tuple[GoalDetection, ...]:
        ids, counts = np.unique(instance, return_counts=True)
        visible = {
            int(i): int(c) for i, c in zip(ids, counts, strict=True) if i > 0 and c >= self.cfg.min_area_px
        }
        goal = self.goal_ids(subtask)
        dets = []
        for oid in sorted(visible):
            if oid in goal and self.rng.random() >= self.cfg.miss_rate:
                dets.append(GoalDetection(instance == oid, self.cfg.confidence, subtask.category))
        wrong = sorted(o for o in visible if o not in goal)
        if wrong and self.cfg.false_positive_rate > 0 and self.rng.random() < self.cfg.false_positive_rate:
            oid = wrong[int(self.rng.integers(len(wrong)))]
            dets.append(GoalDetection(instance == oid, self.cfg.confidence, subtask.category))
        return tuple(dets)

    def objects(self, instance: np.ndarray, scene: Scene) -> tuple[GoalDetection, ...]:
        """Every visible object with its category, for the object memory."""
        ids, counts = np.unique(instance, return_counts=True)
        out = []
        for oid, c in zip(ids, counts, strict=True):
            obj = scene.by_id.get(int(oid))
            if obj is not None and c >= self.cfg.min_area_px:
                out.append(GoalDetection(instance == oid, self.cfg.confidence, obj.category))
        return tuple(out)

    def relevance(self, instance: np.ndarray, subtask: Subtask) -> float:
        goal = np.isin(instance, list(self.goal_ids(subtask)))
        seen = int(goal.sum()) >= self.cfg.min_area_px
        return self.cfg.relevance_seen if seen else self.cfg.relevance_unseen
