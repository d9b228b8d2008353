"""Benchmark: how many frontier decisions get the judge's answer in time, with the SIMULATED VLM at
the paper's per-stage latencies (caption 0.94 s, gate 0.14, frontier 0.18, select 0.24 median) and
a decision budget of 0.35 s (the go1 profile's) against a budget that waits for every answer.

Runs the harness on the first bundled episodes (sim_goat, the default simulated perception) once
per budget and prints one JSON line per budget: the answered share, the statuses of the unanswered
ones, what became of late answers (``--late apply``), subtask SR and wall time. Real HTTP on
127.0.0.1 and real client threads. By default the simulated VLM runs on the simulated clock
(``clock=sim``: answers at once, budgets on observation stamps, reproducible); ``--vlm
latency=paper,clock=wall`` sleeps the latencies and puts the deadlines on the wall clock, so the
numbers then include the client's own overhead and this machine's scheduling.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

from edge.config.loader import load_profile
from sim_harness.backend import BuiltinBackend
from sim_harness.episodes import load_episodes
from sim_harness.paths import BUNDLED_EPISODES, BUNDLED_SCENES
from sim_harness.runner import RunOptions
from sim_harness.serial import run
from sim_harness.sim_vlm import SimVLM, SimVLMParams


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--max-steps", type=int, default=100, help="per subtask")
    parser.add_argument("--budgets", default="0.35,30", help="decision budgets in seconds")
    parser.add_argument("--vlm", default="latency=paper", help="simulated VLM parameters")
    parser.add_argument("--late", default="drop", choices=("drop", "apply"), help="vlm.late_answers")
    args = parser.parse_args()
    episodes = load_episodes(BUNDLED_EPISODES)[: args.episodes]
    go1 = load_profile("go1")
    for budget in (float(b) for b in args.budgets.split(",")):
        with SimVLM(SimVLMParams.parse(args.vlm)) as vlm, tempfile.TemporaryDirectory() as tmp:
            cfg = vlm.configure(load_profile("sim_goat"))
            cfg = dataclasses.replace(
                cfg,
                vlm=dataclasses.replace(
                    cfg.vlm, decision_budget_s=budget, timeout_s=go1.vlm.timeout_s, late_answers=args.late
                ),
            )
            backend = BuiltinBackend(cfg, str(BUNDLED_SCENES))
            t0 = time.perf_counter()
            m = run(
                episodes,
                backend,
                cfg,
                RunOptions(max_steps=args.max_steps),
                Path(tmp),
                pictures=False,
                vlm=vlm,
            )
            wall = time.perf_counter() - t0
        d = m["vlm_decisions"]
        print(
            json.dumps(
                {
                    "vlm": m["run"]["vlm"],
                    "decision_budget_s": budget,
                    "decisions": d["asked_judge"],
                    "answered_share": None if d["answered_share"] is None else round(d["answered_share"], 3),
                    "status": d["status"],
                    "late": d["late"],
                    "wait_s_median": None if d["wait_s"] is None else round(d["wait_s"]["median"], 3),
                    "subtask_sr": round(m["subtask_sr"], 3),
                    "wall_s": round(wall, 1),
                }
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
