"""Line of sight from a camera to an object's box, for the success rule.

The paper's rule (STOP within 1 m of the footprint) also counts a stop on the other side of a wall.
A stop counts only where some point of the goal's box is in plain sight from the camera: an
unoccluded straight segment, tested against every wall and every other object as the vertical
boxes they are (the renderer's geometry), whatever way the robot faces.
"""

from __future__ import annotations

import math

import numpy as np

from sim_harness.scene import Prism, Scene

# Points inside the box at these fractions of each half extent (corners pulled 5 % inwards, so that
# a box touching a wall is not hidden by the wall it touches).
_FRACTIONS = (-0.95, 0.0, 0.95)


def box_points(p: Prism) -> np.ndarray:
    """27 points in the prism (map x, y, z): a 3 x 3 x 3 lattice through its centre."""
    c, s = math.cos(p.yaw), math.sin(p.yaw)
    zc, hz = (p.z0 + p.z1) / 2, (p.z1 - p.z0) / 2
    out = []
    for a in _FRACTIONS:
        for b in _FRACTIONS:
            x, y = p.cx + c * a * p.hx - s * b * p.hy, p.cy + s * a * p.hx + c * b * p.hy
            out += [(x, y, zc + f * hz) for f in _FRACTIONS]
    return np.array(out)


def segment_blocked(a: np.ndarray, b: np.ndarray, p: Prism) -> bool:
    """Whether the segment a -> b (3D, map frame) passes through prism ``p``."""
    c, s = math.cos(p.yaw), math.sin(p.yaw)
    d = b - a
    lo, hi = 0.0, 1.0
    # the footprint slab, in the prism's local frame; then the height slab
    for origin, direction, half in (
        (c * (a[0] - p.cx) + s * (a[1] - p.cy), c * d[0] + s * d[1], p.hx),
        (-s * (a[0] - p.cx) + c * (a[1] - p.cy), -s * d[0] + c * d[1], p.hy),
    ):
        if abs(direction) < 1e-12:
            if abs(origin) > half:
                return False
            continue
        t1, t2 = (-half - origin) / direction, (half - origin) / direction
        lo, hi = max(lo, min(t1, t2)), min(hi, max(t1, t2))
        if lo >= hi:
            return False
    if abs(d[2]) < 1e-12:
        return p.z0 <= a[2] <= p.z1
    t1, t2 = (p.z0 - a[2]) / d[2], (p.z1 - a[2]) / d[2]
    return max(lo, min(t1, t2)) < min(hi, max(t1, t2))


def visible(scene: Scene, eye: tuple[float, float, float], target_id: int) -> bool:
    """Whether any of the target object's box points is in plain sight from ``eye``."""
    others = [p for p in scene.prisms if p.id != target_id]
    return any(_clear(np.asarray(eye, float), q, others) for q in box_points(scene.by_id[target_id].prism))


def point_visible(scene: Scene, eye: tuple[float, float, float], point: tuple[float, float, float]) -> bool:
    return _clear(np.asarray(eye, float), np.asarray(point, float), scene.prisms)


def _clear(a: np.ndarray, b: np.ndarray, prisms: list[Prism]) -> bool:
    return not any(segment_blocked(a, b, p) for p in prisms)
