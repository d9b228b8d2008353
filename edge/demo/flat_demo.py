"""The runtime on a synthetic flat: the per-agent step drives a simulated robot through two goals.

A two-room flat of boxes is rendered by an exact ray caster; perception is an *oracle* (goal
masks from the instance image, relevance 0.9 when the goal is in view, else 0.2) because no model
weights exist here. The agent finds the chair, then (lifelong: maps kept) the sofa, which its
object memory saw on the way. Writes ``metrics.json`` and ``demo.png``. The simulation harness
(GOAT-Bench episodes, scene bundles) replaces this later.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from edge.config.schema import EdgeConfig
from edge.decision.agent import Agent
from edge.decision.goals import Goal
from edge.demo.box_loop import drive
from edge.demo.boxworld import Box, room_walls
from edge.demo.render_maps import render_maps
from edge.geometry.transforms import Pose2D

GOAL_ID = 7


def flat_scene() -> list[Box]:
    """Two rooms (5 x 4 m each) joined by a 1 m doorway, with furniture."""
    boxes = room_walls(-5.0, -2.0, 5.0, 2.0)
    boxes += [
        Box(-0.05, -2.0, 0.0, 0.05, -0.5, 2.5),  # dividing wall, doorway y in [-0.5, 0.5]
        Box(-0.05, 0.5, 0.0, 0.05, 2.0, 2.5),
        Box(-4.6, 1.0, 0.0, -2.6, 1.9, 0.45, id=3, label="bed"),
        Box(-2.0, -1.9, 0.0, -1.2, -1.5, 0.8, id=4, label="dresser"),
        Box(1.5, -0.4, 0.0, 2.7, 0.4, 0.75, id=5, label="table"),
        Box(3.8, 1.2, 0.0, 4.8, 1.9, 0.9, id=6, label="sofa"),
        Box(3.0, -1.7, 0.0, 3.5, -1.2, 0.9, id=GOAL_ID, label="chair"),
    ]
    return boxes


def box_distance(b: Box, x: float, y: float) -> float:
    """Euclidean distance from (x, y) to the box footprint (0 inside)."""
    return math.hypot(max(b.xmin - x, 0.0, x - b.xmax), max(b.ymin - y, 0.0, y - b.ymax))


def run(cfg: EdgeConfig, out_dir: Path, goals: tuple[str, ...] = ("chair", "sofa")) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    boxes = flat_scene()
    by_label = {b.label: b for b in boxes if b.id}
    agent = Agent(cfg)
    pose, stamp, poses, per_goal, step_ms = Pose2D(-3.0, -0.5, 0.0), 0.0, [], [], []
    for label in goals:
        target = by_label[label]
        agent.start_goal(Goal("object", label), stamp)
        others = [(b.id, b.label) for b in boxes if b.id and b.id != target.id]
        rec = drive(
            agent, cfg, boxes, pose, target.id, cfg.nav.max_steps + 1, label, others, (0.9, 0.2), stamp
        )
        pose, stamp, res = rec.poses[-1], rec.stamp, rec.results[-1]
        poses += rec.poses
        step_ms += rec.step_ms
        modes: dict[str, int] = {}
        for r in rec.results:
            if r.trace and r.trace.get("mode"):
                modes[r.trace["mode"]] = modes.get(r.trace["mode"], 0) + 1
        dist = box_distance(target, pose.x, pose.y)
        stopped = res.action is not None and res.action.name == "STOP"
        per_goal.append(
            {
                "goal": label,
                "steps": agent.state.session.steps,
                "status": res.status,
                "success": bool(stopped and dist <= cfg.nav.success_distance_m),
                "distance_to_goal_m": round(dist, 3),
                "steps_by_mode": modes,
            }
        )
    occ = agent.mapper.occupancy
    metrics = {
        "perception": "oracle (instance masks), no VLM",
        "goals": per_goal,
        "success_rate": sum(g["success"] for g in per_goal) / len(per_goal),
        "explored_m2": round(occ.explored_cells() * cfg.map.resolution_m**2, 2),
        "map_tiles": agent.mapper.n_tiles,
        "step_ms_median": round(float(np.median(step_ms)), 3),
        "fmm_calls": agent.planner.fmm_calls,
    }
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    render_maps(agent.mapper, poses, out_dir / "demo.png", goal_boxes=[by_label[g] for g in goals])
    return metrics
