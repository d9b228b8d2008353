"""Benchmark: the robot process (``edge run``'s pipeline) on the simulator source in real time, at the
go1 profile's 2 Hz, without perception models (perception.backend none) and without a VLM.

``--profile go1_cpu`` (or any other profile) runs that profile's own perception chain instead
(``--perception models``, its default for every profile but go1): for go1_cpu the ONNX models with
depth_box masks behind the async detector, exactly as ``edge run`` builds it. The models come from
``--manifest``; without one (full-size models need the export venv: torch, ultralytics) the bench
says so and runs the tests' small graphs (``tests/perception_graphs.py``), labelled "TEST GRAPHS"
in ``models``: the pipeline and the chain's own work are real, the networks are not.

The simulator renders 15 fps frames in its own thread (only when the robot moved: a static scene
gives the same image for the same pose); its CPU time is measured in that thread and subtracted,
because on the robot the camera is not this process's work. Measured over ``--seconds`` after a
warm-up:

- ``latency_ms_p50`` / ``latency_ms_p99``: frame arrival to the action handed to the sink;
- ``jitter_ms_p99``: |interval between decisions - 500 ms|, p99;
- ``cpu_percent_one_core``: the process's CPU time (all threads, minus the renderer) / wall time;
- ``rss_mb``: resident memory at the end (and ``rss_peak_mb``);
- ``decision_hz_median``: decisions per second over the window (2.0 when the tick holds), the
  median over the repeats;
- with the async detector: ``detections_applied`` and ``detection_age_ms_p50`` (how old a result is
  when its tick applies it), and ``loadavg`` at the start and the end.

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
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
from _baseline import skfmm_240_ms
from _test_graphs import TEST_GRAPHS, say_missing, test_graph_models

from edge.config.loader import apply_overrides, load_profile
from edge.runtime.clock import WallClock
from edge.runtime.interfaces import RuntimeEvents
from edge.runtime.perception import NullPerception, build_robot_perception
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
        self.ages_ms: list[float] = []
        self.recording = False

    def on_perception(self, record):
        age = record.output.timings_ms.get("detection_age_ms")
        if self.recording and age is not None:
            self.ages_ms.append(age)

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


def models_config(cfg, manifest: str):
    """``cfg`` with its models: ``manifest`` when it exists, else the tests' graphs (said on stderr)."""
    if Path(manifest).is_file():
        return apply_overrides(cfg, {"perception": {"manifest": manifest}}), manifest
    say_missing("bench/runtime.py", Path(manifest))
    path, need = test_graph_models("bench-runtime-graphs-")
    return apply_overrides(cfg, {"perception": {**need, "manifest": path}}), TEST_GRAPHS


def run(
    seconds: float, warmup: float, episode_index: int, profile: str = "go1", models: str | None = None
) -> dict:
    """``models``: None for perception none, else the manifest of the profile's perception."""
    ep = load_episodes(str(BUNDLED_EPISODES))[episode_index]
    cfg = load_profile(profile)
    cfg = dataclasses.replace(  # the profile; its map grows with the explored area
        cfg,
        vlm=dataclasses.replace(cfg.vlm, enabled=False),
        runtime=dataclasses.replace(cfg.runtime, checkpoints=False),
    )
    label = "none"
    if models is None:
        cfg = dataclasses.replace(cfg, perception=dataclasses.replace(cfg.perception, backend="none"))
        perception = NullPerception()
    else:
        cfg, label = models_config(cfg, models)
        perception = build_robot_perception(cfg)
    backend = BuiltinBackend(cfg, str(BUNDLED_SCENES))
    sim = EpisodeSim(ep, backend, cfg, RunOptions(max_steps=100_000), perception=NullPerception())
    clock = WallClock()
    io = SimEpisodeIO(sim, clock, lockstep=False, fps=15.0)
    timing = Timing()
    rt = Runtime(cfg, io, io, perception, clock=clock, events=[timing])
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
    stats = perception.stats() if hasattr(perception, "stats") else None
    if hasattr(perception, "close"):
        perception.close()
    wall = window["t1"] - window["t0"]
    cpu = (window["cpu1"] - window["cpu0"]) - (window["render1"] - window["render0"])
    cpu_all = window["cpu1"] - window["cpu0"]
    lat = np.array(timing.latency_ms)
    sent = timing.sent_at
    gaps = np.diff(np.array(sent)) * 1e3
    jitter = np.abs(gaps - 1e3 / cfg.map.update_hz)
    stages = summary.status["stages"]
    extra = {}
    if stats is not None:
        ages = np.array(timing.ages_ms)
        extra = {
            "detections_applied": len(ages),
            "detection_age_ms_p50": round(float(np.percentile(ages, 50)), 1) if ages.size else None,
            "detector": stats,
        }
    return {
        "decision_hz_median": round((len(sent) - 1) / (sent[-1] - sent[0]), 3),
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
        "perception_ms_p50": stages["perception"].get("ms_p50"),
        "models": label,
        **extra,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=30.0, help="measured window per repeat")
    p.add_argument("--warmup", type=float, default=3.0)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--episode", type=int, default=0, help="index into the bundled episodes")
    p.add_argument("--profile", default="go1", help="the profile to run (go1, go1_cpu, ...)")
    p.add_argument(
        "--perception",
        choices=("none", "models"),
        help="none, or the profile's own perception models (default: none for go1, models otherwise)",
    )
    p.add_argument(
        "--manifest", default="out/models-random/manifest.yaml", help="models for --perception models"
    )
    args = p.parse_args()
    load0 = [round(v, 2) for v in os.getloadavg()]
    which = args.perception or ("none" if args.profile == "go1" else "models")
    models = None if which == "none" else args.manifest
    base = skfmm_240_ms(30)
    runs = [run(args.seconds, args.warmup, args.episode, args.profile, models) for _ in range(args.repeats)]
    out = {
        k: statistics.median(r[k] for r in runs) if isinstance(runs[0][k], (int, float)) else runs[-1][k]
        for k in runs[0]
        if runs[0][k] is not None
    }
    out["baseline_skfmm_240_ms"] = round(base, 3)
    out["latency_over_skfmm"] = round(out["latency_ms_p50"] / base, 2)
    out["repeats"] = args.repeats
    out["targets"] = {"latency_ms_p99": 50, "cpu_percent_one_core": 10, "rss_mb": 300}
    out["setup"] = (
        f"{args.profile} profile, sim source 15 fps real time, perception {which}, VLM off; median of repeats"
    )
    out["loadavg"] = {"start": load0, "end": [round(v, 2) for v in os.getloadavg()]}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
