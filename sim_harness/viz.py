"""Top-down picture of an episode: the scene, every agent's trajectory, goal instances, stops, and
(when the log carries the team's maps) the team's fused map of the whole explored area beneath it.

Both panels share one world rectangle (the scene and everything explored, however far that went)
and one scale, so the map lines up with the scene above it. Long scenes are drawn at a smaller
scale so the picture stays under ``max_side_px``.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from edge.decision.shared_map import SharedMap

AGENT_BGR = [(200, 80, 20), (20, 140, 230), (160, 40, 160)]


def episode_picture(
    backend, log, path: Path, perception: str = "", px_per_m: float = 40.0, max_side_px: int = 3000
) -> None:
    """The scene, the agents' paths and stops, and (when the log carries the maps) the team's map;
    the title names the perception that produced the run."""
    scene = backend.scene
    maps = list(getattr(log, "maps", None) or [])
    shared = SharedMap.from_mappers(maps) if maps else None
    x0, y0, x1, y1 = scene.bounds
    if shared is not None and shared.bounds is not None:
        g = shared.grid
        r0, r1, c0, c1 = shared.bounds
        ex0, ey0 = g.lattice_to_world(r0, c0)
        ex1, ey1 = g.lattice_to_world(r1 - 1, c1 - 1)
        x0, y0, x1, y1 = min(x0, float(ex0)), min(y0, float(ey0)), max(x1, float(ex1)), max(y1, float(ey1))
    img, px = scene_panel(scene, (x0, y0, x1, y1), px_per_m, max_side_px)
    h, w = img.shape[:2]
    pad = 0.5
    goal_ids = {g.object_id for st in log.episode.subtasks for g in st.instances}
    for oid in goal_ids:
        obj = scene.by_id.get(oid)
        if obj is not None:
            cv2.circle(img, px(*obj.xy), 4, (0, 170, 0), -1)
    panels = [img]
    if shared is not None and shared.bounds is not None:
        panels.append(_map_panel(shared, (x0 - pad, y0 - pad, x1 + pad, y1 + pad), (w, h)))
    for panel in panels:
        _draw_runs(panel, log, px)
    sr = sum(o.success for o in log.outcomes)
    title = f"{scene.name} episode {log.episode.episode_id}: {sr}/{len(log.outcomes)} subtasks | {perception}"
    if len(panels) > 1:
        title += "  (below: the team's map of everything explored)"
    bar = title_bar(title, w)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.vstack([bar, *panels])):
        raise OSError(f"could not write {path}")


def scene_panel(scene, bounds, px_per_m: float = 40.0, max_side_px: int = 3000, pad: float = 0.5):
    """The scene's rooms, walls and objects over the world rectangle ``bounds`` (x0, y0, x1, y1)
    padded by ``pad``, north up; returns the image and the world -> pixel function."""
    x0, y0, x1, y1 = bounds
    px_per_m = min(px_per_m, max_side_px / max(x1 - x0 + 2 * pad, y1 - y0 + 2 * pad))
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
    return img, px


def title_bar(title: str, w: int) -> np.ndarray:
    """A white bar with ``title``, shrunk to fit ``w`` pixels."""
    bar = np.full((26, w, 3), 255, np.uint8)
    scale = min(0.5, 0.5 * (w - 12) / cv2.getTextSize(title, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)[0][0])
    cv2.putText(bar, title, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv2.LINE_AA)
    return bar


def _map_panel(shared: SharedMap, extent: tuple[float, float, float, float], size: tuple[int, int]):
    """The fused occupancy over the world rectangle ``extent``, resampled to ``size`` pixels:
    grey unknown, white free, black obstacle, red goal candidates."""
    ex0, ey0, ex1, ey1 = extent
    r0, c0 = (int(v) for v in shared.grid.world_to_lattice(ex0, ey0))
    r1, c1 = (int(v) for v in shared.grid.world_to_lattice(ex1, ey1))
    crop = shared.crop((r0, r1 + 1, c0, c1 + 1))
    occ = np.full((*crop.grid.shape, 3), 150, np.uint8)
    occ[crop.free] = (255, 255, 255)
    occ[crop.obstacle] = (0, 0, 0)
    occ[crop.goal_candidates] = (0, 0, 230)
    return cv2.resize(np.ascontiguousarray(occ[::-1]), size, interpolation=cv2.INTER_NEAREST)


def _draw_runs(img: np.ndarray, log, px) -> None:
    for i, trail in enumerate(log.paths):
        pts = np.array([px(x, y) for x, y in trail], np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], False, AGENT_BGR[i % len(AGENT_BGR)], 2)
        cv2.circle(img, tuple(pts[0, 0]), 5, AGENT_BGR[i % len(AGENT_BGR)], -1)
    for x, y, ok, k in log.stops:
        c = px(x, y)
        colour = (0, 160, 0) if ok else (0, 0, 220)
        cv2.drawMarker(img, c, colour, cv2.MARKER_TILTED_CROSS, 14, 3)
        cv2.putText(img, str(k), (c[0] + 6, c[1] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)
