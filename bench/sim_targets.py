"""Issue 27's stop targets per set and policy from a ``bench/sim_matrix.py`` output: SR per seed, false
stops as a share of all subtasks, and budget exhaustions of subtasks that started near the goal.

python bench/sim_targets.py --matrix out/matrix --agents 1 [--sets bundled,ho] [--policies ucb,nf,vlm]

Counts come from each cell's ``subtasks.csv`` (``outcome``, ``start_distance_m``), as the metrics count
them: every subtask is in the denominator. A missing cell prints "-" for its seed and is left out of
the pooled counts (the row says how many subtasks it covers).
"""

from __future__ import annotations

import argparse
import csv
import sys
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.sim_matrix import SETS, cell_dir

NEAR_M = 3.0  # issue 27: "0 budget exhaustions among subtasks that start within 3 m of the goal"


@dataclass(frozen=True)
class Cell:
    subtasks: int
    successes: int
    false_stops: int
    near_exhausted: int


def read_cell(path: Path, near_m: float = NEAR_M) -> Cell | None:
    """One cell's counts, or None when it has not run (no ``subtasks.csv``)."""
    csv_path = path / "subtasks.csv"
    if not csv_path.is_file():
        return None
    with csv_path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    return Cell(
        len(rows),
        sum(r["outcome"] == "success" for r in rows),
        sum(r["outcome"] == "false_stop" for r in rows),
        sum(r["outcome"] == "budget_exhausted" and float(r["start_distance_m"]) < near_m for r in rows),
    )


def table(matrix: Path, agents: int, sets, policies, seeds, near_m: float = NEAR_M) -> list[str]:
    lines = [
        f"| set | policy | SR per seed | false stops (share of subtasks) | exhausted, start < {near_m:g} m |",
        "|---|---|---|---|---|",
    ]
    for name in sets:
        for policy in policies:
            cells = [read_cell(cell_dir(matrix, name, policy, agents, s), near_m) for s in seeds]
            ran = [c for c in cells if c is not None]
            if not ran:
                continue
            srs = " / ".join("-" if c is None else f"{c.successes / c.subtasks:.3f}" for c in cells)
            n, fs = sum(c.subtasks for c in ran), sum(c.false_stops for c in ran)
            near = sum(c.near_exhausted for c in ran)
            lines.append(f"| {name} | {policy} | {srs} | {fs}/{n} = {100 * fs / n:.1f} % | {near} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--matrix", type=Path, required=True, help="bench/sim_matrix.py's --out")
    ap.add_argument("--agents", type=int, default=1)
    ap.add_argument("--sets", default=",".join(SETS))
    ap.add_argument("--policies", default="ucb,nf,vlm")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--near-m", type=float, default=NEAR_M)
    a = ap.parse_args(argv)
    if not a.matrix.is_dir():
        print(f"sim_targets: {a.matrix}: no such matrix directory", file=sys.stderr)
        return 2
    try:
        seeds = [int(s) for s in a.seeds.split(",")]
    except ValueError:
        print(f"sim_targets: --seeds {a.seeds!r}: expected integers separated by commas", file=sys.stderr)
        return 2
    print("\n".join(table(a.matrix, a.agents, a.sets.split(","), a.policies.split(","), seeds, a.near_m)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
