"""Log-odds occupancy grid (the paper's real-world mapper): obstacle hits, free rays, explored, visited.

Each cell gets at most one increment per frame: l_occ where an obstacle point landed (even if
the same frame also saw it as the end of a free ray), l_free where the view cone was free. The
layers live in tiles (``edge.mapping.tiles``); an update reads the frame's window, changes the
cells in view and writes them back, so its cost does not depend on how much has been mapped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.config.schema import OccupancyConfig
from edge.geometry.grid import GridSpec
from edge.geometry.transforms import Pose2D
from edge.mapping.frame import MapGeometry, ProjectedFrame
from edge.mapping.tiles import Clock, Layer, Rect, TileStore, intersect, mask_bounds, union

UNKNOWN, FREE, OBSTACLE = -1, 0, 1
LAYERS = {
    "logodds": Layer(np.float32, 0.0),
    "explored": Layer(np.bool_, False),
    "visited": Layer(np.bool_, False),
}


@dataclass(frozen=True)
class OccupancyWindow:
    """Dense layers over one window of the lattice (a crop of the map, or an export)."""

    grid: GridSpec
    logodds: np.ndarray
    explored: np.ndarray
    visited: np.ndarray
    occupied_threshold: float

    def obstacle_mask(self) -> np.ndarray:
        return self.explored & (self.logodds >= self.occupied_threshold)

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


@dataclass(frozen=True)
class RosOccupancy:
    """``nav_msgs/OccupancyGrid`` content: ``data`` row-major from the origin cell (int8, -1 unknown,
    0..100), and ``MapMetaData``'s resolution, width, height and origin position (the world
    corner of cell (0, 0); orientation identity)."""

    data: np.ndarray  # (height * width,) int8
    width: int
    height: int
    resolution: float
    origin_x: float
    origin_y: float


class OccupancyGrid:
    def __init__(self, geometry: MapGeometry, cfg: OccupancyConfig, clock: Clock | None = None):
        self.geometry = geometry
        self.cfg = cfg
        self.store = TileStore(geometry.tile, LAYERS, geometry.limit, clock)
        self.bounds: Rect | None = None  # lattice bounding box of explored or visited cells
        self._last_visit: tuple[float, float, float] | None = None

    def integrate(
        self, frame: ProjectedFrame, footprint: tuple[Pose2D, float] | None = None
    ) -> tuple[Rect, np.ndarray] | None:
        """Fuse one frame (and, with ``footprint`` = (pose, radius), mark where the robot stands as
        visited); returns the frame's view rect and its explored layer after the update."""
        if footprint is not None:
            self.mark_visited(*footprint)
        view = frame.view
        if view is None:
            return None
        cfg = self.cfg
        rect, seen, obst = view
        win = self.store.read(rect, ("logodds", "explored"))
        L = win["logodds"]
        delta = np.where(seen, np.float32(cfg.l_free), np.float32(0.0))
        delta[obst] = np.float32(cfg.l_occ)
        L += delta
        np.clip(L, cfg.clip_min, cfg.clip_max, out=L)
        changed = seen | obst
        win["explored"] |= changed
        self.store.write(rect, win, changed)
        self.bounds = union(self.bounds, mask_bounds(changed, rect[0], rect[2]))
        return rect, win["explored"]

    def _footprint(self, pose: Pose2D, radius_m: float) -> tuple[Rect, np.ndarray]:
        """The disk of cells under the robot (within the hard limit), with its lattice rect."""
        g = self.geometry.lattice
        r = max(0, math.ceil(radius_m / g.resolution))
        row, col = (int(v) for v in g.world_to_lattice(pose.x, pose.y))
        k = np.arange(-r, r + 1)
        dx = g.origin_x + (col + k + 0.5) * g.resolution - pose.x
        dy = g.origin_y + (row + k + 0.5) * g.resolution - pose.y
        disk = (dy * dy)[:, None] + (dx * dx)[None, :] <= max(radius_m, 0.5 * g.resolution) ** 2
        rect = (row - r, row + r + 1, col - r, col + r + 1)
        if intersect(rect, self.geometry.limit) != rect:
            disk &= self.geometry.inside((row + k)[:, None], (col + k)[None, :])
        return rect, disk

    def mark_visited(self, pose: Pose2D, radius_m: float) -> None:
        """The footprint the robot stood on: free by construction, and a planner hint."""
        if self._last_visit == (pose.x, pose.y, radius_m):
            return  # turning in place: the same disk again
        self._last_visit = (pose.x, pose.y, radius_m)
        rect, disk = self._footprint(pose, radius_m)
        win = self.store.read(rect, ("visited",))
        new = disk & ~win["visited"]
        if new.any():
            win["visited"] |= disk
            self.store.write(rect, win, new)
            self.bounds = union(self.bounds, mask_bounds(new, rect[0], rect[2]))

    def explored_cells(self) -> int:
        return int(sum(np.count_nonzero(t["explored"]) for t in self.store.tiles.values()))

    def recompute_bounds(self) -> None:
        """The explored bounding box from the tiles themselves (after a checkpoint import)."""
        self.bounds = explored_bounds(self.store)
        self._last_visit = None

    # --- views for the planner and for publishing -------------------------------------------

    def window(self, rect: Rect) -> OccupancyWindow:
        w = self.store.read(rect)
        return OccupancyWindow(
            self.geometry.window(rect), w["logodds"], w["explored"], w["visited"], self.cfg.occupied_threshold
        )

    def dense(self, grid: GridSpec) -> OccupancyWindow:
        """The layers over an arbitrary window of the lattice (tests, pictures)."""
        return self.window(grid.bounds)

    def to_ros_occupancy(self, rect: Rect | None = None) -> RosOccupancy | None:
        """The explored bounding box (or ``rect``) as ``nav_msgs/OccupancyGrid`` content; None when
        nothing has been mapped yet.

        -1 for never-observed cells; 100 at or above the publish threshold; otherwise the
        occupancy probability sigmoid(logodds) in percent, capped at 99 so that only cells past
        the threshold read as certain obstacles.
        """
        rect = rect or self.bounds
        if rect is None:
            return None
        w = self.store.read(rect, ("logodds", "explored"))
        data = ros_occupancy_values(w["logodds"], w["explored"], self.cfg.publish_threshold)
        g = self.geometry.window(rect)
        x0, y0 = g.origin_x + g.col0 * g.resolution, g.origin_y + g.row0 * g.resolution
        return RosOccupancy(data.ravel(), g.cols, g.rows, g.resolution, x0, y0)


