"""Benchmark: one full agent step without perception and VLM (mapping + frontiers + scoring +
allocation + planning), in a small flat and in a 60 x 60 m explored area.

Observations of a closed-loop run are recorded once (rendering is not timed), then replayed through
fresh agents: the step is deterministic, so the replay takes the same decisions as the live run.

* ``240``: the synthetic two-room flat (10 x 4 m), from an empty map: the area the old fixed
  240 x 240 window covered.
* ``large``: a 60 x 60 m building of 36 rooms (10 x 10 m, doors in every shared wall). The agent's
  map already holds the whole building explored except four rooms, as a lifelong map restored
  from a checkpoint would (written straight into its tiles from the geometry); it then looks for a
  chair in one of the unexplored rooms.

Median over every step of every repeat; one ``skfmm.distance`` on 240x240, sampled between the
steps, is the in-process baseline. Prints one JSON line with the map's resident bytes.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2
import numpy as np
from _baseline import Baseline

from edge.config.loader import load_profile
from edge.decision.agent import Agent, Observation
from edge.decision.goals import Goal
from edge.demo.box_loop import drive
from edge.demo.boxworld import Box, room_walls
from edge.demo.flat_demo import GOAL_ID, flat_scene
from edge.geometry.transforms import Pose2D

ROOMS, ROOM_M, DOOR_M, WALL_M = 6, 10.0, 1.2, 0.1
UNEXPLORED = ((0, 4), (1, 4), (4, 1), (5, 5))  # (row, column) of the rooms the map lacks
LARGE_START = Pose2D(25.0, 25.0, 0.0)  # centre of room (2, 2)
LARGE_CHAIR = Box(44.0, 12.0, 0.0, 44.5, 12.5, 0.9, id=GOAL_ID, label="chair")  # room (1, 4)


def large_building() -> list[Box]:
    """36 rooms of 10 x 10 m on [0, 60]^2, a 1.2 m door in the middle of every shared wall."""
    side = ROOMS * ROOM_M
    boxes = room_walls(0.0, 0.0, side, side)
    h, d = WALL_M / 2, DOOR_M / 2
    for k in range(1, ROOMS):
        w = k * ROOM_M
        for r in range(ROOMS):
            lo, mid, hi = r * ROOM_M, r * ROOM_M + ROOM_M / 2, (r + 1) * ROOM_M
            boxes += [Box(w - h, lo, 0, w + h, mid - d, 2.5), Box(w - h, mid + d, 0, w + h, hi, 2.5)]
            boxes += [Box(lo, w - h, 0, mid - d, w + h, 2.5), Box(mid + d, w - h, 0, hi, w + h, 2.5)]
    for r in range(ROOMS):
        for c in range(ROOMS):  # a table in every room, off the door lines
            x, y = c * ROOM_M + 2.0, r * ROOM_M + 2.0
            boxes.append(Box(x, y, 0.0, x + 1.2, y + 0.8, 0.75, id=100 + r * ROOMS + c, label="table"))
    return [*boxes, LARGE_CHAIR]


def prefill_building(agent: Agent, boxes: list[Box]) -> None:
    """Write the building into the agent's tiles as explored (obstacles where boxes stand below
    the camera's band top), leaving the ``UNEXPLORED`` rooms unknown; seen once by the value map."""
    cfg, m = agent.cfg, agent.mapper
    res = cfg.map.resolution_m
    n = round(ROOMS * ROOM_M / res)
    rect = (-4, n + 4, -4, n + 4)
    rows = np.arange(rect[0], rect[1])
    cols = np.arange(rect[2], rect[3])
    x = (cols + 0.5) * res
    y = (rows + 0.5) * res
    obstacle = np.zeros((rows.size, cols.size), dtype=bool)
    for b in boxes:
        if b.zmin < cfg.occupancy.obstacle_max_height_m and b.zmax > cfg.occupancy.obstacle_min_height_m:
            obstacle[np.ix_((y >= b.ymin) & (y <= b.ymax), (x >= b.xmin) & (x <= b.xmax))] = True
    explored = np.zeros_like(obstacle)
    explored[np.ix_((y > -0.2) & (y < n * res + 0.2), (x > -0.2) & (x < n * res + 0.2))] = True
    for r, c in UNEXPLORED:
        inside_y = (y > r * ROOM_M + WALL_M) & (y < (r + 1) * ROOM_M - WALL_M)
        inside_x = (x > c * ROOM_M + WALL_M) & (x < (c + 1) * ROOM_M - WALL_M)
        explored[np.ix_(inside_y, inside_x)] = False
    logodds = np.where(obstacle, 3.5, -3.0).astype(np.float32) * explored
    m.occupancy.store.write(
        rect, {"logodds": logodds, "explored": explored, "visited": np.zeros_like(explored)}, explored
    )
    m.occupancy.recompute_bounds()
    mu = np.full(explored.shape, 0.3, np.float32)
    var = np.where(explored, 0.2, cfg.bvm.var0).astype(np.float32)
    m.value_map.store.write(rect, {"mu": np.where(explored, mu, cfg.bvm.mu0), "var": var}, explored)


