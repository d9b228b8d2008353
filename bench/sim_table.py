"""Markdown table rows for bench/RESULTS.md from harness result directories (their metrics.json).

python bench/sim_table.py out/sim_a out/sim_b ...
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def _f(v, nd=3) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def _vlm(run: dict) -> str:
    """none, or the simulated VLM's gate accuracy / top-1 choice share (and the gate when it is off)."""
    p = run.get("vlm_params")
    if not p:
        return "none" if str(run.get("vlm", "none")).startswith("none") else "remote"
    gate = ", gate off" if run.get("gate_threshold") == 0 else ""
    return f"sim {p['gate_accuracy']:.2f}/{p['choice_top1']:.2f}{gate}"


def row(path: Path) -> str:
    m = json.loads((path / "metrics.json").read_text())
    r = m["run"]
    fs = m.get("false_stops", {})
    pm = m["per_modality"]
    kinds = "/".join(str(fs.get(k, 0)) for k in ("wrong_instance", "near_miss", "other_object", "no_object"))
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
    ]
    return "| " + " | ".join(cells) + " |"


HEADER = (
    "| perception | VLM (gate acc./top-1) | policy | N | measured/all | subtask SR | SPL | SoftSPL "
    "| DTG at STOP (m) | DTG at end (m) | episode SR | object | image | description "
    "| false stop / budget (share of failures) "
    "| false stops: wrong instance/near miss/other object/nothing | FS with peer at goal | unreachable |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
)

if __name__ == "__main__":
    print(HEADER)
    for arg in sys.argv[1:]:
        print(row(Path(arg)))
