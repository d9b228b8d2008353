"""Where the match score goes: goal evidence, the stop gate, and the object memory."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import level_cfg, shoot

from edge.config.schema import MemoryConfig, StopGateConfig
from edge.decision.agent import Agent, Observation
from edge.decision.goals import Goal
from edge.decision.memory import ObjectMemory
from edge.decision.stop_gate import check_stop
from edge.demo.boxworld import Box
from edge.geometry.transforms import Pose2D
from edge.mapping.goal_projector import GoalDetection, evidence_confidence

CHAIR = Box(1.6, -0.3, 0.0, 2.2, 0.3, 0.9, id=7, label="chair")


def test_evidence_is_confidence_times_match():
    mask = np.zeros((4, 4), bool)
    assert evidence_confidence(GoalDetection(mask, 0.8, "chair")) == pytest.approx(0.8)
    assert evidence_confidence(GoalDetection(mask, 0.8, "chair", match_score=0.25)) == pytest.approx(0.2)


def test_stop_gate_rejects_a_low_match():
    cfg = StopGateConfig()
    assert check_stop(0.8, cfg, match_score=0.3, min_match=0.5).reason == "low_match"
    assert check_stop(0.8, cfg, match_score=0.7, min_match=0.5).allowed
    assert check_stop(0.8, cfg, match_score=None, min_match=0.5).allowed  # object goals: no matcher
    assert check_stop(None, cfg, match_score=0.9, min_match=0.5).reason == "no_projection"
    paper = StopGateConfig(reject_low_match=False)  # the paper's DistGate looks at distance alone
    assert check_stop(0.8, paper, match_score=0.3, min_match=0.5) == check_stop(0.8, paper)
    assert check_stop(0.8, paper, match_score=0.3, min_match=0.5).reason == "ok"
    assert check_stop(3.5, paper, match_score=0.3, min_match=0.5).reason == "too_far"


def _run(match: float | None, steps: int = 12):
    """An image-goal agent 0.8 m in front of a chair it keeps detecting with ``match``."""
    cfg = level_cfg()
    agent = Agent(cfg)
    agent.start_goal(Goal("image", "chair", image=np.zeros((8, 8, 3), np.uint8)), 0.0)
    pose = Pose2D(0.8, 0.0, 0.0)
    depth, ids = shoot(cfg, [CHAIR], pose)
    gates = []
    for t in range(steps):
        det = GoalDetection(ids == CHAIR.id, 0.9, "chair", match_score=match)
        res = agent.step(Observation(depth, pose, float(t), goal_detections=(det,)))
        gates.append(res.trace.get("stop_gate", {}).get("reason"))
    return [g for g in gates if g is not None]


def test_agent_stops_on_a_good_match_and_not_on_a_wrong_instance():
    assert _run(0.9)[0] == "ok"
    low = _run(0.45)  # evidence still builds (0.9 x 0.45 per frame), but the instance is doubtful
    assert low and set(low) == {"low_match"}
    assert _run(None)[0] == "ok"  # object goals behave as before


def test_memory_image_goal_needs_the_threshold_and_the_category():
    mem = ObjectMemory(MemoryConfig(min_confidence=0.0, match_threshold=0.8))
    e = np.array([1.0, 0.0, 0.0])
    mem.remember("chair", 1.0, 1.0, 0.9, 0, embedding=e)
    mem.remember("sofa", 3.0, 1.0, 0.9, 0, embedding=e)
    near = Goal("image", "chair", image=np.zeros((8, 8, 3), np.uint8), embedding=(0.9, 0.1, 0.0))
    far = Goal("image", "chair", image=np.zeros((8, 8, 3), np.uint8), embedding=(0.5, 0.8, 0.0))
    assert mem.match(near).label == "chair"  # the sofa has the same embedding but the wrong category
    assert mem.match(far) is None  # cosine 0.53 < 0.8


def test_memory_description_goal_ranks_its_category():
    mem = ObjectMemory(MemoryConfig(min_confidence=0.0, match_threshold=0.8))
    mem.remember("chair", 1.0, 1.0, 0.9, 0, embedding=np.array([0.2, 1.0, 0.0]))
    mem.remember("chair", 5.0, 1.0, 0.9, 0, embedding=np.array([1.0, 0.1, 0.0]))
    mem.remember("table", 3.0, 1.0, 0.9, 0, embedding=np.array([1.0, 0.0, 0.0]))
    # text-image cosines are small (here 0.3 and 0.04): below the image threshold, still ranked
    goal = Goal("description", "chair", text="the chair by the door", embedding=(0.3, 0.0, 0.95))
    best = mem.match(goal)
    assert best.label == "chair" and best.x == 5.0
