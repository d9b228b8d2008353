"""GoalProjector: goal detections (mask + confidence) -> a goal-evidence layer on the grid.

A detection only becomes evidence when depth supports it: enough valid depth inside the mask,
a depth spread one object can have, near enough to trust, and landing on mapped cells. This is
what lets the stop gate demand depth evidence (DistGate). Evidence accumulates as a noisy-OR of
detection confidences and decays where the goal was in view, the detector ran, and it was not
re-seen. The layer belongs to the current goal: ``reset()`` on a goal switch (the value map is
the part that is never reset).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from edge.config.schema import ProjectorConfig
from edge.geometry.grid import GridSpec
from edge.geometry.transforms import Pose2D
from edge.mapping.frame import ProjectedFrame


@dataclass(frozen=True)
class GoalDetection:
    """A goal mask at the camera's full resolution (camera.height x camera.width)."""

    mask: np.ndarray
    confidence: float
    label: str = ""
    embedding: np.ndarray | None = None  # CLIP embedding of the detected crop, where perception has one
    # How well this candidate matches an image or description goal (CLIP similarity mapped to
    # [0, 1]); None for object goals and where perception has no matcher. Wrong-instance matches
    # are the dominant failure, so the projector and the stop logic can see this.
    match_score: float | None = None
    box: tuple[float, float, float, float] | None = None  # x1, y1, x2, y2 in full-resolution pixels

    def __post_init__(self) -> None:
        if not 0.0 <= float(self.confidence) <= 1.0 or math.isnan(float(self.confidence)):
            raise ValueError(f"GoalDetection.confidence must be in [0, 1], got {self.confidence!r}")
        if self.match_score is not None and not 0.0 <= float(self.match_score) <= 1.0:
            raise ValueError(f"GoalDetection.match_score must be in [0, 1] or None, got {self.match_score!r}")
        if np.ndim(self.mask) != 2:
            raise ValueError(f"GoalDetection.mask must be a 2-D array, got shape {np.shape(self.mask)}")


def evidence_confidence(det: GoalDetection) -> float:
    """What one detection adds to the goal evidence: its confidence, times its match score where it
    has one, so a doubtful instance of the right category builds evidence slowly (or not at all)."""
    return (
        float(det.confidence) if det.match_score is None else float(det.confidence) * float(det.match_score)
    )


@dataclass(frozen=True)
class Projection:
    """The verdict on one detection; ``rows``/``cols`` are the evidence cells when accepted."""

    reason: str
    confidence: float
    median_depth_m: float | None = None
    rows: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    cols: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    @property
    def accepted(self) -> bool:
        return self.reason == "accepted"


