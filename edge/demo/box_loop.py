"""Closed loop in a box world: render, oracle detections, the agent's step, discrete motion.

One loop for the flat demo, the step benchmark and the decision-layer tests, so they all drive
the runtime the same way (detector every ``nav.detector_interval_steps``, masks of at least
``perception.min_mask_area_px``, stamps at ``map.update_hz``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from edge.config.schema import EdgeConfig
from edge.decision.agent import Agent, Observation, StepResult
from edge.demo.boxworld import Box, move, render
from edge.geometry.transforms import CameraMount, Pose2D
from edge.mapping.frame import intrinsics_from_config
from edge.mapping.goal_projector import GoalDetection


@dataclass
class LoopRecord:
    results: list[StepResult] = field(default_factory=list)
    poses: list[Pose2D] = field(default_factory=list)
    observations: list[Observation] = field(default_factory=list)
    step_ms: list[float] = field(default_factory=list)
    stamp: float = 0.0  # the clock after the last step


def drive(
    agent: Agent,
    cfg: EdgeConfig,
    boxes: list[Box],
    pose: Pose2D,
    goal_id: int | tuple[int, ...],
    max_steps: int,
    label: str = "goal",
    others: list[tuple[int, str]] = (),
    relevance: tuple[float, float] | None = None,
    t0: float = 0.0,
    keep_observations: bool = False,
    invisible: list[Box] = (),
) -> LoopRecord:
    """Until STOP, an exhausted budget or ``max_steps``. ``goal_id``: the box reported as the goal,
    or several (one detection of them all: look-alikes the detector takes for the goal).
    ``relevance``: (goal in view, not in view). ``invisible``: boxes that block motion but that the
    camera does not see (glass, a black sofa)."""
    intr, mount = intrinsics_from_config(cfg), CameraMount.from_config(cfg.camera)
    min_area = cfg.perception.min_mask_area_px
    rec = LoopRecord(poses=[pose], stamp=t0)
    for t in range(max_steps):
        depth, ids = render(boxes, intr, mount, pose, max_range=cfg.camera.max_depth_m + 3.0)
        seen = np.isin(ids, goal_id)
        visible = int(seen.sum()) >= min_area
        dets, objs = None, ()
        if t % cfg.nav.detector_interval_steps == 0:
            dets = (GoalDetection(seen, 0.8, label),) if visible else ()
            objs = tuple(
                GoalDetection(ids == i, 0.8, lab) for i, lab in others if int((ids == i).sum()) >= min_area
            )
        rel = None if relevance is None else relevance[0 if visible else 1]
        obs = Observation(depth, pose, rec.stamp, goal_detections=dets, object_detections=objs, relevance=rel)
        start = time.perf_counter()
        res = agent.step(obs)
        rec.step_ms.append((time.perf_counter() - start) * 1e3)
        rec.results.append(res)
        if keep_observations:
            rec.observations.append(obs)
        rec.stamp += 1.0 / cfg.map.update_hz
        if res.action is None or res.action.name == "STOP":
            break
        pose = move(
            [*boxes, *invisible],
            pose,
            int(res.action),
            cfg.nav.forward_m,
            math.radians(cfg.nav.turn_deg),
            cfg.nav.robot_radius_m,
        )
        rec.poses.append(pose)
    return rec
