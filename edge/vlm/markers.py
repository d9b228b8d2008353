"""Frontier markers A-D on the egocentric image and on a top-down map; deterministic drawing."""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from edge.decision.judge import JudgeRequest
from edge.geometry.transforms import Pose2D, camera_world_pose
from edge.mapping.value_map import ucb
from edge.vlm.prompts import as_written

LETTERS = "ABCD"
FONT = cv2.FONT_HERSHEY_SIMPLEX


def pick_marked(request: JudgeRequest, beta: float = 1.7, k: int = 4, by: str = "ucb") -> list[int]:
    """Up to four frontiers to letter: the highest UCB on the value map (``by="ucb"``, the paper's
    salient frontiers) or the nearest by geodesic distance (``"nearest"``); ties: lower index."""
    if by == "nearest":
        key = [f.distance_cells for f in request.frontiers]
    elif by == "ucb":
        fr = request.frontiers
        key = list(-ucb([f.mu for f in fr], np.maximum([f.var for f in fr], 0.0), beta))
    else:
        raise ValueError(f"pick_marked: by must be 'ucb' or 'nearest', got {by!r}")
    order = sorted(range(len(key)), key=lambda i: (key[i], i))
    return sorted(order[:k])


def facing(pose: Pose2D, points: Sequence[tuple[float, float]]) -> int | None:
    """Index of the point whose bearing from the robot is nearest its heading: the frontier "in
    this direction" that the is-worth gate judges from the egocentric view (ties: lower index)."""
    best, best_off = None, math.inf
    for i, (x, y) in enumerate(points):
        off = abs(math.remainder(math.atan2(y - pose.y, x - pose.x) - pose.yaw, math.tau))
        if off < best_off - 1e-12:
            best, best_off = i, off
    return best


def judged_frontier(pose: Pose2D, points: Sequence[tuple[float, float]], marked: Sequence[int]) -> int | None:
    """The frontier (index into ``points``) the is-worth gate judged: among the marked ones, the one
    nearest the heading, computed from the pose and positions as the prompt states them."""
    if not marked:
        return None
    w_pose, w_xy = as_written(pose, [points[m] for m in marked])
    return marked[facing(w_pose, w_xy)]


def project(request: JudgeRequest, x: float, y: float, z: float = 0.3) -> tuple[int, int] | None:
    """Pixel of a map-frame point in the agent's camera, or None when behind or off-screen."""
    if request.camera is None:
        return None
    intr, mount = request.camera
    cx, cy, yaw = camera_world_pose(request.pose, mount)
    c, s = math.cos(yaw), math.sin(yaw)
    bx, by = c * (x - cx) + s * (y - cy), -s * (x - cx) + c * (y - cy)
    body = np.array([bx, by, z - mount.height_m])
    optical = mount.rotation().T @ body
    if optical[2] <= 0.1:
        return None
    u = intr.cx + intr.fx * optical[0] / optical[2]
    v = intr.cy + intr.fy * optical[1] / optical[2]
    if 0 <= u < intr.width and 0 <= v < intr.height:
        return round(u), round(v)
    return None


def _label(img: np.ndarray, letter: str, uv: tuple[int, int], scale: float) -> None:
    r = max(6, int(10 * scale))
    cv2.circle(img, uv, r, (0, 0, 0), -1)
    cv2.circle(img, uv, r, (255, 255, 255), max(1, int(2 * scale)))
    size, _ = cv2.getTextSize(letter, FONT, 0.5 * scale, max(1, int(scale)))
    cv2.putText(
        img,
        letter,
        (uv[0] - size[0] // 2, uv[1] + size[1] // 2),
        FONT,
        0.5 * scale,
        (255, 255, 255),
        max(1, int(scale)),
        cv2.LINE_AA,
    )


def egocentric(request: JudgeRequest, marked: list[int]) -> tuple[np.ndarray | None, list[int]]:
    """The RGB view with the markers that project into it; returns the indices drawn."""
    if request.rgb is None:
        return None, []
    img = np.ascontiguousarray(request.rgb[..., ::-1]).copy()  # BGR for OpenCV, converted back below
    scale = max(1.0, img.shape[1] / 360)
    drawn = []
    for letter, i in zip(LETTERS, marked, strict=False):
        uv = project(request, *request.frontier_xy[i])
        if uv is not None:
            _label(img, letter, uv, scale)
            drawn.append(i)
    return img[..., ::-1].copy(), drawn


def top_down(request: JudgeRequest, marked: list[int], window_m: float = 10.0, size: int = 384) -> np.ndarray:
    """A north-up crop of the occupancy map around the robot with every marker and the robot."""
    img = np.full((size, size, 3), 200, np.uint8)
    if request.occupancy is None or request.grid is None:
        return img
    g = request.grid
    half = int(window_m / 2 / g.resolution)
    r0, c0 = (int(v) for v in g.world_to_cell(request.pose.x, request.pose.y))
    occ = np.full((2 * half, 2 * half), -1, np.int8)
    rs, cs = (
        slice(max(0, r0 - half), min(g.rows, r0 + half)),
        slice(max(0, c0 - half), min(g.cols, c0 + half)),
    )
    occ[rs.start - (r0 - half) : rs.stop - (r0 - half), cs.start - (c0 - half) : cs.stop - (c0 - half)] = (
        request.occupancy[rs, cs]
    )
    colours = np.array([[128, 128, 128], [255, 255, 255], [0, 0, 0]], np.uint8)  # unknown, free, obstacle
    crop = colours[occ.astype(np.int64) + 1][::-1]
    img = cv2.resize(np.ascontiguousarray(crop), (size, size), interpolation=cv2.INTER_NEAREST)
    k = size / (2 * half)

    def px(x, y):
        r, c = g.world_to_cell(x, y)
        return int((int(c) - (c0 - half) + 0.5) * k), int((2 * half - (int(r) - (r0 - half)) - 0.5) * k)

    for letter, i in zip(LETTERS, marked, strict=False):
        _label(img, letter, px(*request.frontier_xy[i]), 1.0)
    tip = (
        request.pose.x + 0.5 * math.cos(request.pose.yaw),
        request.pose.y + 0.5 * math.sin(request.pose.yaw),
    )
    cv2.arrowedLine(img, px(request.pose.x, request.pose.y), px(*tip), (0, 0, 255), 2, tipLength=0.4)
    return img[..., ::-1].copy()  # RGB like the camera image
