"""Markdown tables for bench/RESULTS.md from harness result directories, with 95 % bootstrap intervals.

python bench/sim_table.py out/sim_a out/sim_b ...          # one detailed row per directory (metrics.json)
python bench/sim_table.py --row NF=out/nf_s0,out/nf_s1:held_out --row AG=out/ag_s0,out/ag_s1:held_out \\
    --diff AG,NF                                           # rows pooled over seeds, and AG - NF

Intervals come from ``subtasks.csv`` and count every subtask in the denominator (unreachable and
unmeasured ones are failures), resampling whole episodes (``bench/_bootstrap.py``). ``--row`` names the
row, its seeds' directories and whether the episodes were a ``tuning`` set (used for any choice) or
``held_out``: a reader must be able to tell a fitted number from a test.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._bootstrap import RESAMPLES, SEED, Episode, Seed, difference_intervals, row_intervals

SETS = {"tuning": "tuning", "held_out": "held out"}


def _f(v, nd=3) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def _vlm(run: dict) -> str:
    """none, or the simulated VLM's gate accuracy / top-1 choice share (and the gate when it is off)."""
    p = run.get("vlm_params")
    if not p:
        return "none" if str(run.get("vlm", "none")).startswith("none") else "remote"
    gate = ", gate off" if run.get("gate_threshold") == 0 else ""
    return f"sim {p['gate_accuracy']:.2f}/{p['choice_top1']:.2f}{gate}"


def read_seed(path: Path) -> Seed:
    """The episodes of one run directory's ``subtasks.csv``, every row counted; an SPL that could not
    be measured (null, NaN) is 0, as the subtask is a failure. A success is what the metrics count:
    outcome ``success`` (a STOP by the goal whose start or end was unreachable is ``unreachable``)."""
    csv_path = path / "subtasks.csv"
    if not csv_path.is_file():
        raise ValueError(f"{path}: no subtasks.csv")
    episodes: dict[tuple[str, str], list[tuple[float, float]]] = {}
    with csv_path.open(newline="") as f:
        for r in csv.DictReader(f):
            outcome = r.get("outcome")
            success = outcome == "success" if outcome else r["success"] == "True"
            spl = float(r["spl"]) if r.get("spl") not in (None, "") else 0.0
            spl = spl if success and math.isfinite(spl) else 0.0
            episodes.setdefault((r["scene_id"], r["episode_id"]), []).append((float(success), spl))
    if not episodes:
        raise ValueError(f"{csv_path}: no subtasks")
    return [
        Episode(k, len(v), sum(s for s, _ in v), sum(p for _, p in v)) for k, v in sorted(episodes.items())
    ]


def row(path: Path, resamples: int = RESAMPLES, seed: int = SEED) -> str:
    m = json.loads((path / "metrics.json").read_text())
    r = m["run"]
    fs = m.get("false_stops", {})
    pm = m["per_modality"]
    kinds = "/".join(str(fs.get(k, 0)) for k in ("wrong_instance", "near_miss", "other_object", "no_object"))
    ci = row_intervals([read_seed(path)], resamples, seed)
    cells = [
        r["perception"]["preset"] if "preset" in r["perception"] else r["perception"]["name"],
        _vlm(r),
        r["policy"],
        str(r["agents"]),
        f"{m['n_measured']}/{m['n_subtasks']}",
        _f(m["subtask_sr"]),
        _f(m["spl"]),
        _f(m["soft_spl"]),
        _f(m["dtg_at_stop"], 2),
        _f(m["dtg_at_end"], 2),
        _f(m["episode_sr"]),
        _f(pm["object"]),
        _f(pm["image"]),
        _f(pm["description"]),
        f"{m['false_stop_share']:.2f} / {m['budget_exhausted_share']:.2f}",
        kinds,
        str(fs.get("with_peer_at_goal", 0)),
        str(m["n_unreachable"]),
        str(ci["sr"]),
        str(ci["spl"]),
    ]
    return "| " + " | ".join(cells) + " |"