def explored_bounds(store: TileStore) -> Rect | None:
    """Lattice bounding box of the explored or visited cells of an occupancy store."""
    out = None
    for key, tile in store.tiles.items():
        r0, _, c0, _ = store.tile_rect(key)
        out = union(out, mask_bounds(tile["explored"] | tile["visited"], r0, c0))
    return out


def ros_occupancy_values(logodds: np.ndarray, explored: np.ndarray, publish_threshold: float) -> np.ndarray:
    prob = 100.0 / (1.0 + np.exp(-logodds.astype(np.float64)))
    out = np.minimum(np.rint(prob), 99).astype(np.int8)
    out[logodds >= publish_threshold] = 100
    out[~explored] = -1
    return out


def cells_ahead(grid: GridSpec, pose: Pose2D, start_m: float, depth_m: float, half_width_m: float):
    """(rows, cols) of the in-bounds cells of a rectangle ahead of the robot, ``start_m`` to
    ``start_m + depth_m`` forward and ``half_width_m`` to each side (lattice cells when ``grid``
    is the lattice, which has no bounds to clip to)."""
    step = 0.5 * grid.resolution
    ahead = np.arange(start_m, start_m + depth_m + 1e-9, step)
    side = np.arange(-half_width_m, half_width_m + 1e-9, step)
    a, s = np.meshgrid(ahead, side)
    c, sn = math.cos(pose.yaw), math.sin(pose.yaw)
    rows, cols = grid.world_to_cell(pose.x + c * a - sn * s, pose.y + sn * a + c * s)
    if grid.rows == 0 and grid.cols == 0:
        return rows.ravel(), cols.ravel()
    ok = grid.in_bounds(rows, cols)
    return rows[ok], cols[ok]


def cells_swept(lattice: GridSpec, x0: float, y0: float, x1: float, y1: float, radius_m: float):
    """(rows, cols) of the lattice cells whose centres lie within ``radius_m`` of the segment from
    (x0, y0) to (x1, y1): what a disk of that radius covers moving along it (one disk when the
    ends coincide)."""
    r0, c0 = lattice.world_to_lattice(min(x0, x1) - radius_m, min(y0, y1) - radius_m)
    r1, c1 = lattice.world_to_lattice(max(x0, x1) + radius_m, max(y0, y1) + radius_m)
    rows, cols = np.mgrid[int(r0) : int(r1) + 1, int(c0) : int(c1) + 1]
    x, y = lattice.lattice_to_world(rows, cols)
    dx, dy = x1 - x0, y1 - y0
    length2 = dx * dx + dy * dy
    t = np.zeros_like(x) if length2 == 0.0 else np.clip(((x - x0) * dx + (y - y0) * dy) / length2, 0.0, 1.0)
    inside = np.hypot(x - (x0 + t * dx), y - (y0 + t * dy)) <= radius_m
    return rows[inside], cols[inside]


def fuse_occupancy_windows(windows: list[OccupancyWindow]) -> OccupancyWindow:
    """The paper's merge on one window: max of the log-odds over the agents that observed a cell
    (an unexplored 0 must not hide a peer's free evidence), union of explored and visited."""
    first = windows[0]
    if len(windows) == 1:
        return first
    for w in windows[1:]:
        if w.grid != first.grid:
            raise ValueError(f"cannot fuse occupancy windows of different geometry: {first.grid} vs {w.grid}")
    explored = np.logical_or.reduce([w.explored for w in windows])
    logodds = np.max([np.where(w.explored, w.logodds, -np.inf) for w in windows], axis=0)
    logodds = np.where(explored, logodds, 0.0).astype(np.float32)
    visited = np.logical_or.reduce([w.visited for w in windows])
    return OccupancyWindow(first.grid, logodds, explored, visited, first.occupied_threshold)


def fuse_occupancy(a: OccupancyGrid, b: OccupancyGrid, rect: Rect | None = None) -> OccupancyWindow:
    """Two agents' occupancy fused over ``rect`` (default: both explored bounding boxes)."""
    if a.geometry.lattice != b.geometry.lattice:
        raise ValueError(
            f"cannot fuse occupancy grids of different geometry: {a.geometry.lattice} vs {b.geometry.lattice}"
        )
    rect = rect or union(a.bounds, b.bounds) or (0, 0, 0, 0)
    return fuse_occupancy_windows([a.window(rect), b.window(rect)])
