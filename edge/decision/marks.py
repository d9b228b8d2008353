"""The agent's own obstacles: collision marks, and where its body has been.

A FORWARD that was blocked though the camera saw nothing marks the cells ahead (a footprint wide,
two cells deep): this agent's own obstacles, kept out of the shared map, and forgotten around the
agent when they box it in. Where the body has been (cells within the radius of every segment it
moved along) no mark can be right: marks laid from one spot in a tight place (a doorway the body
only just fits) otherwise cover the way it came in as well, and every FORWARD from that spot is
refused for the rest of the agent's life.

The marks feed the planner: every method that changes what counts as an obstacle says so (True),
and the caller drops its cached distance field.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from edge.decision.shared_map import MapCrop
from edge.decision.state import Cell, bool_store, cells_rect, point
from edge.geometry.transforms import Pose2D
from edge.mapping.occupancy import cells_ahead, cells_swept
from edge.mapping.tiles import grow

if TYPE_CHECKING:  # the config only as a type: at run time, geometry, mapping and decision alone
    from edge.config.schema import EdgeConfig


class BodyMarks:
    def __init__(self, cfg: EdgeConfig, grid, geometry):
        self.grid = grid  # the lattice
        self.radius = cfg.nav.robot_radius_m
        self.resolution = cfg.map.resolution_m
        self.forward = cfg.nav.forward_m
        self.collisions = bool_store(geometry)  # where FORWARD was blocked
        self.swept = bool_store(geometry)  # where the body has been

    def any(self) -> bool:
        return bool(self.collisions.tiles)

    def obstacles(self, crop: MapCrop, limit: bool = True) -> np.ndarray:
        """What this agent plans around: the shared obstacles, its own collision marks, and (with
        ``limit``) the cells beyond the hard limit."""
        out = crop.obstacle | crop.outside if limit else crop.obstacle.copy()
        if self.any():
            bounds = crop.grid.bounds
            out |= self.collisions.read(bounds)["on"] & ~self.swept.read(bounds)["on"]
        return out

    def mark_swept(self, last: Pose2D | None, pose: Pose2D) -> bool:
        """The body covered the segment from the last pose to this one (just this spot at first).
        True when a collision mark there stopped counting."""
        if last is not None and (last.x, last.y) == (pose.x, pose.y) and self.swept.tiles:
            return False  # turning in place: nothing new
        jump = last is not None and math.hypot(pose.x - last.x, pose.y - last.y) > 2 * self.forward
        a = pose if last is None or jump else last  # a jump (relocalised): only where it is now
        rows, cols = cells_swept(self.grid, a.x, a.y, pose.x, pose.y, self.radius)
        rect = cells_rect(rows, cols)
        w = self.swept.read(rect)
        i, j = rows - rect[0], cols - rect[2]
        new = ~w["on"][i, j]
        if not new.any():
            return False
        w["on"][i, j] = True
        self.swept.write(rect, w, w["on"])
        return self.any() and bool(self.collisions.read(rect)["on"][i[new], j[new]].any())

    def mark_collision(self, pose: Pose2D) -> None:
        """A FORWARD from ``pose`` was blocked: mark the cells ahead (the obstacles changed)."""
        r = self.radius
        rows, cols = cells_ahead(self.grid, pose, r, 2 * self.resolution, r)
        rect = cells_rect(rows, cols)
        w = self.collisions.read(rect)
        w["on"][rows - rect[0], cols - rect[2]] = True
        self.collisions.write(rect, w, w["on"])

    def forget_near(self, cell: Cell, radius_m: float) -> bool:
        """Drop the marks within ``radius_m`` of a lattice cell; True when there were any."""
        r = max(1, round(radius_m / self.resolution))
        rect = grow(point(cell), r)
        w = self.collisions.read(rect)
        if not w["on"].any():
            return False
        was = w["on"].copy()
        w["on"][...] = False
        self.collisions.write(rect, w, was)
        return True
