"""The shared map every agent decides on: its own maps fused with its peers' (the paper's merge).

Occupancy: element-wise max over observed cells; value map: the Gaussian product with the
shared prior counted once; goal evidence: element-wise max. With one agent this is exactly that
agent's maps, so N = 1 is the single-agent behaviour.

The maps have no edges, so nothing here is materialised whole: ``crop`` fuses the sources over
one lattice rectangle on demand (cached for the step), and the goal candidates are read from the
evidence tiles. The sources may have any extents (an agent that explored more, a peer's tiles):
a cell a source never observed is its prior, which is what the fusion rules expect.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge.config.schema import EdgeConfig
from edge.geometry.grid import GridSpec
from edge.mapping.goal_projector import merge_cells, nearest_cell
from edge.mapping.mapper import Mapper, MapWindow, TiledLayers, union_bounds
from edge.mapping.occupancy import OccupancyWindow, fuse_occupancy_windows
from edge.mapping.tiles import Rect, intersect
from edge.mapping.value_map import fuse_posteriors


@dataclass(frozen=True)
class MapCrop:
    """The fused map over one lattice window; ``outside`` marks cells beyond the hard limit, which
    are neither unknown (nothing there can ever be explored) nor traversible."""

    grid: GridSpec
    obstacle: np.ndarray
    explored: np.ndarray
    visited: np.ndarray
    mu: np.ndarray
    var: np.ndarray
    goal_candidates: np.ndarray
    outside: np.ndarray

    @property
    def free(self) -> np.ndarray:
        return self.explored & ~self.obstacle

    @property
    def unknown(self) -> np.ndarray:
        return ~self.explored & ~self.outside

    def local(self, cell: tuple[int, int]) -> tuple[int, int]:
        return (cell[0] - self.grid.row0, cell[1] - self.grid.col0)


class SharedMap:
    def __init__(self, sources: list[TiledLayers], cfg: EdgeConfig):
        if not sources:
            raise ValueError("SharedMap needs at least one agent's maps")
        first = sources[0].geometry
        for s in sources[1:]:
            if s.geometry != first:
                raise ValueError(f"agents map different grids: {first} vs {s.geometry}")
        self.sources = list(sources)
        self.cfg = cfg
        self.geometry = first
        self.grid = first.lattice
        self._crops: dict[Rect, MapCrop] = {}
        self._candidates: tuple[np.ndarray, np.ndarray] | None = None

    @classmethod
    def from_mappers(cls, mappers: list[Mapper]) -> SharedMap:
        if not mappers:
            raise ValueError("SharedMap needs at least one agent's maps")
        return cls(list(mappers), mappers[0].cfg)

    @property
    def bounds(self) -> Rect | None:
        """Lattice bounding box of what any source explored or stood on."""
        return union_bounds(self.sources)

    def window(self, rect: Rect) -> MapWindow:
        """All layers fused over ``rect`` (before thresholding)."""
        wins = [s.window(rect) for s in self.sources]
        if len(wins) == 1:
            return wins[0]
        occ = fuse_occupancy_windows(
            [OccupancyWindow(w.grid, w.logodds, w.explored, w.visited, 0.0) for w in wins]
        )
        bvm = self.cfg.bvm
        mu, var = fuse_posteriors([(w.mu, w.var) for w in wins], bvm.mu0, bvm.var0)
        evidence = np.max([w.evidence for w in wins], axis=0)
        return MapWindow(
            occ.grid,
            occ.logodds,
            occ.explored,
            occ.visited,
            mu.astype(np.float32),
            var.astype(np.float32),
            evidence,
        )

    def crop(self, rect: Rect) -> MapCrop:
        rect = tuple(int(v) for v in rect)
        hit = self._crops.get(rect)
        if hit is not None:
            return hit
        w = self.window(rect)
        grid = w.grid
        if intersect(rect, self.geometry.limit) == rect:
            outside = np.zeros((1, 1), dtype=bool)
        else:
            rows = np.arange(rect[0], rect[1])[:, None]
            cols = np.arange(rect[2], rect[3])[None, :]
            outside = ~self.geometry.inside(rows, cols)
        occ_t = self.cfg.occupancy.occupied_threshold
        crop = MapCrop(
            grid,
            w.explored & (w.logodds >= occ_t),
            w.explored,
            w.visited,
            w.mu,
            w.var,
            w.evidence >= self.cfg.projector.map_threshold,
            np.broadcast_to(outside, grid.shape),
        )
        self._crops[rect] = crop
        return crop

    def goal_candidate_cells(self) -> tuple[np.ndarray, np.ndarray]:
        """Lattice (rows, cols) of every goal candidate, sorted by row then column."""
        if self._candidates is None:
            if len(self.sources) == 1:
                self._candidates = self.sources[0].candidate_cells()
            else:  # the team merge of evidence is a max: a cell any source holds is a candidate
                parts = [np.stack(s.candidate_cells(), axis=1) for s in self.sources]
                self._candidates = merge_cells([p for p in parts if p.size])
        return self._candidates

    def has_goal_candidates(self) -> bool:
        return self.goal_candidate_cells()[0].size > 0

    def nearest_candidate(self, x: float, y: float) -> tuple[float, float, float] | None:
        return nearest_cell(self.goal_candidate_cells(), self.grid, x, y)
