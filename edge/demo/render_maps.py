"""Top-down pictures of an agent's maps (north up: grid rows are flipped so +y points up).

The maps have no fixed window, so every picture covers the explored bounding box (plus a small
margin): however far the robot went, the whole explored area is in it.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from edge.demo.boxworld import Box
from edge.geometry.grid import GridSpec
from edge.geometry.transforms import Pose2D
from edge.mapping.mapper import MapWindow, TiledLayers
from edge.mapping.tiles import grow, union


def _colour(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    norm = np.clip((values - lo) / max(hi - lo, 1e-9), 0.0, 1.0)
    return cv2.applyColorMap((norm * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)


def _panel(img: np.ndarray, title: str, scale: float) -> np.ndarray:
    img = cv2.resize(
        np.ascontiguousarray(img[::-1]), None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST
    )
    bar = np.full((28, img.shape[1], 3), 255, dtype=np.uint8)
    cv2.putText(bar, title, (6, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([bar, img])


def explored_window(maps: TiledLayers, poses: list[Pose2D] = (), margin_cells: int = 10) -> MapWindow | None:
    """Every layer over the explored bounding box (and the poses), or None before any update."""
    rect = maps.bounds
    g = maps.geometry.lattice
    for p in poses:
        r, c = (int(v) for v in g.world_to_lattice(p.x, p.y))
        rect = union(rect, (r, r + 1, c, c + 1))
    return None if rect is None else maps.window(grow(rect, margin_cells))


def occupancy_image(
    win: MapWindow,
    occupied_threshold: float,
    candidate_threshold: float,
    poses: list[Pose2D] = (),
    goal_boxes: list[Box] = (),
) -> np.ndarray:
    """Grey unknown, white free, black obstacle, red goal candidates, green true goal, blue path
    (row 0 at the bottom of the window: flip before showing)."""
    g: GridSpec = win.grid
    img = np.full((*g.shape, 3), 128, dtype=np.uint8)
    obstacle = win.explored & (win.logodds >= occupied_threshold)
    img[win.explored & ~obstacle] = (255, 255, 255)
    img[obstacle] = (0, 0, 0)
    img[win.evidence >= candidate_threshold] = (0, 0, 255)
    for b in goal_boxes:
        (r0, r1), (c0, c1) = g.world_to_cell([b.xmin, b.xmax], [b.ymin, b.ymax])
        cv2.rectangle(img, (int(c0), int(r0)), (int(c1), int(r1)), (0, 160, 0), 1)
    if poses:
        rows, cols = g.world_to_cell([p.x for p in poses], [p.y for p in poses])
        pts = np.stack([cols, rows], axis=1).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], False, (255, 0, 0), 1)
    return img


def render_maps(mapper, poses: list[Pose2D], path: Path, goal_boxes: list[Box] = ()) -> None:
    win = explored_window(mapper, poses)
    if win is None:
        raise ValueError("nothing has been mapped yet: no picture to render")
    scale = max(1.0, 720 / max(win.grid.rows, win.grid.cols))
    cfg = mapper.cfg
    occ = occupancy_image(
        win, cfg.occupancy.occupied_threshold, cfg.projector.map_threshold, poses, list(goal_boxes)
    )
    panels = [
        _panel(occ, "occupancy, path (blue), goal (red/green)", scale),
        _panel(_colour(win.mu, 0.0, 1.0), "BVM mean mu (0..1)", scale),
        _panel(_colour(win.var, 0.0, mapper.cfg.bvm.var0), "BVM variance (0..var0)", scale),
        _panel(_colour(win.evidence, 0.0, 1.0), "goal evidence (0..1)", scale),
    ]
    picture = np.vstack([np.hstack(panels[:2]), np.hstack(panels[2:])])
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), picture):
        raise OSError(f"could not write {path}")
