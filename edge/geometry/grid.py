"""The one world <-> cell helper. Row = y, column = x, cell (0, 0) at the map origin corner."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GridSpec:
    rows: int
    cols: int
    resolution: float
    origin_x: float
    origin_y: float

    @classmethod
    def from_config(cls, map_cfg) -> GridSpec:
        ox, oy = map_cfg.origin_xy
        return cls(map_cfg.size_cells, map_cfg.size_cells, map_cfg.resolution_m, ox, oy)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.rows, self.cols)

    def world_to_cell(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) integer indices of the cells containing world points; may be out of bounds."""
        col = np.floor((np.asarray(x, dtype=np.float64) - self.origin_x) / self.resolution).astype(np.int64)
        row = np.floor((np.asarray(y, dtype=np.float64) - self.origin_y) / self.resolution).astype(np.int64)
        return row, col

    def cell_to_world(self, row, col) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) of cell centres."""
        x = self.origin_x + (np.asarray(col, dtype=np.float64) + 0.5) * self.resolution
        y = self.origin_y + (np.asarray(row, dtype=np.float64) + 0.5) * self.resolution
        return x, y

    def in_bounds(self, row, col) -> np.ndarray:
        row = np.asarray(row)
        col = np.asarray(col)
        return (row >= 0) & (row < self.rows) & (col >= 0) & (col < self.cols)

    def cells_from_metres(self, metres: float) -> int:
        """A length in whole cells (rounded), for sizes configured in metres."""
        return round(metres / self.resolution)
