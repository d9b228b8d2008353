"""Habitat (y up, agent forward -z) <-> the runtime's REP-103 map frame (x forward, y left, z up).

The only place the two conventions meet. Map x = -z_h, map y = -x_h, map z = y_h: a right-handed
change of basis, so a Habitat yaw theta about +y is the map yaw theta about +z.
"""

from __future__ import annotations

import math

from edge.geometry.transforms import Pose2D


def hab_to_map_xy(x_h: float, z_h: float) -> tuple[float, float]:
    return -z_h, -x_h


def map_to_hab_xz(x: float, y: float) -> tuple[float, float]:
    return -y, -x


def quat_to_yaw(q) -> float:
    """Habitat rotation quaternion [x, y, z, w] about +y -> yaw in the map frame."""
    x, y, z, w = (float(v) for v in q)
    # Rotation about y only: q = (0, sin(t/2), 0, cos(t/2)); general q: project onto the y axis.
    return 2.0 * math.atan2(y, w) if abs(x) < 1e-6 and abs(z) < 1e-6 else _yaw_of_general(x, y, z, w)


def _yaw_of_general(x: float, y: float, z: float, w: float) -> float:
    # Heading of the rotated forward vector (-z_h) in the map frame.
    fx = -(2 * (x * z + w * y))  # rotated (-z) x-component, negated
    fz = -(1 - 2 * (x * x + y * y))
    mx, my = hab_to_map_xy(fx, fz)
    return math.atan2(my, mx)


def yaw_to_quat(yaw: float) -> list[float]:
    return [0.0, math.sin(yaw / 2.0), 0.0, math.cos(yaw / 2.0)]


def hab_pose(position, rotation) -> Pose2D:
    x, y = hab_to_map_xy(float(position[0]), float(position[2]))
    return Pose2D(x, y, quat_to_yaw(rotation))
