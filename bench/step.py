"""Benchmark: one full agent step without perception and VLM (mapping + frontiers + scoring +
allocation + planning), at 240x240 and 480x480.

Observations of a closed-loop run through the synthetic flat are recorded once (rendering is not
timed), then replayed through fresh agents: the step is deterministic, so the replay takes the
same decisions as the live run. Median over every step of every repeat; one ``skfmm.distance``
on 240x240 is the in-process baseline. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2
import numpy as np
from _baseline import skfmm_240_ms

from edge.config.loader import load_profile
from edge.decision.agent import Agent, Observation
from edge.decision.goals import Goal
from edge.demo.box_loop import drive
from edge.demo.flat_demo import GOAL_ID, flat_scene
from edge.geometry.transforms import Pose2D


def _config(size: int):
    cfg = load_profile("go1")
    half = size * cfg.map.resolution_m / 2
    return dataclasses.replace(
        cfg, map=dataclasses.replace(cfg.map, size_cells=size, origin_xy=(-half, -half))
    )


def record(cfg, steps: int) -> list[Observation]:
    agent = Agent(cfg)
    agent.start_goal(Goal("object", "chair"), 0.0)
    rec = drive(
        agent, cfg, flat_scene(), Pose2D(-3.0, -0.5, 0.0), GOAL_ID, steps, "chair", keep_observations=True
    )
    return rec.observations


def bench_steps(cfg, observations: list[Observation], repeats: int) -> tuple[list[float], float]:
    times, fmm = [], 0
    for _ in range(repeats):
        agent = Agent(cfg)
        agent.start_goal(Goal("object", "chair"), 0.0)
        for obs in observations:
            t0 = time.perf_counter()
            agent.step(obs)
            times.append((time.perf_counter() - t0) * 1e3)
        fmm += agent.planner.fmm_calls
    return times, fmm / (repeats * len(observations))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=120, help="max steps of the recorded run")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    base = skfmm_240_ms(30)
    line = {"baseline_skfmm_240_ms_median": round(base, 3)}
    for size in (240, 480):
        cfg = _config(size)
        obs = record(cfg, args.steps)
        times, fmm_per_step = bench_steps(cfg, obs, args.repeats)
        med = statistics.median(times)
        line[f"step_ms_median_{size}"] = round(med, 3)
        line[f"step_ms_p90_{size}"] = round(float(np.percentile(times, 90)), 3)
        line[f"fmm_calls_per_step_{size}"] = round(fmm_per_step, 3)
        line[f"ratio_{size}_to_skfmm"] = round(med / base, 3)
        line[f"steps_{size}"] = len(obs)
    print(json.dumps(line))


if __name__ == "__main__":
    main()