def record(cfg, steps: int, large: bool) -> list[Observation]:
    agent = _agent(cfg, large)
    scene, start = (large_building(), LARGE_START) if large else (flat_scene(), Pose2D(-3.0, -0.5, 0.0))
    rec = drive(agent, cfg, scene, start, GOAL_ID, steps, "chair", keep_observations=True)
    return rec.observations


def _agent(cfg, large: bool) -> Agent:
    agent = Agent(cfg)
    if large:
        prefill_building(agent, large_building())
    agent.start_goal(Goal("object", "chair"), 0.0)
    return agent


def bench_steps(cfg, observations: list[Observation], repeats: int, large: bool, base: Baseline):
    times, fmm, nbytes = [], 0, 0
    for _ in range(repeats):
        agent = _agent(cfg, large)
        for k, obs in enumerate(observations):
            t0 = time.perf_counter()
            agent.step(obs)
            times.append((time.perf_counter() - t0) * 1e3)
            if k % 4 == 0:
                base.sample()
        fmm += agent.planner.fmm_calls
        nbytes = agent.mapper.resident_bytes
        explored_m2 = agent.mapper.occupancy.explored_cells() * cfg.map.resolution_m**2
    return times, fmm / (repeats * len(observations)), nbytes, explored_m2


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=120, help="max steps of each recorded run")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    cfg = load_profile("go1")
    base = Baseline()
    line: dict = {}
    for name, large in (("240", False), ("large", True)):
        obs = record(cfg, args.steps, large)
        mark = len(base.times_ms)
        times, fmm_per_step, nbytes, explored_m2 = bench_steps(cfg, obs, args.repeats, large, base)
        baseline = statistics.median(base.times_ms[mark:])
        med = statistics.median(times)
        line[f"step_ms_median_{name}"] = round(med, 3)
        line[f"step_ms_p90_{name}"] = round(float(np.percentile(times, 90)), 3)
        line[f"fmm_calls_per_step_{name}"] = round(fmm_per_step, 3)
        line[f"ratio_{name}_to_skfmm"] = round(med / baseline, 3)
        line[f"steps_{name}"] = len(obs)
        line[f"map_resident_bytes_{name}"] = nbytes
        line[f"explored_m2_{name}"] = round(explored_m2, 1)
        line[f"bytes_per_explored_m2_{name}"] = round(nbytes / max(explored_m2, 1e-9))
    line["large_over_240"] = round(line["ratio_large_to_skfmm"] / line["ratio_240_to_skfmm"], 3)
    line["baseline_skfmm_240_ms_median"] = round(base.median_ms(), 3)
    print(json.dumps(line))


if __name__ == "__main__":
    main()
