"""Log-odds occupancy grid (the paper's real-world mapper): obstacle hits, free rays, explored, visited.

Each cell gets at most one increment per frame: l_occ where an obstacle point landed (even if
the same frame also saw it as the end of a free ray), l_free where the view cone was free.
"""

from __future__ import annotations

import math

import numpy as np

from edge.config.schema import OccupancyConfig
from edge.geometry.grid import GridSpec
from edge.geometry.transforms import Pose2D
from edge.mapping.frame import ProjectedFrame

UNKNOWN, FREE, OBSTACLE = -1, 0, 1


class OccupancyGrid:
    def __init__(self, grid: GridSpec, cfg: OccupancyConfig):
        self.grid = grid
        self.cfg = cfg
        self.logodds = np.zeros(grid.shape, dtype=np.float32)
        self.explored = np.zeros(grid.shape, dtype=bool)
        self.visited = np.zeros(grid.shape, dtype=bool)

    def integrate(self, frame: ProjectedFrame) -> None:
        cfg = self.cfg
        r0, r1, c0, c1 = frame.window
        orow, ocol = frame.obstacle_cells
        if r1 > r0:
            free = frame.visible.copy()
            inside = (orow >= r0) & (orow < r1) & (ocol >= c0) & (ocol < c1)
            free[orow[inside] - r0, ocol[inside] - c0] = False
            win = self.logodds[r0:r1, c0:c1]
            np.add(win, np.float32(cfg.l_free), out=win, where=free)
            np.clip(win, cfg.clip_min, cfg.clip_max, out=win)
            self.explored[r0:r1, c0:c1] |= frame.visible
        if orow.size:
            flat = np.unique(orow * self.grid.cols + ocol)
            vals = self.logodds.ravel()
            vals[flat] = np.clip(vals[flat] + np.float32(cfg.l_occ), cfg.clip_min, cfg.clip_max)
            self.explored.ravel()[flat] = True

    def mark_visited(self, pose: Pose2D, radius_m: float) -> None:
        """The footprint the robot stood on: free by construction, and a planner hint."""
        g = self.grid
        r = max(0, math.ceil(radius_m / g.resolution))
        row, col = (int(v) for v in g.world_to_cell(pose.x, pose.y))
        rr, cc = np.mgrid[row - r : row + r + 1, col - r : col + r + 1]
        x, y = g.cell_to_world(rr, cc)
        keep = (
            (x - pose.x) ** 2 + (y - pose.y) ** 2 <= max(radius_m, 0.5 * g.resolution) ** 2
        ) & g.in_bounds(rr, cc)
        self.visited[rr[keep], cc[keep]] = True

    # --- views for the planner and for publishing -------------------------------------------

    def obstacle_mask(self) -> np.ndarray:
        return self.logodds >= self.cfg.occupied_threshold

    def free_mask(self) -> np.ndarray:
        return self.explored & ~self.obstacle_mask()

    def unknown_mask(self) -> np.ndarray:
        return ~self.explored

    def trinary(self) -> np.ndarray:
        """int8: -1 unknown, 0 free, 1 obstacle."""
        out = np.full(self.grid.shape, UNKNOWN, dtype=np.int8)
        out[self.free_mask()] = FREE
        out[self.obstacle_mask()] = OBSTACLE
        return out

    def to_ros_occupancy(self) -> np.ndarray:
        """``nav_msgs/OccupancyGrid.data`` layout (row-major from the origin cell, int8).

        -1 for never-observed cells; 100 at or above the publish threshold; otherwise the
        occupancy probability sigmoid(logodds) in percent, capped at 99 so that only cells past
        the threshold read as certain obstacles.
        """
        prob = 100.0 / (1.0 + np.exp(-self.logodds.astype(np.float64)))
        out = np.minimum(np.rint(prob), 99).astype(np.int8)
        out[self.logodds >= self.cfg.publish_threshold] = 100
        out[~self.explored] = -1
        return out


def cells_ahead(grid: GridSpec, pose: Pose2D, start_m: float, depth_m: float, half_width_m: float):
    """(rows, cols) of the in-bounds cells of a rectangle ahead of the robot, ``start_m`` to
    ``start_m + depth_m`` forward and ``half_width_m`` to each side."""
    step = 0.5 * grid.resolution
    ahead = np.arange(start_m, start_m + depth_m + 1e-9, step)
    side = np.arange(-half_width_m, half_width_m + 1e-9, step)
    a, s = np.meshgrid(ahead, side)
    c, sn = math.cos(pose.yaw), math.sin(pose.yaw)
    rows, cols = grid.world_to_cell(pose.x + c * a - sn * s, pose.y + sn * a + c * s)
    ok = grid.in_bounds(rows, cols)
    return rows[ok], cols[ok]


def fuse_occupancy(a: OccupancyGrid, b: OccupancyGrid) -> OccupancyGrid:
    """The paper's merge: element-wise max of the obstacle evidence, union of explored and visited.

    Unexplored cells carry log-odds 0, so a max over a free cell seen by one agent and an
    unknown cell of the other keeps the free evidence only where that agent saw nothing else.
    """
    if a.grid != b.grid:
        raise ValueError(f"cannot fuse occupancy grids of different geometry: {a.grid} vs {b.grid}")
    out = OccupancyGrid(a.grid, a.cfg)
    both = a.explored & b.explored
    out.logodds[...] = np.where(
        both, np.maximum(a.logodds, b.logodds), np.where(a.explored, a.logodds, b.logodds)
    )
    out.explored[...] = a.explored | b.explored
    out.visited[...] = a.visited | b.visited
    return out
