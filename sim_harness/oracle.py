"""ORACLE perception for simulation: goal masks read from the instance image, not from a model.

Reported as an oracle everywhere. Object subtasks see every instance of the category (and its
children); image and description subtasks only the exact instance. ``miss_rate`` drops true
detections and ``false_positive_rate`` adds a confident detection of a wrong visible object, so
the failure-mode shift of the paper's perception ablation can be reproduced. Relevance for the
value map comes from the same source: high when a goal instance is in view, low otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge.decision.goals import Goal
from edge.mapping.goal_projector import GoalDetection
from edge.perception.interface import PerceptionInput, PerceptionOutput
from sim_harness.episodes import Subtask
from sim_harness.scene import Scene


@dataclass(frozen=True)
class OracleConfig:
    miss_rate: float = 0.0
    false_positive_rate: float = 0.0
    confidence: float = 0.9
    min_area_px: int = 100
    relevance_seen: float = 0.9
    relevance_unseen: float = 0.2

    def __post_init__(self) -> None:
        for name in ("miss_rate", "false_positive_rate", "confidence"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"oracle {name} must be in [0, 1], got {v!r}")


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
        return {
            "name": "ORACLE",
            "summary": (
                f"ORACLE (instance masks; miss {self.cfg.miss_rate:.2f}, "
                f"false positive {self.cfg.false_positive_rate:.2f})"
            ),
            "params": {k: getattr(self.cfg, k) for k in self.cfg.__dataclass_fields__},
        }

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
