"""Camera models, frames and the grid helper: pure functions and frozen dataclasses."""

from edge.geometry.grid import GridSpec
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import (
    CameraMount,
    Pose2D,
    base_to_world,
    camera_to_base,
    depth_masks,
    depth_to_camera_points,
)

__all__ = [
    "CameraMount",
    "GridSpec",
    "Intrinsics",
    "Pose2D",
    "base_to_world",
    "camera_to_base",
    "depth_masks",
    "depth_to_camera_points",
]
