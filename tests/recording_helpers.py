"""The parity recording both recording test modules read: a two-agent team in a small room, three
goals, written once per session (conftest's ``recording``) and copied per test (``copy``)."""

from __future__ import annotations

import json
import math

import numpy as np
from helpers import level_cfg, reseal, shoot

from edge.decision.agent import Observation
from edge.decision.goals import Goal
from edge.demo.boxworld import Box, move, room_walls
from edge.geometry.transforms import Pose2D
from edge.mapping.goal_projector import GoalDetection
from sim_harness.recording import Recorder
from sim_harness.team import Team

CHAIR = Box(2.0, 0.8, 0.0, 2.5, 1.3, 0.9, id=7, label="chair")
SOFA = Box(-2.2, -2.0, 0.0, -1.2, -1.4, 0.8, id=8, label="sofa")
BOXES = [*room_walls(-3.0, -3.0, 3.0, 3.0), CHAIR, SOFA]
GOALS = [
    Goal("object", "chair"),
    Goal("description", "sofa", text="the grey sofa by the wall"),
    Goal("image", "chair", image=np.arange(48, dtype=np.uint8).reshape(4, 4, 3)),
]
STEPS = 4  # per goal: the agents' budget, so each goal has 5 steps (the last one says "done")


def recording_cfg():
    return level_cfg(
        **{"camera.width": 64, "camera.height": 48, "camera.depth_downsample": 1, "camera.hfov_deg": 87.0}
    )


def record(root, fail_at: int | None = None, agents: int = 2):
    """A two-agent team in a small room, three goals (one of each modality). Detections on every
    other step, object detections and relevance on some, so every packed field is exercised."""
    cfg = recording_cfg()
    team = Team(cfg, agents)
    poses = [Pose2D(0.0, 0.0, 0.0), Pose2D(-0.5, 0.5, math.pi / 2)][:agents]
    stamp, t = 0.0, 0
    with Recorder(root, cfg, agents) as rec:
        for goal in GOALS:
            team.start_goal(goal, stamp, STEPS)
            rec.goal(goal, stamp, STEPS)
            while True:
                if t == fail_at:
                    raise RuntimeError("camera unplugged")
                obs = []
                for i, pose in enumerate(poses):
                    depth, ids = shoot(cfg, BOXES, pose)
                    dets = None if t % 2 else (GoalDetection(ids == CHAIR.id, 0.8, "chair"),)
                    objs = (GoalDetection(ids == SOFA.id, 0.7, "sofa"),) if i == 0 else ()
                    rel = None if i else 0.25 + 0.1 * (t % 3)
                    obs.append(
                        Observation(
                            depth, pose, stamp, goal_detections=dets, object_detections=objs, relevance=rel
                        )
                    )
                results = team.step(obs)
                rec.step(obs, results)
                stamp += 0.5
                t += 1
                if all(r.action is None for r in results) or any(
                    r.action and r.action.name == "STOP" for r in results
                ):
                    break
                poses = [
                    p if r.action is None else move(BOXES, p, int(r.action), 0.25, math.radians(30), 0.17)
                    for p, r in zip(poses, results, strict=True)
                ]
    return root


def event_lines(root):
    return (root / "events.jsonl").read_text().splitlines(keepends=True)


def write_event_lines(root, lines):
    (root / "events.jsonl").write_text("".join(lines))


def read_manifest(root):
    return json.loads((root / "manifest.json").read_text())


def edit_event_line(root, k, change):
    lines = event_lines(root)
    rec = json.loads(lines[k])
    change(rec)
    lines[k] = json.dumps(rec) + "\n"
    write_event_lines(root, lines)
    reseal(root)
