"""The shared map every agent decides on: its own maps fused with its peers' (the paper's merge).

Occupancy: element-wise max over observed cells; value map: the Gaussian product with the
shared prior counted once; goal evidence: element-wise max. With one agent this is exactly that
agent's maps, so N = 1 is the single-agent behaviour.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge.geometry.grid import GridSpec
from edge.mapping.goal_projector import nearest_cell
from edge.mapping.mapper import Mapper
from edge.mapping.value_map import fuse_posteriors


@dataclass(frozen=True)
class SharedMap:
    grid: GridSpec
    obstacle: np.ndarray
    explored: np.ndarray
    visited: np.ndarray
    mu: np.ndarray
    var: np.ndarray
    goal_candidates: np.ndarray

    @property
    def free(self) -> np.ndarray:
        return self.explored & ~self.obstacle

    @property
    def unknown(self) -> np.ndarray:
        return ~self.explored

    @classmethod
    def from_mappers(cls, mappers: list[Mapper]) -> SharedMap:
        if not mappers:
            raise ValueError("SharedMap needs at least one agent's maps")
        first = mappers[0]
        if len(mappers) == 1:
            occ = first.occupancy
            return cls(
                first.grid,
                occ.obstacle_mask(),
                occ.explored.copy(),
                occ.visited.copy(),
                first.value_map.mu.copy(),
                first.value_map.var.copy(),
                first.goals.candidates(),
            )
        for m in mappers[1:]:
            if m.grid != first.grid:
                raise ValueError(f"agents map different grids: {first.grid} vs {m.grid}")
        explored = np.logical_or.reduce([m.occupancy.explored for m in mappers])
        # Max over observed cells: an unexplored cell's 0 must not hide a peer's free evidence.
        logodds = np.max(
            [np.where(m.occupancy.explored, m.occupancy.logodds, -np.inf) for m in mappers], axis=0
        )
        obstacle = explored & (logodds >= first.cfg.occupancy.occupied_threshold)
        mu, var = fuse_posteriors(
            [(m.value_map.mu, m.value_map.var) for m in mappers], first.cfg.bvm.mu0, first.cfg.bvm.var0
        )
        evidence = np.max([m.goals.evidence for m in mappers], axis=0)
        return cls(
            first.grid,
            obstacle,
            explored,
            np.logical_or.reduce([m.occupancy.visited for m in mappers]),
            mu.astype(np.float32),
            var.astype(np.float32),
            evidence >= first.cfg.projector.map_threshold,
        )

    def nearest_candidate(self, x: float, y: float) -> tuple[float, float, float] | None:
        return nearest_cell(self.goal_candidates, self.grid, x, y)
