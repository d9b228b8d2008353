"""Benchmark: one full mapping update (occupancy + BVM + GoalProjector) from a 212x120 depth frame.

The map has no fixed size: it is tiles that grow with the explored area. Median over >= 50
repetitions into a map that already holds a 12 x 12 m ("240", the old 240x240 window), a 24 x 24 m
("480") and a 60 x 60 m explored square ("60m", grown tile by tile), on one core: the update touches
only the cells in view, so the three should cost the same. The baseline run in the same process is
one ``skfmm.distance`` on a 240x240 grid (the planner's unit of cost), so the ratios stay comparable
across machines. Prints one JSON line, with the resident bytes of each map.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2
import numpy as np
from _baseline import Baseline

from edge.config.loader import load_profile
from edge.demo.boxworld import render
from edge.demo.flat_demo import GOAL_ID, flat_scene
from edge.geometry.transforms import CameraMount, Pose2D
from edge.mapping.frame import intrinsics_from_config
from edge.mapping.goal_projector import GoalDetection
from edge.mapping.mapper import Mapper


def _config():
    return load_profile("go1")  # 424x240 depth, stride 2 -> 212x120 projected


def prefill(mapper: Mapper, side_m: float) -> None:
    """Give ``mapper`` every tile of a ``side_m`` square around the origin, as explored free space
    seen once (through ``import_state``, the checkpoint path)."""
    meta, arrays = mapper.export_state()
    t, res = mapper.geometry.tile, mapper.geometry.lattice.resolution
    n = math.ceil(side_m / 2 / res / t)
    keys = np.array([(i, j) for i in range(-n, n) for j in range(-n, n)], dtype=np.int64)
    shape = (len(keys), t, t)
    arrays.update(
        {
            "occupancy.keys": keys,
            "occupancy.logodds": np.full(shape, -0.2, np.float32),
            "occupancy.explored": np.ones(shape, bool),
            "occupancy.visited": np.zeros(shape, bool),
            "value_map.keys": keys,
            "value_map.mu": np.full(shape, 0.5, np.float32),
            "value_map.var": np.full(shape, 0.3, np.float32),
        }
    )
    mapper.import_state(meta, arrays)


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


def bench_update(side_m: float, reps: int, base: Baseline) -> tuple[float, float, int]:
    """(update median ms, baseline median ms over the same stretch, resident bytes)."""
    cfg = _config()
    mapper = Mapper(cfg)
    prefill(mapper, side_m)
    frames = _frames(cfg, 10)
    times, mark = [], len(base.times_ms)
    for i in range(reps + 5):
        pose, depth, goal = frames[i % len(frames)]
        dets = [GoalDetection(goal, 0.8)] if goal.any() else []
        t0 = time.perf_counter()
        mapper.update(depth, pose, 0.7, dets)
        if i >= 5:  # warm-up
            times.append(time.perf_counter() - t0)
            if i % 2 == 0:
                base.sample()
    baseline = statistics.median(base.times_ms[mark:])
    return statistics.median(times) * 1e3, baseline, mapper.resident_bytes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--reps", type=int, default=100)
    args = parser.parse_args()
    reps = max(50, args.reps)
    cv2.setNumThreads(1)
    base = Baseline()
    line = {}
    for name, side in (("240", 12.0), ("480", 24.0), ("60m", 60.0)):
        ms, baseline, nbytes = bench_update(side, reps, base)
        line[f"update_ms_median_{name}"] = round(ms, 3)
        line[f"ratio_{name}_to_skfmm"] = round(ms / baseline, 3)
        line[f"baseline_skfmm_ms_median_{name}"] = round(baseline, 3)  # over that case's stretch
        line[f"map_resident_bytes_{name}"] = nbytes
    line.update(
        {"baseline_skfmm_240_ms_median": round(base.median_ms(), 3), "reps": reps, "depth_frame": "212x120"}
    )
    print(json.dumps(line))


if __name__ == "__main__":
    main()
