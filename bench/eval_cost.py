"""Benchmark: what one whole evaluation costs: the standard comparison on a generated held-out set.

Generates a held-out set with ``python -m sim_harness generate`` (``--style``, default grid; seed
``--seed``, default 5100; ``--scenes`` x ``--episodes-per-scene``, at least ``--min-subtasks``
subtasks or it stops), then runs, as a user would (``python -m sim_harness run``, one agent, the
default sam3_like perception, the profile's step budget, ``--workers 2``):

- ``anygoal``: AnyGoal with the simulated VLM judging (``--vlm sim``);
- ``nearest_frontier``: the nearest-frontier baseline (``--policy nearest_frontier``, no VLM).

Reports each one's wall clock (process start to exit, worker start-up included), its CPU seconds (the
workers' included: what the run needs however busy the machine), rendered agent steps (each subtask's
steps + 1, as ``bench/sim.py`` counts them) and steps/s, subtask SR and SPL, the
generation's wall clock, and the load averages around it: a short table on stderr, one JSON line on
stdout. Target: each run on 100+ subtasks within 6 minutes on the 2-core machine, quiet.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim_harness.episodes import load_episodes  # noqa: E402

METHODS = {
    "anygoal": ["--vlm", "sim"],
    "nearest_frontier": ["--policy", "nearest_frontier"],
}
SPLIT = "heldout"


def _children_cpu_s() -> float:
    """CPU seconds of the finished children and theirs (a run's workers): a busy machine stretches
    the wall clock, far less the CPU a run needs."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _harness(*argv: str) -> tuple[float, float]:
    """``python -m sim_harness ARGV``: its wall clock and CPU seconds (its workers' included); its
    output is kept only if it fails."""
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])),
    }
    t0, c0 = time.perf_counter(), _children_cpu_s()
    proc = subprocess.run(
        [sys.executable, "-m", "sim_harness", *argv], cwd=ROOT, env=env, capture_output=True, text=True
    )
    wall, cpu = time.perf_counter() - t0, _children_cpu_s() - c0
    if proc.returncode not in (0, 1):  # 1: some episode failed, which the report shows
        raise RuntimeError(
            f"sim_harness {' '.join(argv[:1])} exited {proc.returncode}:\n{proc.stderr[-2000:]}"
        )
    return wall, cpu


def generate(data: Path, seed: int, scenes: int, per_scene: int, style: str) -> tuple[Path, int, float]:
    """The held-out set under ``data``: its episode file, its subtask count and the generation's wall."""
    wall, _ = _harness(
        "generate",
        *("--out", str(data), "--seed", str(seed), "--scenes", str(scenes)),
        *("--episodes-per-scene", str(per_scene), "--split", SPLIT, "--style", style),
    )
    episodes = data / "episodes" / SPLIT / f"{SPLIT}.json.gz"
    return episodes, sum(len(e.subtasks) for e in load_episodes(episodes)), wall


def evaluate(name: str, episodes: Path, scenes: Path, out: Path, workers: int, extra: list[str]) -> dict:
    """One method's run over the whole set: wall clock, steps, steps/s, SR and SPL."""
    argv = ["run", "--episodes", str(episodes), "--scenes", str(scenes), "--out", str(out)]
    wall, cpu = _harness(*argv, "--workers", str(workers), *METHODS[name], *extra)
    with (out / "subtasks.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    metrics = json.loads((out / "metrics.json").read_text())
    steps = sum(int(r["steps"]) + 1 for r in rows)
    return {
        "wall_s": round(wall, 1),
        "steps": steps,
        "steps_per_s": round(steps / wall, 1),
        "cpu_s": round(cpu, 1),
        "cpu_ms_per_step": round(cpu / steps * 1e3, 2),
        "subtasks": len(rows),
        "episodes": metrics["n_episodes"],
        "errored_episodes": metrics["n_errored_episodes"],
        "subtask_sr": metrics["subtask_sr"],
        "spl": metrics["spl"],
    }


def table(report: dict) -> str:
    lines = [
        f"{'method':<18}{'subtasks':>9}{'steps':>8}{'wall s':>8}{'cpu s':>8}{'steps/s':>9}{'SR':>7}{'SPL':>7}"
    ]
    for name, r in report["methods"].items():
        sr, spl = (f"{v:.3f}" if v is not None else "n/a" for v in (r["subtask_sr"], r["spl"]))
        lines.append(
            f"{name:<18}{r['subtasks']:>9}{r['steps']:>8}{r['wall_s']:>8.1f}{r['cpu_s']:>8.1f}"
            f"{r['steps_per_s']:>9.1f}{sr:>7}{spl:>7}"
        )
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seed", type=int, default=5100, help="generator seed of the held-out set")
    p.add_argument("--style", default="grid", help="generator style (sim_harness generate --style)")
    p.add_argument("--scenes", type=int, default=5)
    p.add_argument("--episodes-per-scene", type=int, default=3)
    p.add_argument("--min-subtasks", type=int, default=100)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--methods", default=",".join(METHODS), help="comma-separated, of: " + ", ".join(METHODS))
    p.add_argument("--out", default=None, help="keep the set and the results here (default: a temporary dir)")
    p.add_argument("--run-arg", action="append", default=[], help="one more sim_harness run argument")
    args = p.parse_args()
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.out) if args.out else Path(tmp)
        data = root / "data"
        episodes, n_subtasks, gen_wall = generate(
            data, args.seed, args.scenes, args.episodes_per_scene, args.style
        )
        if n_subtasks < args.min_subtasks:
            raise SystemExit(
                f"eval_cost: the set has {n_subtasks} subtasks, fewer than {args.min_subtasks}; "
                "raise --scenes or --episodes-per-scene"
            )
        methods = {
            name: evaluate(name, episodes, data / "scenes", root / name, args.workers, args.run_arg)
            for name in args.methods.split(",")
        }
    report = {
        "set": {
            "style": args.style,
            "seed": args.seed,
            "scenes": args.scenes,
            "episodes_per_scene": args.episodes_per_scene,
            "subtasks": n_subtasks,
            "generate_wall_s": round(gen_wall, 1),
        },
        "workers": args.workers,
        "methods": methods,
        "total_wall_s": round(sum(m["wall_s"] for m in methods.values()), 1),
        "cpu_cores": os.cpu_count(),
        "loadavg_before": [round(v, 2) for v in load_before],
        "loadavg_after": [round(v, 2) for v in os.getloadavg()],
    }
    print(table(report), file=sys.stderr)
    print(json.dumps(report))


if __name__ == "__main__":
    main()
