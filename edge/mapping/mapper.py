"""One agent's mapping layer: project a frame once, then update occupancy, value map and goal evidence."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from edge.config.schema import EdgeConfig
from edge.geometry.grid import GridSpec
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import Pose2D
from edge.mapping.frame import FrameProjector, ProjectedFrame
from edge.mapping.goal_projector import GoalDetection, GoalProjector, Projection, check_detection
from edge.mapping.occupancy import OccupancyGrid
from edge.mapping.value_map import ValueMap, observation_variance


@dataclass(frozen=True)
class MappingReport:
    """What the decision layer needs from one update."""

    projection_distance_m: float | None
    projections: tuple[Projection, ...]
    visible_cells: int
    # Other labelled detections (for the object memory), each with its verdict.
    others: tuple[tuple[GoalDetection, Projection], ...] = ()


class Mapper:
    def __init__(self, cfg: EdgeConfig, intrinsics: Intrinsics | None = None):
        self.cfg = cfg
        self.grid = GridSpec.from_config(cfg.map)
        self.projector = FrameProjector(cfg, self.grid, intrinsics)
        self.occupancy = OccupancyGrid(self.grid, cfg.occupancy)
        self.value_map = ValueMap(self.grid, cfg.bvm)
        self.goals = GoalProjector(self.grid, cfg.projector)
        self.last_frame: ProjectedFrame | None = None
        r = cfg.bvm.update_radius_px
        self._goal_kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))

    def update(
        self,
        depth: np.ndarray,
        pose: Pose2D,
        relevance: float | None = None,
        detections: list[GoalDetection] | None = None,
        others: list[GoalDetection] | tuple[GoalDetection, ...] = (),
    ) -> MappingReport:
        """Integrate one depth frame taken at ``pose``.

        ``relevance``: the goal-relevance score of this view in [0, 1] (VLM, CLIP or oracle);
        None means no semantic signal, and the view is observed at the prior mean mu0, which
        leaves the mean neutral but still records coverage in the variance.
        ``detections``: goal masks from the detector; None when it did not run this frame.
        ``others``: detections of other objects, only checked and located (object memory).
        """
        if relevance is not None and not 0.0 <= relevance <= 1.0:
            raise ValueError(f"relevance must be in [0, 1] or None, got {relevance!r}")
        frame = self.projector.project(depth, pose)
        self.last_frame = frame
        self.occupancy.integrate(frame)
        self.occupancy.mark_visited(pose, self.cfg.nav.robot_radius_m)
        self._observe_view(frame, self.cfg.bvm.mu0 if relevance is None else relevance)
        strided = None
        if detections is not None:
            strided = [
                (self.projector.strided(np.asarray(d.mask, dtype=bool)), d.confidence) for d in detections
            ]
        projections = self.goals.update(frame, strided, self.occupancy.explored)
        for p in projections:
            if p.accepted:
                self._observe_goal(p)
        located = tuple(
            (
                d,
                check_detection(
                    self.cfg.projector,
                    frame,
                    self.projector.strided(np.asarray(d.mask, dtype=bool)),
                    d.confidence,
                    self.occupancy.explored,
                    self.grid,
                ),
            )
            for d in others
        )
        return MappingReport(
            projection_distance_m=self.goals.projection_distance(pose),
            projections=tuple(projections),
            visible_cells=int(frame.visible.sum()),
            others=located,
        )

    def _observe_view(self, frame: ProjectedFrame, mu_obs: float) -> None:
        var_obs = observation_variance(frame.cone_conf, self.cfg.bvm.min_confidence).astype(np.float32)
        self.value_map.observe(frame.window, frame.visible, mu_obs, var_obs)

    def _observe_goal(self, p: Projection) -> None:
        """The detection, as a confident observation, on its cells and their update radius."""
        r = self.cfg.bvm.update_radius_px
        g = self.grid
        r0, r1 = max(0, int(p.rows.min()) - r), min(g.rows, int(p.rows.max()) + r + 1)
        c0, c1 = max(0, int(p.cols.min()) - r), min(g.cols, int(p.cols.max()) + r + 1)
        mask = np.zeros((r1 - r0, c1 - c0), dtype=np.uint8)
        mask[p.rows - r0, p.cols - c0] = 1
        if r > 0:
            mask = cv2.dilate(mask, self._goal_kernel)
        self.value_map.observe((r0, r1, c0, c1), mask.astype(bool), p.confidence, self.cfg.bvm.min_confidence)

    def start_goal(self) -> None:
        """A new goal: goal evidence is per goal; occupancy and the value map persist."""
        self.goals.reset()

    # --- lifelong checkpoints (fixed grid; the tiled map provides the same two methods) ---------

    STATE_KIND = "fixed-grid/1"

    def export_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        """(JSON-able meta, arrays): occupancy, value map and goal evidence, copied."""
        g = self.grid
        meta = {
            "kind": self.STATE_KIND,
            "rows": g.rows,
            "cols": g.cols,
            "resolution": g.resolution,
            "origin": [g.origin_x, g.origin_y],
        }
        occ, vm = self.occupancy, self.value_map
        arrays = {
            "logodds": occ.logodds.copy(),
            "explored": occ.explored.copy(),
            "visited": occ.visited.copy(),
            "mu": vm.mu.copy(),
            "var": vm.var.copy(),
            "evidence": self.goals.evidence.copy(),
        }
        return meta, arrays

    def import_state(self, meta: dict, arrays: dict[str, np.ndarray]) -> None:
        """Restore ``export_state``'s output; ValueError naming what does not fit this map."""
        g = self.grid
        if meta.get("kind") != self.STATE_KIND:
            raise ValueError(f"map state kind {meta.get('kind')!r}, this mapper reads {self.STATE_KIND!r}")
        want = {
            "rows": g.rows,
            "cols": g.cols,
            "resolution": g.resolution,
            "origin": [g.origin_x, g.origin_y],
        }
        for key, value in want.items():
            if meta.get(key) != value:
                raise ValueError(f"map state {key} is {meta.get(key)!r}, the configured map has {value!r}")
        occ, vm = self.occupancy, self.value_map
        targets = {
            "logodds": occ.logodds,
            "explored": occ.explored,
            "visited": occ.visited,
            "mu": vm.mu,
            "var": vm.var,
            "evidence": self.goals.evidence,
        }
        for name, dst in targets.items():
            src = arrays.get(name)
            if src is None or src.shape != dst.shape or src.dtype != dst.dtype:
                got = None if src is None else f"{src.dtype} {src.shape}"
                raise ValueError(f"map state array {name!r} is {got}, expected {dst.dtype} {dst.shape}")
        for name, dst in targets.items():
            dst[...] = arrays[name]
