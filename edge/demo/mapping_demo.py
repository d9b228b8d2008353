"""The mapping layer on a synthetic depth sequence: a two-room flat, a scripted walk, a goal chair.

Writes ``metrics.json`` and ``mapping.png`` (occupancy, value-map mean and variance, goal
evidence) so a person can see what the maps hold. Replaced by the simulation harness later.
"""

from __future__ import annotations

import json
import math
import time
from collections import Counter
from pathlib import Path

import numpy as np

from edge.config.schema import EdgeConfig
from edge.demo.boxworld import Box, render, room_walls
from edge.demo.render_maps import render_maps
from edge.geometry.transforms import CameraMount, Pose2D
from edge.mapping.frame import intrinsics_from_config
from edge.mapping.goal_projector import GoalDetection
from edge.mapping.mapper import Mapper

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


def scripted_poses(start: Pose2D, waypoints: list[tuple[float, float]], forward: float, turn: float):
    """Discrete F/L/R motion: a full spin, then turn-then-forward to each waypoint."""
    pose = start
    yield pose
    for _ in range(round(2 * math.pi / turn)):
        pose = Pose2D(pose.x, pose.y, pose.yaw + turn)
        yield pose
    for wx, wy in waypoints:
        while math.hypot(wx - pose.x, wy - pose.y) > forward / 2:
            want = math.atan2(wy - pose.y, wx - pose.x)
            err = (want - pose.yaw + math.pi) % (2 * math.pi) - math.pi
            if abs(err) > turn / 2:
                pose = Pose2D(pose.x, pose.y, pose.yaw + math.copysign(turn, err))
            else:
                pose = pose.compose_forward(min(forward, math.hypot(wx - pose.x, wy - pose.y)))
            yield pose


def run(cfg: EdgeConfig, out_dir: Path) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    boxes = flat_scene()
    goal = next(b for b in boxes if b.id == GOAL_ID)
    intr = intrinsics_from_config(cfg)
    mount = CameraMount.from_config(cfg.camera)
    mapper = Mapper(cfg, intr)
    poses = list(
        scripted_poses(
            Pose2D(-3.0, -0.5, 0.0),
            [(-1.0, 0.0), (1.0, 0.0), (2.5, -1.0), (2.0, -1.3)],
            cfg.nav.forward_m,
            math.radians(cfg.nav.turn_deg),
        )
    )
    times, reasons, report = [], Counter(), None
    for step, pose in enumerate(poses):
        depth, ids = render(boxes, intr, mount, pose, max_range=cfg.camera.max_depth_m + 3.0)
        goal_px = ids == GOAL_ID
        relevance = 0.9 if goal_px.sum() >= cfg.perception.min_mask_area_px else 0.2
        detections = None
        if step % cfg.nav.detector_interval_steps == 0:
            detections = [GoalDetection(goal_px, 0.8, "chair")] if goal_px.any() else []
        t0 = time.perf_counter()
        report = mapper.update(depth, pose, relevance, detections)
        times.append((time.perf_counter() - t0) * 1e3)
        reasons.update(p.reason for p in report.projections)

    final = poses[-1]
    gx, gy = (goal.xmin + goal.xmax) / 2, (goal.ymin + goal.ymax) / 2
    occ = mapper.occupancy
    cell_area = cfg.map.resolution_m**2
    metrics = {
        "profile_map_cells": cfg.map.size_cells,
        "steps": len(poses),
        "explored_m2": round(float(occ.explored.sum()) * cell_area, 2),
        "free_m2": round(float(occ.free_mask().sum()) * cell_area, 2),
        "obstacle_m2": round(float(occ.obstacle_mask().sum()) * cell_area, 2),
        "goal_label": goal.label,
        "goal_candidate_cells": int(mapper.goals.candidates().sum()),
        "projection_distance_m": None
        if report.projection_distance_m is None
        else round(report.projection_distance_m, 3),
        "true_distance_to_goal_centre_m": round(math.hypot(gx - final.x, gy - final.y), 3),
        "detections": dict(reasons),
        "update_ms_median": round(float(np.median(times)), 3),
        "update_ms_p90": round(float(np.percentile(times, 90)), 3),
    }
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    render_maps(mapper, poses, out_dir / "mapping.png", goal_boxes=[goal])
    return metrics
