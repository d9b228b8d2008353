"""Benchmark: one full mapping update (occupancy + BVM + GoalProjector) from a 212x120 depth frame.

Median over >= 50 repetitions into a 240x240 and a 480x480 grid, on one core. The baseline run in
the same process is one ``skfmm.distance`` on a 240x240 grid (the planner's unit of cost), so the
ratios stay comparable across machines. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2
from _baseline import skfmm_240_ms

from edge.config.loader import load_profile
from edge.demo.boxworld import render
from edge.demo.flat_demo import GOAL_ID, flat_scene
from edge.geometry.transforms import CameraMount, Pose2D
from edge.mapping.frame import intrinsics_from_config
from edge.mapping.goal_projector import GoalDetection
from edge.mapping.mapper import Mapper


def _config(size: int):
    cfg = load_profile("go1")  # 424x240 depth, stride 2 -> 212x120 projected
    half = size * cfg.map.resolution_m / 2
    return dataclasses.replace(
        cfg, map=dataclasses.replace(cfg.map, size_cells=size, origin_xy=(-half, -half))
    )


def _frames(cfg, n: int):
    intr = intrinsics_from_config(cfg)
    mount = CameraMount.from_config(cfg.camera)
    boxes = flat_scene()
    frames = []
    for k in range(n):
        pose = Pose2D(1.0 + 0.02 * k, -0.5, -0.6 + 2 * math.pi * k / n * 0.1)
        depth, ids = render(boxes, intr, mount, pose, max_range=8.0)
        frames.append((pose, depth, ids == GOAL_ID))
    return frames


def bench_update(size: int, reps: int) -> float:
    cfg = _config(size)
    mapper = Mapper(cfg)
    frames = _frames(cfg, 10)
    times = []
    for i in range(reps + 5):
        pose, depth, goal = frames[i % len(frames)]
        dets = [GoalDetection(goal, 0.8)] if goal.any() else []
        t0 = time.perf_counter()
        mapper.update(depth, pose, 0.7, dets)
        if i >= 5:  # warm-up
            times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--reps", type=int, default=100)
    args = parser.parse_args()
    reps = max(50, args.reps)
    cv2.setNumThreads(1)
    base = skfmm_240_ms(reps)
    u240 = bench_update(240, reps)
    u480 = bench_update(480, reps)
    print(
        json.dumps(
            {
                "update_ms_median_240": round(u240, 3),
                "update_ms_median_480": round(u480, 3),
                "baseline_skfmm_240_ms_median": round(base, 3),
                "ratio_240_to_skfmm": round(u240 / base, 3),
                "ratio_480_to_skfmm": round(u480 / base, 3),
                "reps": reps,
                "depth_frame": "212x120",
            }
        )
    )


if __name__ == "__main__":
    main()
