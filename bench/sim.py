"""Benchmark: simulation steps per second end to end (render + simulated perception + runtime), one agent.

Runs the first bundled episode with a fixed step cap and reports total agent steps over wall time.
In the same process: the frame the run renders (depth and instance ids at the depth stride, no
RGB), the full 360x640 RGB-D + instance frame it used to render, the simulated perception alone on
those frames (a detector step, and a frame without the detector), and one skfmm.distance on
240x240 (the benchmarks' common baseline), so the share of the step that is simulation,
perception and runtime is visible and ratios survive a busy machine.

Then the first ``--pool-episodes`` bundled episodes as ``sim_harness run`` runs them, serially and
with ``--workers 2`` (spawned processes; their start-up is in the wall time): total agent steps
over wall time (``steps_per_s_workers_1``, ``steps_per_s_workers_2``) and per worker. On a
machine with fewer free cores than workers, the second number measures the machine, not the pool.

``--vlm sim``: the same episode with the simulated VLM judge on and off, interleaved and repeated
(medians): ``steps_per_s_vlm`` over ``steps_per_s_vlm_off`` is what the judge costs
(``vlm_over_off_steps_per_s``); ``steps_per_s_vlm_eager_rgb`` is the judge with colour cast on
every step, the renderer's behaviour before lazy RGB. ``--scene-style office``: the median step
time on a generated floor of that style (``--scene-tile N``: repeated N x N) over that on the
bundled flat, the same object-goal episode built on each, interleaved
(``office_over_flat_step_ms``).
Prints one JSON line.

``--workers-speedup`` measures only the pool instead (``workers_speedup``): the first
``--speedup-episodes`` bundled episodes (8 or more) serially and with 2 workers, alternately,
``--speedup-repeats`` times each; ``workers_2_speedup`` is the median 2-worker rate over the median
serial one, with the CPU seconds each run used (the workers' included) and the load averages around
the measurement.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2
from _baseline import skfmm_240_ms
from _sim_costs import floor_step_ms, judge_steps_per_s

from edge.config.loader import load_profile
from sim_harness.backend import BuiltinBackend
from sim_harness.cli import build_parser, worker_args
from sim_harness.episodes import load_episodes
from sim_harness.parallel import EpisodePool
from sim_harness.paths import BUNDLED_EPISODES, BUNDLED_SCENES
from sim_harness.perception_models import DEFAULT_PRESET, PRESETS
from sim_harness.run_setup import select_episodes, setup_run
from sim_harness.runner import RunOptions, build_perception, goal_for, run_episode
from sim_harness.serial import run
from sim_harness.sim_perception import SimFrame


def _median_ms(fn, n: int) -> float:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return round(statistics.median(times), 3)


def _harness_steps_per_s(episodes: int, max_steps: int, preset: str, workers: int) -> dict:
    """``sim_harness run --limit E --max-steps M [--workers K]``: agent steps over wall time."""
    with tempfile.TemporaryDirectory() as out:
        argv = ["run", "--limit", str(episodes), "--max-steps", str(max_steps), "--out", out]
        args = build_parser().parse_args([*argv, "--perception-model", preset, "--workers", str(workers)])
        t0 = time.perf_counter()
        cfg, opts, backend, _, _ = setup_run(args)
        pool = EpisodePool(worker_args(args), workers) if workers > 1 else None
        run(select_episodes(args), backend, cfg, opts, Path(out), info={}, pool=pool)
        wall = time.perf_counter() - t0
        with (Path(out) / "subtasks.csv").open(newline="") as f:
            steps = sum(int(r["steps"]) + 1 for r in csv.DictReader(f))
    return {"steps": steps, "wall_s": round(wall, 2), "steps_per_s": round(steps / wall, 2)}


def workers_speedup(episodes: int, max_steps: int, preset: str, repeats: int) -> dict:
    """``workers_2_speedup``: steps/s of ``sim_harness run --workers 2`` over the serial run's, same
    episodes, runs alternating (1, 2, 2, 1, ...) so that a load change hits both alike; medians."""
    import resource

    def cpu_s() -> float:  # this process's and its reaped children's (the workers') CPU seconds
        own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime

    load_before = os.getloadavg()
    rates: dict[int, list[float]] = {1: [], 2: []}
    walls: dict[int, list[float]] = {1: [], 2: []}
    cpus: dict[int, list[float]] = {1: [], 2: []}
    steps = set()
    for r in range(repeats):
        for k in (1, 2) if r % 2 == 0 else (2, 1):
            c0 = cpu_s()
            res = _harness_steps_per_s(episodes, max_steps, preset, k)
            cpus[k].append(round(cpu_s() - c0, 2))
            rates[k].append(res["steps_per_s"])
            walls[k].append(res["wall_s"])
            steps.add(res["steps"])
    if len(steps) != 1:
        raise RuntimeError(f"the serial and 2-worker runs took different steps: {sorted(steps)}")
    med = {k: statistics.median(v) for k, v in rates.items()}
    return {
        "workers_2_speedup": round(med[2] / med[1], 3),
        "steps_per_s_workers_1_median": round(med[1], 2),
        "steps_per_s_workers_2_median": round(med[2], 2),
        "steps_per_s_workers_1": rates[1],
        "steps_per_s_workers_2": rates[2],
        "wall_s_workers_1": walls[1],
        "wall_s_workers_2": walls[2],
        "speedup_pairs": [round(b / a, 3) for a, b in zip(rates[1], rates[2], strict=True)],
        # CPU seconds of the whole run (the workers' included): what the pool costs beyond the serial
        # run's work, which a busy machine changes far less than the wall clock
        "cpu_s_workers_1": cpus[1],
        "cpu_s_workers_2": cpus[2],
        "cpu_ratio_workers_2_to_1": round(statistics.median(cpus[2]) / statistics.median(cpus[1]), 3),
        "speedup_episodes": episodes,
        "speedup_steps": steps.pop(),
        "max_steps": max_steps,
        "cpu_cores": os.cpu_count(),
        "loadavg_before": [round(v, 2) for v in load_before],
        "loadavg_after": [round(v, 2) for v in os.getloadavg()],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--max-steps", type=int, default=80, help="per subtask")
    parser.add_argument("--episode", type=int, default=0)
    parser.add_argument("--perception-model", default=DEFAULT_PRESET, choices=tuple(PRESETS))
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--pool-episodes", type=int, default=4, help="episodes for the 1- and 2-worker runs")
    parser.add_argument("--vlm", default=None, help="e.g. sim: also measure the judge's cost per step")
    parser.add_argument("--judge-repeats", type=int, default=3)
    parser.add_argument("--scene-style", default=None, help="e.g. office: a generated floor against a flat")
    parser.add_argument("--scene-seed", type=int, default=0)
    parser.add_argument("--scene-tile", type=int, default=1, help="repeat the generated floor N x N")
    parser.add_argument("--workers-speedup", action="store_true", help="only workers_2_speedup (see above)")
    parser.add_argument("--speedup-episodes", type=int, default=8)
    parser.add_argument("--speedup-repeats", type=int, default=3)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    if args.workers_speedup:
        speedup = workers_speedup(
            args.speedup_episodes, args.max_steps, args.perception_model, args.speedup_repeats
        )
        print(json.dumps(speedup))
        return
    cfg = load_profile("sim_goat")
    preset = PRESETS[args.perception_model]
    episode = load_episodes(BUNDLED_EPISODES)[args.episode]
    backend = BuiltinBackend(cfg, str(BUNDLED_SCENES))
    backend.load(episode, 1)
    render_ms = _median_ms(lambda: backend.render(0), args.repeats)
    r = backend.renderer
    full_ms = _median_ms(lambda: r.render(backend.intr, backend.mount, backend.pose(0)), args.repeats)
    base = skfmm_240_ms(args.repeats)

    fr, pose = backend.render(0), backend.pose(0)
    perception = build_perception(preset, cfg, seed=0, objects=True)
    sub = episode.subtasks[0]
    perception.begin_subtask(sub, backend.scene)
    goal = perception.prepare_goal(goal_for(sub, backend))
    frame = SimFrame(fr.rgb, fr.depth, 0.0, fr.instance, pose=pose)
    detect_ms = _median_ms(lambda: perception.perceive(frame, goal, True), args.repeats)
    plain_ms = _median_ms(lambda: perception.perceive(frame, goal, False), args.repeats)

    t0 = time.perf_counter()
    log = run_episode(
        episode, backend, cfg, RunOptions(agents=1, max_steps=args.max_steps, perception=preset)
    )
    wall = time.perf_counter() - t0
    steps = sum(o.steps + 1 for o in log.outcomes)  # +1: the final STOP or budget step is rendered too
    pooled = {
        k: _harness_steps_per_s(args.pool_episodes, args.max_steps, args.perception_model, k) for k in (1, 2)
    }
    extra = {}
    if args.vlm:
        extra.update(judge_steps_per_s(args.vlm, episode, cfg, preset, args.max_steps, args.judge_repeats))
    if args.scene_style:
        extra.update(
            floor_step_ms(args.scene_style, args.scene_seed, args.scene_tile, cfg, preset, args.max_steps)
        )
    print(
        json.dumps(
            {
                "perception": preset.describe()["short"],
                "steps_per_s": round(steps / wall, 2),
                "steps": steps,
                "wall_s": round(wall, 2),
                "render_ms_median": render_ms,
                "render_stride": backend.stride,
                "render_full_rgbd_ms_median": full_ms,
                "perceive_detector_step_ms_median": detect_ms,
                "perceive_other_step_ms_median": plain_ms,
                "perceive_detector_step_to_render": round(detect_ms / render_ms, 3),
                "skfmm_240_ms": round(base, 3),
                "step_ms_over_skfmm": round(wall / steps * 1e3 / base, 3),
                "frame": f"{cfg.camera.width}x{cfg.camera.height}",
                "pool_episodes": args.pool_episodes,
                "cpu_cores": os.cpu_count(),
                **{f"steps_per_s_workers_{k}": v["steps_per_s"] for k, v in pooled.items()},
                **{f"wall_s_workers_{k}": v["wall_s"] for k, v in pooled.items()},
                "pool_steps": pooled[1]["steps"],
                "steps_per_s_per_worker_2": round(pooled[2]["steps_per_s"] / 2, 2),
                **extra,
            }
        )
    )


if __name__ == "__main__":
    main()
