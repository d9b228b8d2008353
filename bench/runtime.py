"""Benchmark: the robot process (``edge run``'s pipeline) on the simulator source in real time, at the
go1 profile's 2 Hz, without perception models (perception.backend none) and without a VLM.

The simulator renders 15 fps frames in its own thread (only when the robot moved: a static scene
gives the same image for the same pose); its CPU time is measured in that thread and subtracted,
because on the robot the camera is not this process's work. Measured over ``--seconds`` after a
warm-up:

- ``latency_ms_p50`` / ``latency_ms_p99``: frame arrival to the action handed to the sink;
- ``jitter_ms_p99``: |interval between decisions - 500 ms|, p99;
- ``cpu_percent_one_core``: the process's CPU time (all threads, minus the renderer) / wall time;
- ``rss_mb``: resident memory at the end (and ``rss_peak_mb``).

Targets (DESIGN.md): p99 <= 50 ms, <= 10 % of one core, <= 300 MB. One ``skfmm.distance`` on
240x240 is the in-process baseline (``latency_over_skfmm``). Prints one JSON line.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import os
import resource
import statistics
import threading
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
from _baseline import skfmm_240_ms

from edge.config.loader import load_profile
from edge.runtime.clock import WallClock
from edge.runtime.interfaces import RuntimeEvents
from edge.runtime.perception import NullPerception
from edge.runtime.pipeline import Runtime
from sim_harness.backend import BuiltinBackend
from sim_harness.episodes import load_episodes
from sim_harness.paths import BUNDLED_EPISODES, BUNDLED_SCENES
from sim_harness.runner import EpisodeSim, RunOptions
from sim_harness.runtime_source import SimEpisodeIO


class Timing(RuntimeEvents):
    def __init__(self):
        self.latency_ms: list[float] = []
        self.sent_at: list[float] = []
        self.recording = False

    def on_action(self, command):
        if self.recording:
            self.latency_ms.append(command.latency_s * 1e3)
            self.sent_at.append(time.monotonic())


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def run(seconds: float, warmup: float, episode_index: int) -> dict:
    ep = load_episodes(str(BUNDLED_EPISODES))[episode_index]
    cfg = load_profile("go1")
    cfg = dataclasses.replace(  # the go1 profile; its map grows with the explored area
        cfg,
        perception=dataclasses.replace(cfg.perception, backend="none"),
        vlm=dataclasses.replace(cfg.vlm, enabled=False),
        runtime=dataclasses.replace(cfg.runtime, checkpoints=False),
    )
    backend = BuiltinBackend(cfg, str(BUNDLED_SCENES))
    sim = EpisodeSim(ep, backend, cfg, RunOptions(max_steps=100_000), perception=NullPerception())
    clock = WallClock()
    io = SimEpisodeIO(sim, clock, lockstep=False, fps=15.0)
    timing = Timing()
    rt = Runtime(cfg, io, io, NullPerception(), clock=clock, events=[timing])
    io.submit = rt.submit
    window: dict = {}

    def measure():
        time.sleep(warmup)
        timing.recording = True
        window.update(t0=time.monotonic(), cpu0=time.process_time(), render0=io.render_cpu_s)
        time.sleep(seconds)
        window.update(t1=time.monotonic(), cpu1=time.process_time(), render1=io.render_cpu_s, rss=_rss_mb())
        timing.recording = False
        rt.request_stop("benchmark over")

    th = threading.Thread(target=measure, daemon=True)
    th.start()
    summary = asyncio.run(rt.run())
    th.join()
    wall = window["t1"] - window["t0"]
    cpu = (window["cpu1"] - window["cpu0"]) - (window["render1"] - window["render0"])
    cpu_all = window["cpu1"] - window["cpu0"]
    lat = np.array(timing.latency_ms)
    gaps = np.diff(np.array(timing.sent_at)) * 1e3
    jitter = np.abs(gaps - 1e3 / cfg.map.update_hz)
    stages = summary.status["stages"]
    return {
        "latency_ms_p50": round(float(np.percentile(lat, 50)), 2),
        "latency_ms_p99": round(float(np.percentile(lat, 99)), 2),
        "jitter_ms_p99": round(float(np.percentile(jitter, 99)), 2),
        "cpu_percent_one_core": round(100 * cpu / wall, 2),
        "rss_mb": round(window["rss"], 1),
        "rss_peak_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "cpu_percent_incl_render": round(100 * cpu_all / wall, 2),
        "decisions": int(lat.size),
        "seconds": round(wall, 2),
        "mapping_ms_p50": stages["mapping"].get("ms_p50"),
        "decision_ms_p50": stages["decision"].get("ms_p50"),
        "frames_superseded": summary.status["superseded"]["frames"],
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=30.0, help="measured window per repeat")
    p.add_argument("--warmup", type=float, default=3.0)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--episode", type=int, default=0, help="index into the bundled episodes")
    args = p.parse_args()
    base = skfmm_240_ms(30)
    runs = [run(args.seconds, args.warmup, args.episode) for _ in range(args.repeats)]
    out = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    out["baseline_skfmm_240_ms"] = round(base, 3)
    out["latency_over_skfmm"] = round(out["latency_ms_p50"] / base, 2)
    out["repeats"] = args.repeats
    out["targets"] = {"latency_ms_p99": 50, "cpu_percent_one_core": 10, "rss_mb": 300}
    out["setup"] = "go1 profile, sim source 15 fps real time, perception none, VLM off; median of repeats"
    print(json.dumps(out))


if __name__ == "__main__":
    main()