HEADER = (
    "| perception | VLM (gate acc./top-1) | policy | N | measured/all | subtask SR | SPL | SoftSPL "
    "| DTG at STOP (m) | DTG at end (m) | episode SR | object | image | description "
    "| false stop / budget (share of failures) "
    "| false stops: wrong instance/near miss/other object/nothing | FS with peer at goal | unreachable "
    "| SR, all subtasks [95 % CI] | SPL, all subtasks [95 % CI] |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
)


@dataclass(frozen=True)
class RowSpec:
    name: str
    dirs: tuple[Path, ...]
    split: str  # a key of SETS


def parse_row(text: str) -> RowSpec:
    """``NAME=DIR[,DIR...]:tuning|held_out`` (one DIR per seed)."""
    name, eq, rest = text.partition("=")
    dirs, colon, split = rest.rpartition(":")
    if not eq or not colon or not name.strip() or not dirs.strip():
        raise ValueError(f"--row {text!r}: expected NAME=DIR[,DIR...]:tuning or :held_out")
    if split not in SETS:
        raise ValueError(f"--row {text!r}: the set must be tuning or held_out, not {split!r}")
    if any(c in name for c in ",:"):
        raise ValueError(f"--row {text!r}: a row name has no ',' or ':'")
    return RowSpec(name.strip(), tuple(Path(d) for d in dirs.split(",") if d), split)


def summary_table(specs: list[RowSpec], diffs: list[tuple[str, str]], resamples: int, seed: int) -> str:
    rows = {s.name: [read_seed(d) for d in s.dirs] for s in specs}
    out = [
        "| row | set | seeds | episodes | subtasks | subtask SR [95 % CI] | SPL [95 % CI] |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in specs:
        seeds = rows[s.name]
        ci = row_intervals(seeds, resamples, seed)
        n_eps = sum(len(x) for x in seeds)
        n_sub = sum(e.n for x in seeds for e in x)
        out.append(
            f"| {s.name} | {SETS[s.split]} | {len(seeds)} | {n_eps} | {n_sub} | {ci['sr']} | {ci['spl']} |"
        )
    if diffs:
        out += ["", "| difference | bootstrap | subtask SR [95 % CI] | SPL [95 % CI] |", "|---|---|---|---|"]
        for a, b in diffs:
            ci, paired = difference_intervals(rows[a], rows[b], resamples, seed)
            kind = "paired (same episodes)" if paired else "unpaired"
            out.append(f"| {a} − {b} | {kind} | {ci['sr']} | {ci['spl']} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dirs", nargs="*", type=Path, help="result directories: one detailed row each")
    ap.add_argument("--row", action="append", default=[], help="NAME=DIR[,DIR...]:tuning|held_out")
    ap.add_argument(
        "--diff", action="append", default=[], help="A,B: the difference A - B of two --row names"
    )
    ap.add_argument("--resamples", type=int, default=RESAMPLES, help=f"bootstrap resamples ({RESAMPLES})")
    ap.add_argument("--seed", type=int, default=SEED, help=f"bootstrap generator seed ({SEED})")
    args = ap.parse_args(argv)
    try:
        specs = [parse_row(t) for t in args.row]
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise ValueError(
                f"--row names repeat: {', '.join(sorted(n for n in set(names) if names.count(n) > 1))}"
            )
        diffs = []
        for t in args.diff:
            a, comma, b = t.partition(",")
            if not comma or a not in names or b not in names:
                raise ValueError(
                    f"--diff {t!r}: expected A,B, two --row names ({', '.join(names) or 'none given'})"
                )
            diffs.append((a, b))
        if args.resamples < 1:
            raise ValueError("--resamples must be at least 1")
        if not args.dirs and not specs:
            raise ValueError("give result directories or --row")
        blocks = []
        if args.dirs:
            blocks.append("\n".join([HEADER] + [row(d, args.resamples, args.seed) for d in args.dirs]))
        if specs:
            blocks.append(summary_table(specs, diffs, args.resamples, args.seed))
    except (ValueError, OSError, KeyError) as exc:
        print(f"sim_table: {exc}", file=sys.stderr)
        return 2
    print("\n\n".join(blocks))
    return 0


if __name__ == "__main__":
    sys.exit(main())
