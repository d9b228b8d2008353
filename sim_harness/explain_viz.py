"""One top-down picture per failed subtask (``explain --out``), on ``viz.scene_panel``'s scene.

Drawn: each agent's trajectory in the subtask (from ``funnel.jsonl``), the goal instances (green
rings), the look-alikes of the goal's category (orange dots), where the robot stood when the goal
first came into view (a green star, with a line to the goal), the STOP proposals the runtime made
(blue: allowed, grey: refused by DistGate), the stop confirmations the judge refused (orange
crosses) and the final false stop (a red cross).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from sim_harness.explain import Failure
from sim_harness.explain_report import STAGE_TEXT, first_seen_xy, title
from sim_harness.viz import AGENT_BGR, scene_panel, title_bar

LEGEND = (
    "green ring: goal; orange dot: look-alike; green star: where the goal was first seen",
    "diamond: STOP (blue allowed, grey DistGate refused); orange x: judge refused; red x: false stop",
)
GREEN, ORANGE, RED, BLUE, GREY = (0, 160, 0), (0, 140, 255), (0, 0, 220), (200, 120, 0), (140, 140, 140)


def failure_picture(scene, f: Failure, path: Path, px_per_m: float = 40.0) -> None:
    """Write the picture of failure ``f`` in ``scene`` (a ``sim_harness.scene.Scene``) to ``path``."""
    img, px = scene_panel(scene, scene.bounds, px_per_m)
    category = f.outcome.category.strip().lower()
    goal_ids = {int(g[0]) for g in (f.funnel or {}).get("instances", [])}
    for obj in scene.objects:
        if obj.category.strip().lower() == category and obj.id not in goal_ids:
            cv2.circle(img, px(*obj.xy), 5, ORANGE, -1)
    for oid in goal_ids:
        obj = scene.by_id.get(oid)
        if obj is not None:
            cv2.circle(img, px(*obj.xy), 9, GREEN, 3)
    for i, a in enumerate(f.agents):
        trail = [(x, y) for _, x, y in a.get("path", []) if x is not None]
        if trail:
            pts = np.array([px(x, y) for x, y in trail], np.int32).reshape(-1, 1, 2)
            cv2.polylines(img, [pts], False, AGENT_BGR[i % len(AGENT_BGR)], 2)
            cv2.circle(img, tuple(int(v) for v in pts[0, 0]), 5, AGENT_BGR[i % len(AGENT_BGR)], -1)
    seen = first_seen_xy(f)
    if seen is not None:
        first = f.in_view()[0][1]
        oid = first[5] if len(first) > 5 else None  # the instance seen (older logs: the nearest)
        target = scene.by_id[oid].xy if oid in scene.by_id else _nearest_goal(scene, goal_ids, seen)
        if target is not None:
            cv2.line(img, px(*seen), px(*target), GREEN, 1, cv2.LINE_AA)
        cv2.drawMarker(img, px(*seen), GREEN, cv2.MARKER_STAR, 16, 2)
    for _, s in f.stops():
        if s.get("xy") is not None:
            cv2.drawMarker(img, px(*s["xy"]), BLUE if s.get("allowed") else GREY, cv2.MARKER_DIAMOND, 10, 2)
    for c in f.confirms:
        if c.get("outcome") == "refused" and c.get("xy") is not None:
            cv2.drawMarker(img, px(*c["xy"]), ORANGE, cv2.MARKER_TILTED_CROSS, 14, 3)
    end = (f.funnel or {}).get("end") or {}
    if f.outcome.stopped and end.get("xy") is not None:
        cv2.drawMarker(img, px(*end["xy"]), RED, cv2.MARKER_TILTED_CROSS, 18, 3)
    bar = title_bar(f"{title(f)}: {STAGE_TEXT[f.stage]}; {f.ending}", img.shape[1])
    legend = [title_bar(line, img.shape[1]) for line in LEGEND]
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.vstack([bar, img, *legend])):
        raise OSError(f"could not write {path}")


def _nearest_goal(scene, goal_ids: set[int], xy: tuple[float, float]) -> tuple[float, float] | None:
    objs = [scene.by_id[o] for o in goal_ids if o in scene.by_id]
    if not objs:
        return None
    best = min(objs, key=lambda o: (o.xy[0] - xy[0]) ** 2 + (o.xy[1] - xy[1]) ** 2)
    return best.xy
