"""Target pursuit: drive to the goal's candidates (depth-backed detections on the shared map), else
to a remembered sighting that matches the goal (object memory).

Goal candidates near a spot whose stop the judge refused are held off (``confirm``); while the
goal is held (``GoalState.goal_hold_until``: shuttled or stuck on the way there) neither the
candidates nor a memory of the goal are driven to. The planner calls a goal set reached within its
stop threshold, and cells are coarse: the candidates are grown by less than the stop distance, so
that "reached" means within it; there, pursuit hands over to stopping (``Arrived``). A memory
reached (or unreachable) without the goal confirmed by depth was wrong and is forgotten.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from edge.decision.actions import Action
from edge.decision.confirm import away_from, held_spots
from edge.decision.memory import ObjectMemory
from edge.decision.motion import Motion
from edge.decision.shared_map import MapCrop, SharedMap
from edge.decision.state import Cell, GoalState, Target, cells_rect, point
from edge.geometry.grid import dilate_disk
from edge.geometry.transforms import Pose2D
from edge.mapping.goal_projector import nearest_cell
from edge.mapping.tiles import grow

if TYPE_CHECKING:  # the config only as a type: at run time, geometry, mapping and decision alone
    from edge.config.schema import EdgeConfig


@dataclass(frozen=True)
class Arrived:
    """Within the stop distance of the nearest candidate: a STOP is to be proposed (``stopping``)."""

    near: tuple[float, float, float]  # its (x, y) and distance from the agent


class Pursuit:
    def __init__(self, cfg: EdgeConfig, grid, geometry, motion: Motion, memory: ObjectMemory | None):
        self.cfg, self.grid, self.geometry = cfg, grid, geometry
        self.motion = motion
        self.memory = memory
        res = cfg.map.resolution_m
        self.stop_cells = max(
            1, math.floor(cfg.nav.stop_distance_m / res + 1e-9) - cfg.fmm.stop_threshold_cells - 1
        )

    def candidates(self, st: GoalState, shared: SharedMap) -> tuple[np.ndarray, np.ndarray]:
        """The shared map's goal candidates without those near a spot whose stop was refused; late
        in the budget with none left, the best weak sighting (``decision.fallback_after``)."""
        rows, cols = shared.goal_candidate_cells()
        spots = held_spots(st.refused, st.session.steps)
        if spots and rows.size:
            keep = away_from(*self.grid.lattice_to_world(rows, cols), spots, self.cfg.vlm.confirm_radius_m)
            rows, cols = rows[keep], cols[keep]
        if rows.size == 0 and st.session.steps >= self.cfg.decision.fallback_after * st.session.max_steps:
            return self.fallback(st, spots)
        return rows, cols

    def fallback(self, st: GoalState, spots) -> tuple[np.ndarray, np.ndarray]:
        """The cell of the strongest accepted sighting (confidence x match) not near a held spot: a
        goal that was seen but never gathered the evidence of a candidate is still worth a look
        before the budget ends, rather than never stopping."""
        radius = self.cfg.vlm.confirm_radius_m
        best = None
        for s in st.sightings:
            if spots and not away_from(s.x, s.y, spots, radius):
                continue
            score = s.confidence * (1.0 if s.match is None else s.match)
            if best is None or score > best[0]:
                best = (score, s)
        if best is None:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        r, c = self.grid.world_to_lattice(best[1].x, best[1].y)
        return np.array([int(r)], np.int64), np.array([int(c)], np.int64)

    def goal_held(self, st: GoalState, trace) -> bool:
        if st.goal_hold_until is None or st.session.steps >= st.goal_hold_until:
            return False
        trace["goal_held"] = (
            f"shuttled or stuck on the way to the goal: exploring until step {st.goal_hold_until}"
        )
        return True

    def to_goal(
        self, st: GoalState, start: Cell, pose: Pose2D, shared: SharedMap, cands, trace
    ) -> Action | Arrived | None:
        """Towards the candidates ``cands`` (non-empty); None when they are unreachable."""
        rows, cols = cands
        goal_rect = grow(cells_rect(rows, cols), self.stop_cells)

        def goal_mask(crop: MapCrop) -> np.ndarray:
            # the cells given (the map's candidates less the held spots, or a fallback sighting)
            g = np.zeros(crop.grid.shape, dtype=bool)
            r, c = rows - crop.grid.row0, cols - crop.grid.col0
            ok = (r >= 0) & (r < g.shape[0]) & (c >= 0) & (c < g.shape[1])
            g[r[ok], c[ok]] = True
            return dilate_disk(g, self.stop_cells)

        key = b"goal" + np.stack([rows, cols]).tobytes()
        plan = self.motion.plan(start, goal_rect, goal_mask, key, shared, st.session.steps, trace)
        if not plan.reachable:
            trace["goal_unreachable"] = True
            return None
        near = nearest_cell(cands, self.grid, pose.x, pose.y)
        st.target = Target(tuple(int(v) for v in self.grid.world_to_lattice(near[0], near[1])), "goal")
        trace["mode"] = "goal"
        if plan.reached and near is not None and near[2] <= self.cfg.nav.stop_distance_m:
            return Arrived(near)
        bearing = math.atan2(near[1] - pose.y, near[0] - pose.x)
        if plan.stg is None or plan.stg == start:
            # At the planner's goal but not yet within the stop distance: face the goal and close in
            # (the forward guard turns away when that push is blocked).
            return self.motion.head(pose, bearing, shared, trace)
        return self.motion.move(pose, plan, shared, trace)

    def to_memory(self, st: GoalState, start: Cell, pose: Pose2D, shared: SharedMap, trace) -> Action | None:
        """Towards the remembered sighting that matches the goal; None without one (or once it
        proved wrong: then it is forgotten)."""
        if st.memory_target is None:
            st.memory_target = self.memory.match(st.session.goal)
            if st.memory_target is None:
                return None
        m = st.memory_target
        cell = tuple(int(v) for v in self.grid.world_to_lattice(m.x, m.y))
        trace["memory"] = {"label": m.label, "xy": [m.x, m.y], "confidence": m.confidence}
        if not bool(self.geometry.inside(*cell)):
            trace["memory"]["dropped"] = "beyond the map's hard limit (map.max_extent_m): unreachable"
            self.memory.forget(m)
            st.memory_target = None
            return None
        k = self.stop_cells

        def goal_mask(crop: MapCrop) -> np.ndarray:
            return disk_mask(crop.grid, cell, k)

        key = b"memory" + bytes(str(cell), "ascii")
        plan = self.motion.plan(start, grow(point(cell), k), goal_mask, key, shared, st.session.steps, trace)
        if plan.reached or not plan.reachable or plan.stg is None:
            # Arrived (or cannot) and the goal was not confirmed by depth: the memory was wrong.
            trace["memory"]["dropped"] = "reached, not confirmed" if plan.reached else "unreachable"
            self.memory.forget(m)
            st.memory_target = None
            return None
        st.target = Target(cell, "memory")
        trace["mode"] = "memory"
        return self.motion.move(pose, plan, shared, trace)


def disk_mask(grid, cell: Cell, radius_cells: float) -> np.ndarray:
    """The cells of ``grid`` (a window of the lattice) within ``radius_cells`` of lattice ``cell``,
    which may lie outside the window (a guided plan's local window holds only part of the goal set):
    indexing the window with the cell would wrap round a negative index or fall off its end."""
    h, w = grid.shape
    dr = np.arange(h)[:, None] + (grid.row0 - cell[0])
    dc = np.arange(w)[None, :] + (grid.col0 - cell[1])
    return dr * dr + dc * dc <= radius_cells * radius_cells
