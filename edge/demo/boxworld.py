"""An exact ray caster for worlds of axis-aligned boxes on a floor: synthetic depth with known truth.

Used by the mapping demo and by tests that check the maps against analytic geometry. Depth is
the optical-frame z of the first hit (RealSense/Habitat convention); rays that hit nothing
within ``max_range`` return 0 (no return), as a depth camera does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import CameraMount, Pose2D, camera_world_pose, pixel_rays


@dataclass(frozen=True)
class Box:
    """Axis-aligned box in the map frame (metres); ``id`` > 0 is its instance id."""

    xmin: float
    ymin: float
    zmin: float
    xmax: float
    ymax: float
    zmax: float
    id: int = 0
    label: str = ""


def render(
    boxes: list[Box],
    intr: Intrinsics,
    mount: CameraMount,
    pose: Pose2D,
    max_range: float = 10.0,
    floor: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """(depth float32 HxW in metres, instance ids int32 HxW; 0 = floor or nothing)."""
    rays = pixel_rays(intr).reshape(-1, 3)  # optical, z = 1
    dirs_base = rays @ mount.rotation().T
    c, s = np.cos(pose.yaw), np.sin(pose.yaw)
    d = np.empty_like(dirs_base)
    d[:, 0] = c * dirs_base[:, 0] - s * dirs_base[:, 1]
    d[:, 1] = s * dirs_base[:, 0] + c * dirs_base[:, 1]
    d[:, 2] = dirs_base[:, 2]
    cx, cy, _ = camera_world_pose(pose, mount)
    origin = np.array([cx, cy, mount.height_m])
    # A box whose footprint is farther than the range cannot be hit: skip it (the same image, and
    # large worlds render in time proportional to what is near the camera).
    boxes = [
        b
        for b in boxes
        if max(b.xmin - cx, 0.0, cx - b.xmax) ** 2 + max(b.ymin - cy, 0.0, cy - b.ymax) ** 2 <= max_range**2
    ]

    # t is along the z = 1 ray, so t itself is the optical depth. Slab test per axis; zero direction
    # components become tiny ones so every quotient is finite (no inf * 0 = NaN).
    d = np.where(np.abs(d) < 1e-12, 1e-12, d)
    inv = 1.0 / d
    best_t = np.full(d.shape[0], np.inf)
    best_id = np.zeros(d.shape[0], dtype=np.int32)
    for b in boxes:
        t_near = np.full(d.shape[0], -np.inf)
        t_far = np.full(d.shape[0], np.inf)
        for axis, (lo, hi) in enumerate(((b.xmin, b.xmax), (b.ymin, b.ymax), (b.zmin, b.zmax))):
            t1 = (lo - origin[axis]) * inv[:, axis]
            t2 = (hi - origin[axis]) * inv[:, axis]
            np.maximum(t_near, np.minimum(t1, t2), out=t_near)
            np.minimum(t_far, np.maximum(t1, t2), out=t_far)
        closer = (t_far >= t_near) & (t_near > 1e-9) & (t_near < best_t)
        best_t[closer] = t_near[closer]
        best_id[closer] = b.id
    if floor:
        t_floor = -origin[2] * inv[:, 2]
        hit_floor = (d[:, 2] < 0) & (t_floor < best_t)
        best_t[hit_floor] = t_floor[hit_floor]
        best_id[hit_floor] = 0
    dist = best_t * np.linalg.norm(d, axis=1)
    none = ~np.isfinite(best_t) | (dist > max_range)
    depth = np.where(none, 0.0, best_t).astype(np.float32)
    best_id[none] = 0
    return depth.reshape(intr.height, intr.width), best_id.reshape(intr.height, intr.width)


def room_walls(
    xmin: float, ymin: float, xmax: float, ymax: float, height: float = 2.5, t: float = 0.1
) -> list[Box]:
    """Four walls enclosing a rectangle (inner faces on the rectangle)."""
    return [
        Box(xmin - t, ymin - t, 0.0, xmax + t, ymin, height),
        Box(xmin - t, ymax, 0.0, xmax + t, ymax + t, height),
        Box(xmin - t, ymin, 0.0, xmin, ymax, height),
        Box(xmax, ymin, 0.0, xmax + t, ymax, height),
    ]


def blocked(boxes: list[Box], x: float, y: float, radius: float, agent_height: float) -> bool:
    """Would a disk of ``radius`` at (x, y) touch the footprint of a box it cannot pass under?"""
    for b in boxes:
        if b.zmin >= agent_height:
            continue
        dx = max(b.xmin - x, 0.0, x - b.xmax)
        dy = max(b.ymin - y, 0.0, y - b.ymax)
        if dx * dx + dy * dy < radius * radius:
            return True
    return False


def move(
    boxes: list[Box],
    pose: Pose2D,
    action: int,
    forward: float,
    turn_rad: float,
    radius: float,
    agent_height: float = 1.5,
) -> Pose2D:
    """Discrete motion without sliding: a blocked FORWARD leaves the agent where it was."""
    if action == 1:
        nxt = pose.compose_forward(forward)
        return pose if blocked(boxes, nxt.x, nxt.y, radius, agent_height) else nxt
    if action == 2:
        return Pose2D(pose.x, pose.y, pose.yaw + turn_rad)
    if action == 3:
        return Pose2D(pose.x, pose.y, pose.yaw - turn_rad)
    return pose
