"""Benchmark: one full agent step without perception and VLM (mapping + frontiers + scoring +
allocation + planning), in a small flat and in a 60 x 60 m explored area.

Observations of a closed-loop run are recorded once (rendering is not timed), then replayed through
fresh agents: the step is deterministic, so the replay takes the same decisions as the live run.

* ``240``: the synthetic two-room flat (10 x 4 m), from an empty map: the area the old fixed
  240 x 240 window covered.
* ``large``: a 60 x 60 m building of 36 rooms (10 x 10 m, doors in every shared wall). The agent's
  map already holds the whole building explored except four rooms, as a lifelong map restored
  from a checkpoint would (written straight into its tiles, ``edge/demo/building.py``); it looks for a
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
from edge.demo.building import LARGE_START, large_building, prefill_building
from edge.demo.flat_demo import GOAL_ID, flat_scene
from edge.geometry.transforms import Pose2D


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
