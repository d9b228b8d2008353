"""Depth image -> camera optical frame -> base_link -> map, vectorised (REP-103 frames).

Optical frame: x right, y down, z forward. base_link and map: x forward, y left, z up, with the
floor at z = 0. The camera sits ``height_m`` above the floor, ``x_offset_m`` ahead of base_link,
pitched down by ``pitch_deg``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.geometry.intrinsics import Intrinsics


@dataclass(frozen=True)
class Pose2D:
    """base_link in the map frame: position in metres, yaw in radians (counter-clockwise from x)."""

    x: float
    y: float
    yaw: float

    def compose_forward(self, distance: float) -> Pose2D:
        return Pose2D(
            self.x + distance * math.cos(self.yaw), self.y + distance * math.sin(self.yaw), self.yaw
        )


@dataclass(frozen=True)
class CameraMount:
    height_m: float
    pitch_deg: float = 0.0
    x_offset_m: float = 0.0

    @classmethod
    def from_config(cls, cam_cfg) -> CameraMount:
        return cls(cam_cfg.height_m, cam_cfg.pitch_deg, cam_cfg.x_offset_m)

    def rotation(self) -> np.ndarray:
        """Rotation taking optical-frame vectors to base_link vectors."""
        optical_to_body = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
        p = math.radians(self.pitch_deg)
        pitch = np.array([[math.cos(p), 0.0, math.sin(p)], [0.0, 1.0, 0.0], [-math.sin(p), 0.0, math.cos(p)]])
        return pitch @ optical_to_body

    def translation(self) -> np.ndarray:
        return np.array([self.x_offset_m, 0.0, self.height_m])


def depth_masks(depth: np.ndarray, min_depth: float, max_depth: float) -> tuple[np.ndarray, np.ndarray]:
    """Split pixels into hits within range and rays that saw nothing within range.

    ``hit``: finite depth in [min_depth, max_depth]. ``beyond``: depth > max_depth (including +inf):
    the ray is free up to max range but hit nothing we may map. Everything else (0 = no return,
    NaN, negative, below min_depth) is neither and must not be projected.
    """
    d = np.asarray(depth)
    with np.errstate(invalid="ignore"):
        hit = (d >= min_depth) & (d <= max_depth)
        beyond = d > max_depth
    return hit, beyond


def pixel_rays(intr: Intrinsics) -> np.ndarray:
    """(H, W, 3) optical-frame ray directions with z = 1, so point = depth * ray."""
    u = (np.arange(intr.width, dtype=np.float64) - intr.cx) / intr.fx
    v = (np.arange(intr.height, dtype=np.float64) - intr.cy) / intr.fy
    rays = np.empty((intr.height, intr.width, 3))
    rays[..., 0] = u[None, :]
    rays[..., 1] = v[:, None]
    rays[..., 2] = 1.0
    return rays


def depth_to_camera_points(depth: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """(H, W, 3) optical-frame points; depth is the z distance (as RealSense and Habitat give it)."""
    if depth.shape != (intr.height, intr.width):
        raise ValueError(f"depth shape {depth.shape} does not match intrinsics {intr.height}x{intr.width}")
    return pixel_rays(intr) * np.asarray(depth, dtype=np.float64)[..., None]


def camera_to_base(points: np.ndarray, mount: CameraMount) -> np.ndarray:
    """(..., 3) optical-frame points to base_link."""
    return points @ mount.rotation().T + mount.translation()


def base_to_world(points: np.ndarray, pose: Pose2D) -> np.ndarray:
    """(..., 3) base_link points to the map frame (planar pose; z unchanged)."""
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    out = np.empty_like(points, dtype=np.float64)
    out[..., 0] = pose.x + c * points[..., 0] - s * points[..., 1]
    out[..., 1] = pose.y + s * points[..., 0] + c * points[..., 1]
    out[..., 2] = points[..., 2]
    return out


def camera_world_pose(pose: Pose2D, mount: CameraMount) -> tuple[float, float, float]:
    """Camera optical centre (x, y) in the map frame and its heading (the base yaw)."""
    c, s = math.cos(pose.yaw), math.sin(pose.yaw)
    return pose.x + c * mount.x_offset_m, pose.y + s * mount.x_offset_m, pose.yaw
