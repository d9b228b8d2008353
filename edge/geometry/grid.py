"""The one world <-> cell helper. Row = y, column = x.

Cells are indexed on one global lattice whose cell (0, 0) has its corner at a fixed world point
(the map frame origin), so a cell's index never changes while the map grows: targets, claims,
blacklists and peers' cells stay valid forever. A ``GridSpec`` is a rectangular window of that
lattice (a map crop, an export, a test grid): its own cell (0, 0) is the lattice cell
``(row0, col0)``, and every conversion goes through the lattice, so a world point falls in the
same lattice cell whichever window is asked.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class GridSpec:
    rows: int
    cols: int
    resolution: float
    origin_x: float = 0.0  # world x of the corner of lattice cell (0, 0)
    origin_y: float = 0.0
    row0: int = 0  # lattice cell of this window's cell (0, 0)
    col0: int = 0

    @classmethod
    def lattice(cls, resolution: float, origin_x: float = 0.0, origin_y: float = 0.0) -> GridSpec:
        """The unbounded lattice itself (an empty window at its origin)."""
        return cls(0, 0, resolution, origin_x, origin_y)

    @classmethod
    def from_config(cls, map_cfg, side_m: float = 24.0) -> GridSpec:
        """A fixed window of ``side_m`` centred on the world origin, on the configured lattice (for
        tools that need one small dense grid, such as the VLM check's sample map)."""
        lat = cls.lattice(map_cfg.resolution_m)
        half = round(side_m / 2 / map_cfg.resolution_m)
        return lat.window(-half, half, -half, half)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.rows, self.cols)

    @property
    def bounds(self) -> tuple[int, int, int, int]:
        """Lattice (r0, r1, c0, c1) of this window, end-exclusive."""
        return (self.row0, self.row0 + self.rows, self.col0, self.col0 + self.cols)

    def window(self, r0: int, r1: int, c0: int, c1: int) -> GridSpec:
        """The window of lattice rows [r0, r1) and columns [c0, c1) on the same lattice."""
        return GridSpec(
            max(0, int(r1 - r0)),
            max(0, int(c1 - c0)),
            self.resolution,
            self.origin_x,
            self.origin_y,
            int(r0),
            int(c0),
        )

    # --- lattice (global) cells --------------------------------------------------------------

    def world_to_lattice(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Global (row, col) of the lattice cells containing world points."""
        col = np.floor((np.asarray(x, dtype=np.float64) - self.origin_x) / self.resolution).astype(np.int64)
        row = np.floor((np.asarray(y, dtype=np.float64) - self.origin_y) / self.resolution).astype(np.int64)
        return row, col

    def lattice_to_world(self, row, col) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) of the centres of global lattice cells."""
        x = self.origin_x + (np.asarray(col, dtype=np.float64) + 0.5) * self.resolution
        y = self.origin_y + (np.asarray(row, dtype=np.float64) + 0.5) * self.resolution
        return x, y

    # --- this window's cells ---------------------------------------------------------------

    def world_to_cell(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) of the cells containing world points, in this window; may be out of bounds."""
        row, col = self.world_to_lattice(x, y)
        return row - self.row0, col - self.col0

    def cell_to_world(self, row, col) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) of cell centres of this window."""
        return self.lattice_to_world(np.asarray(row) + self.row0, np.asarray(col) + self.col0)

    def to_lattice(self, row, col):
        """This window's cells as global lattice cells (ints or arrays)."""
        return row + self.row0, col + self.col0

    def to_local(self, row, col):
        """Global lattice cells as this window's cells (may be out of bounds)."""
        return row - self.row0, col - self.col0

    def in_bounds(self, row, col) -> np.ndarray:
        row = np.asarray(row)
        col = np.asarray(col)
        return (row >= 0) & (row < self.rows) & (col >= 0) & (col < self.cols)

    def cells_from_metres(self, metres: float) -> int:
        """A length in whole cells (rounded), for sizes configured in metres."""
        return round(metres / self.resolution)


def dilate_disk(mask: np.ndarray, radius_cells: float) -> np.ndarray:
    """Cells whose centre lies within ``radius_cells`` of a true cell's centre (Euclidean).

    One exact distance transform instead of a dilation with a large round kernel, which OpenCV
    does cell by cell (a 21 x 21 ellipse costs more than the whole rest of a goal update).
    """
    mask = np.asarray(mask, dtype=bool)
    if radius_cells <= 0 or not mask.any():
        return mask.copy()
    dist = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return dist <= radius_cells
