"""Run the results matrix: every (set, policy, seed, team size) cell of bench/RESULTS.md's tables as
one harness run, resumable, into ``OUT/SET/POLICY_nN_sS``.

python bench/sim_matrix.py --sets bundled,ho,hoc,office_ho,offroom_ho --policies ucb,vlm,nf \
    --seeds 0,1,2 --agents 1 --workers 2 --out out/matrix

Sets other than ``bundled`` come from ``bench/make_sets.sh`` (``--sets-dir``, default out/sets). Policies:
``ucb`` AnyGoal with no judge, ``vlm`` AnyGoal with the modest SIMULATED VLM (its seed follows the run
seed), ``nf`` nearest-frontier. A cell whose ``metrics.json`` already covers every episode is skipped, a
cut-short one is resumed (``--resume``), so a killed matrix loses nothing finished. Prints one line per
cell with its wall clock; ``bench/sim_table.py`` turns the directories into tables with intervals.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
POLICIES = {
    "ucb": [],
    "vlm": ["--vlm", "sim:seed={seed}"],
    "nf": ["--policy", "nearest_frontier"],
}
SETS = ("bundled", "ho", "hoc", "office_ho", "offroom_ho")


def cell_dir(out: Path, name: str, policy: str, agents: int | str, seed: int | str) -> Path:
    """Where one cell's run lives: ``OUT/SET/POLICY_nN_sS`` (bench/sim_targets.py reads the same)."""
    return out / name / f"{policy}_n{agents}_s{seed}"


def set_args(name: str, sets_dir: Path) -> list[str]:
    if name == "bundled":
        return []
    d = sets_dir / name
    episodes = d / "episodes" / "bundled" / "bundled.json.gz"
    if not episodes.exists():
        raise SystemExit(f"sim_matrix: set {name!r} not found at {d} (make it with bash bench/make_sets.sh)")
    return ["--episodes", str(episodes), "--scenes", str(d / "scenes")]


def done(out: Path) -> bool:
    """The run ended by itself (exit 0, or 1 with errored episodes recorded), not cut short."""
    return (out / "matrix.done").exists()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", default=",".join(SETS))
    ap.add_argument("--policies", default="ucb,vlm,nf")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--agents", default="1")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sets-dir", type=Path, default=ROOT / "out" / "sets")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "matrix")
    ap.add_argument("--profile", default=None, help="a profile for every cell (default: sim_goat)")
    ap.add_argument("extra", nargs="*", help="further `sim_harness run` options, after --")
    a = ap.parse_args(argv)
    cells = [
        (s, p, int(seed), int(n))
        for s in a.sets.split(",")
        for n in a.agents.split(",")
        for seed in a.seeds.split(",")
        for p in a.policies.split(",")
    ]
    for name, policy, seed, n in cells:
        if policy not in POLICIES:
            raise SystemExit(f"sim_matrix: unknown policy {policy!r}; choose from {', '.join(POLICIES)}")
        out = cell_dir(a.out, name, policy, n, seed)
        if done(out):
            print(f"{name} {policy} N={n} seed {seed}: done before ({out})", flush=True)
            continue
        cmd = [sys.executable, "-m", "sim_harness", "run", *set_args(name, a.sets_dir)]
        cmd += [arg.format(seed=seed) for arg in POLICIES[policy]]
        cmd += ["--seed", str(seed), "--agents", str(n), "--workers", str(a.workers)]
        cmd += ["--profile", a.profile] if a.profile else []
        cmd += ["--resume", str(out)] if (out / "run.json").exists() else ["--out", str(out)]
        cmd += a.extra
        t0 = time.monotonic()
        rc = subprocess.run(cmd, cwd=ROOT, stdout=subprocess.DEVNULL).returncode
        wall = time.monotonic() - t0
        metrics = out / "metrics.json"
        sr = json.loads(metrics.read_text()).get("subtask_sr") if metrics.exists() else None
        if rc in (0, 1) and metrics.exists():
            (out / "matrix.done").write_text(f"rc {rc}, {wall:.1f} s\n")
        print(f"{name} {policy} N={n} seed {seed}: rc {rc}, SR {sr}, {wall:.0f} s ({out})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
