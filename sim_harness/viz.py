"""Top-down picture of an episode: the scene, every agent's trajectory, goal instances, stops."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

AGENT_BGR = [(200, 80, 20), (20, 140, 230), (160, 40, 160)]


def episode_picture(backend, log, path: Path, perception: str = "", px_per_m: float = 40.0) -> None:
    scene = backend.scene
    x0, y0, x1, y1 = scene.bounds
    pad = 0.5
    w = int((x1 - x0 + 2 * pad) * px_per_m)
    h = int((y1 - y0 + 2 * pad) * px_per_m)

    def px(x, y):  # north up: +y is up in the picture
        return int((x - x0 + pad) * px_per_m), int((y1 + pad - y) * px_per_m)

    img = np.full((h, w, 3), 255, np.uint8)
    for r in scene.rooms:
        cv2.fillPoly(img, [np.array([px(*p) for p in r.polygon], np.int32)], (236, 236, 236))
    for prism in scene.prisms:
        c, s = math.cos(prism.yaw), math.sin(prism.yaw)
        corners = [
            (prism.cx + c * a - s * b, prism.cy + s * a + c * b)
            for a, b in (
                (-prism.hx, -prism.hy),
                (prism.hx, -prism.hy),
                (prism.hx, prism.hy),
                (-prism.hx, prism.hy),
            )
        ]
        colour = (40, 40, 40) if prism.id == 0 else tuple(int(v) for v in prism.color[::-1])
        cv2.fillPoly(img, [np.array([px(*p) for p in corners], np.int32)], colour)
    goal_ids = {g.object_id for st in log.episode.subtasks for g in st.instances if st.modality != "object"}
    goal_ids |= {g.object_id for st in log.episode.subtasks if st.modality == "object" for g in st.instances}
    for oid in goal_ids:
        obj = scene.by_id.get(oid)
        if obj is not None:
            cv2.circle(img, px(*obj.xy), 4, (0, 170, 0), -1)
    for i, trail in enumerate(log.paths):
        pts = np.array([px(x, y) for x, y in trail], np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], False, AGENT_BGR[i % len(AGENT_BGR)], 2)
        cv2.circle(img, tuple(pts[0, 0]), 5, AGENT_BGR[i % len(AGENT_BGR)], -1)
    for x, y, ok, k in log.stops:
        c = px(x, y)
        colour = (0, 160, 0) if ok else (0, 0, 220)
        cv2.drawMarker(img, c, colour, cv2.MARKER_TILTED_CROSS, 14, 3)
        cv2.putText(img, str(k), (c[0] + 6, c[1] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)
    sr = sum(o.success for o in log.outcomes)
    title = f"{scene.name} episode {log.episode.episode_id}: {sr}/{len(log.outcomes)} subtasks | {perception}"
    bar = np.full((26, w, 3), 255, np.uint8)
    scale = min(0.5, 0.5 * (w - 12) / cv2.getTextSize(title, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)[0][0])
    cv2.putText(bar, title, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv2.LINE_AA)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.vstack([bar, img])):
        raise OSError(f"could not write {path}")
