"""Benchmark: simulation steps per second end to end (render + oracle perception + runtime), one agent.

Runs the first bundled episode with a fixed step cap and reports total agent steps over wall time.
In the same process: the frame the run renders (depth and instance ids at the depth stride, no
RGB), the full 360x640 RGB-D + instance frame it used to render, and one skfmm.distance on 240x240
(the benchmarks' common baseline), so the share of the step that is simulation vs runtime is
visible and ratios survive a busy machine. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2
from _baseline import skfmm_240_ms

from edge.config.loader import load_profile
from sim_harness.backend import BuiltinBackend
from sim_harness.cli import BUNDLED_EPISODES, BUNDLED_SCENES
from sim_harness.episodes import load_episodes
from sim_harness.runner import RunOptions, run_episode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--max-steps", type=int, default=80, help="per subtask")
    parser.add_argument("--episode", type=int, default=0)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    cfg = load_profile("sim_goat")
    episode = load_episodes(BUNDLED_EPISODES)[args.episode]
    backend = BuiltinBackend(cfg, str(BUNDLED_SCENES))
    backend.load(episode, 1)
    render_ms, full_ms = [], []
    r = backend.renderer
    for _ in range(20):
        t0 = time.perf_counter()
        backend.render(0)
        render_ms.append((time.perf_counter() - t0) * 1e3)
        t0 = time.perf_counter()
        r.render(backend.intr, backend.mount, backend.pose(0))
        full_ms.append((time.perf_counter() - t0) * 1e3)
    base = skfmm_240_ms(20)
    t0 = time.perf_counter()
    log = run_episode(episode, backend, cfg, RunOptions(agents=1, max_steps=args.max_steps))
    wall = time.perf_counter() - t0
    steps = sum(o.steps + 1 for o in log.outcomes)  # +1: the final STOP or budget step is rendered too
    print(
        json.dumps(
            {
                "steps_per_s": round(steps / wall, 2),
                "steps": steps,
                "wall_s": round(wall, 2),
                "render_ms_median": round(statistics.median(render_ms), 3),
                "render_stride": backend.stride,
                "render_full_rgbd_ms_median": round(statistics.median(full_ms), 3),
                "skfmm_240_ms": round(base, 3),
                "step_ms_over_skfmm": round(wall / steps * 1e3 / base, 3),
                "frame": f"{cfg.camera.width}x{cfg.camera.height}",
            }
        )
    )


if __name__ == "__main__":
    main()