def check_detection(
    cfg: ProjectorConfig,
    frame: ProjectedFrame,
    strided_mask: np.ndarray,
    confidence: float,
    explored: np.ndarray,
    grid: GridSpec,
) -> Projection:
    """Pure: decide whether one detection is spatially consistent, and where it lands."""
    if confidence < cfg.confidence_threshold:
        return Projection("low_confidence", confidence)
    mask_idx = np.flatnonzero(np.asarray(strided_mask, dtype=bool).ravel())
    if mask_idx.size == 0:
        return Projection("empty_mask", confidence)
    # frame.pixel_index is sorted (flatnonzero), so membership is a binary search.
    pos = np.searchsorted(frame.pixel_index, mask_idx)
    pos = np.minimum(pos, frame.pixel_index.size - 1) if frame.pixel_index.size else pos
    present = frame.pixel_index.size > 0
    sel = pos[frame.pixel_index[pos] == mask_idx] if present else pos[:0]
    sel = sel[frame.is_hit[sel]]
    if sel.size < cfg.min_valid_pixels:
        return Projection("no_depth", confidence)
    depths = frame.depth.ravel()[frame.pixel_index[sel]]
    p10, median, p90 = np.percentile(depths, [10, 50, 90])
    if median > cfg.max_distance_m:
        return Projection("too_far", confidence, float(median))
    if p90 - p10 > cfg.max_depth_spread_m:
        return Projection("depth_spread", confidence, float(median))
    rows, cols = frame.rows[sel], frame.cols[sel]
    inside = grid.in_bounds(rows, cols)
    inlier = np.zeros(sel.size, dtype=bool)
    inlier[inside] = explored[rows[inside], cols[inside]]
    if inlier.mean() < cfg.min_inlier_fraction:
        return Projection("outside_map", confidence, float(median))
    flat = np.unique(rows[inlier] * grid.cols + cols[inlier])
    return Projection("accepted", confidence, float(median), flat // grid.cols, flat % grid.cols)


class GoalProjector:
    def __init__(self, grid: GridSpec, cfg: ProjectorConfig):
        self.grid = grid
        self.cfg = cfg
        self.evidence = np.zeros(grid.shape, dtype=np.float32)

    def reset(self) -> None:
        self.evidence[...] = 0.0

    def update(
        self,
        frame: ProjectedFrame,
        detections: list[tuple[np.ndarray, float]] | None,
        explored: np.ndarray,
    ) -> list[Projection]:
        """``detections``: (strided mask, confidence) pairs; None when the detector did not run.

        An empty list means the detector ran and saw nothing, so evidence in view decays.
        """
        if detections is None:
            return []
        results = [check_detection(self.cfg, frame, m, c, explored, self.grid) for m, c in detections]
        seen = np.zeros(self.grid.shape, dtype=bool)
        for res in results:
            if res.accepted:
                seen[res.rows, res.cols] = True
        self._decay_unseen(frame, seen)
        for res in results:
            if res.accepted:
                e = self.evidence[res.rows, res.cols]
                self.evidence[res.rows, res.cols] = 1.0 - (1.0 - e) * (1.0 - np.float32(res.confidence))
        return results

    def _decay_unseen(self, frame: ProjectedFrame, seen: np.ndarray) -> None:
        """Decay evidence in view this frame (visible cells and obstacle surfaces) not re-seen."""
        r0, r1, c0, c1 = frame.window
        orow, ocol = frame.obstacle_cells
        if orow.size:
            r0, r1 = (
                min(r0, int(orow.min())) if r1 > r0 else int(orow.min()),
                max(r1, int(orow.max()) + 1),
            )
            c0, c1 = (
                min(c0, int(ocol.min())) if c1 > c0 else int(ocol.min()),
                max(c1, int(ocol.max()) + 1),
            )
        if r1 <= r0 or c1 <= c0:
            return
        view = np.zeros((r1 - r0, c1 - c0), dtype=bool)
        wr0, wr1, wc0, wc1 = frame.window
        if wr1 > wr0:
            view[wr0 - r0 : wr1 - r0, wc0 - c0 : wc1 - c0] = frame.visible
        view[orow - r0, ocol - c0] = True
        win = self.evidence[r0:r1, c0:c1]
        win[view & ~seen[r0:r1, c0:c1] & (win > 0)] *= np.float32(self.cfg.decay_rate)

    def candidates(self) -> np.ndarray:
        return self.evidence >= self.cfg.map_threshold

    def nearest_candidate(self, pose: Pose2D) -> tuple[float, float, float] | None:
        """(x, y, distance) of the closest goal-candidate cell centre, or None."""
        return nearest_cell(self.candidates(), self.grid, pose.x, pose.y)

    def projection_distance(self, pose: Pose2D) -> float | None:
        """Distance from the robot to the nearest goal candidate: what DistGate checks."""
        nearest = self.nearest_candidate(pose)
        return None if nearest is None else nearest[2]


def nearest_cell(mask: np.ndarray, grid: GridSpec, x: float, y: float) -> tuple[float, float, float] | None:
    """(x, y, distance) of the centre of the ``mask`` cell nearest to (x, y), or None if empty."""
    rows, cols = np.nonzero(mask)
    if rows.size == 0:
        return None
    cx, cy = grid.cell_to_world(rows, cols)
    d = np.hypot(cx - x, cy - y)
    k = int(np.argmin(d))
    return float(cx[k]), float(cy[k]), float(d[k])


def fuse_evidence(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Multi-agent merge of goal evidence: element-wise max, like the occupancy merge."""
    return np.maximum(a, b)
