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
from edge.mapping.frame import MapGeometry, ProjectedFrame
from edge.mapping.tiles import Clock, Layer, Rect, TileStore, intersect, union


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


@dataclass(frozen=True)
class SourceFrame:
    """The frame a set of detections was computed on, where that is not the frame being mapped
    (``perception.async_detector``: the result of an older frame reaches a later tick). The masks
    are projected with this depth at this pose, never the mapped frame's; ``pose`` is filled in by
    the runtime (the pose at ``stamp``), perception leaves it None."""

    stamp: float
    depth: np.ndarray
    pose: Pose2D | None = None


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
    """Pure: decide whether one detection is spatially consistent, and where it lands.

    ``explored`` is the explored layer over the window ``grid`` (the frame's, after its own cells
    were integrated); the verdict's cells are lattice cells.
    """
    if confidence < cfg.confidence_threshold:
        return Projection("low_confidence", confidence)
    mask = np.asarray(strided_mask, dtype=bool).ravel()
    if not mask.any():
        return Projection("empty_mask", confidence)
    sel = np.flatnonzero(mask & frame.is_hit)
    if sel.size < cfg.min_valid_pixels:
        return Projection("no_depth", confidence)
    depths = frame.depth.ravel()[sel]
    p10, median, p90 = quantiles(depths, (0.1, 0.5, 0.9))
    if median > cfg.max_distance_m:
        return Projection("too_far", confidence, float(median))
    if p90 - p10 > cfg.max_depth_spread_m:
        return Projection("depth_spread", confidence, float(median))
    rows, cols = frame.cells(sel)
    lr, lc = grid.to_local(rows, cols)
    inside = grid.in_bounds(lr, lc)
    inlier = np.zeros(sel.size, dtype=bool)
    inlier[inside] = explored[lr[inside], lc[inside]]
    if inlier.mean() < cfg.min_inlier_fraction:
        return Projection("outside_map", confidence, float(median))
    hit = np.zeros(grid.rows * grid.cols, dtype=bool)
    hit[lr[inlier] * grid.cols + lc[inlier]] = True
    flat = np.flatnonzero(hit)  # each cell once, by row then column
    r, c = grid.to_lattice(flat // grid.cols, flat % grid.cols)
    return Projection("accepted", confidence, float(median), r, c)


def quantiles(x: np.ndarray, qs: tuple[float, ...]) -> list[float]:
    """``np.percentile``'s default (linear) quantiles from one partial sort instead of a full one."""
    n = x.size
    pos = [q * (n - 1) for q in qs]
    idx = sorted({int(np.floor(p)) for p in pos} | {min(n - 1, int(np.floor(p)) + 1) for p in pos})
    part = np.partition(x, idx)
    out = []
    for p in pos:
        lo = int(np.floor(p))
        hi = min(n - 1, lo + 1)
        out.append(float(part[lo] + (part[hi] - part[lo]) * (p - lo)))
    return out


class GoalProjector:
    def __init__(self, geometry: MapGeometry, cfg: ProjectorConfig, clock: Clock | None = None):
        self.geometry = geometry
        self.grid = geometry.lattice
        self.cfg = cfg
        self.store = TileStore(geometry.tile, {"evidence": Layer(np.float32, 0.0)}, geometry.limit, clock)
        self.candidates = CandidateIndex(self.store, cfg.map_threshold)

    def reset(self) -> None:
        """Goal evidence belongs to one goal: its tiles are dropped (the version clock moves on)."""
        self.store.clear()

    def update(
        self,
        frame: ProjectedFrame,
        detections: list[tuple[np.ndarray, float]] | None,
        explored: tuple[Rect, np.ndarray] | None,
    ) -> list[Projection]:
        """``detections``: (strided mask, confidence) pairs; None when the detector did not run.

        An empty list means the detector ran and saw nothing, so evidence in view decays.
        ``explored``: the frame's window and its explored layer (from the occupancy update).
        """
        if detections is None:
            return []
        if explored is None:
            grid, exp = self.geometry.window((0, 0, 0, 0)), np.zeros((0, 0), dtype=bool)
        else:
            grid, exp = self.geometry.window(explored[0]), explored[1]
        results = [check_detection(self.cfg, frame, m, c, exp, grid) for m, c in detections]
        accepted = [res for res in results if res.accepted]
        view = frame.view  # accepted cells are explored cells of this view
        if view is None:
            return results
        rect, in_view, obstacles = view
        # Only where evidence exists (its tiles) or is added can anything change.
        t = self.store.tile
        work = None
        for k in self._tiles_over(rect):
            work = union(work, (k[0] * t, k[0] * t + t, k[1] * t, k[1] * t + t))
        for res in accepted:
            work = union(
                work,
                (int(res.rows.min()), int(res.rows.max()) + 1, int(res.cols.min()), int(res.cols.max()) + 1),
            )
        work = intersect(work, rect) if work is not None else None
        if work is None:
            return results  # nothing to add, and no evidence in view to decay
        r0, c0 = work[0], work[2]
        sl = (slice(r0 - rect[0], work[1] - rect[0]), slice(c0 - rect[2], work[3] - rect[2]))
        win = self.store.read(work)["evidence"]
        seen = np.zeros(win.shape, dtype=bool)
        for res in accepted:
            seen[res.rows - r0, res.cols - c0] = True
        decayed = (in_view[sl] | obstacles[sl]) & ~seen & (win > 0)
        win[decayed] *= np.float32(self.cfg.decay_rate)
        for res in accepted:
            rr, cc = res.rows - r0, res.cols - c0
            win[rr, cc] = 1.0 - (1.0 - win[rr, cc]) * (1.0 - np.float32(res.confidence))
        self.store.write(work, {"evidence": win}, seen | decayed)
        return results

    def _tiles_over(self, rect: Rect):
        tiles = self.store.tiles
        return (k for k in self.store.keys_over(rect) if k in tiles)

    def candidate_cells(self) -> tuple[np.ndarray, np.ndarray]:
        """Lattice (rows, cols) of the goal candidates: evidence at or above the map threshold."""
        return self.candidates.cells()

    def evidence(self, rect: Rect) -> np.ndarray:
        return self.store.read(rect)["evidence"]

    def nearest_candidate(self, pose: Pose2D) -> tuple[float, float, float] | None:
        """(x, y, distance) of the closest goal-candidate cell centre, or None."""
        return nearest_cell(self.candidate_cells(), self.grid, pose.x, pose.y)

    def projection_distance(self, pose: Pose2D) -> float | None:
        """Distance from the robot to the nearest goal candidate: what DistGate checks."""
        nearest = self.nearest_candidate(pose)
        return None if nearest is None else nearest[2]


class CandidateIndex:
    """The goal-candidate cells of one evidence store, recomputed only for tiles whose version
    changed (the stop gate asks every step; evidence changes only where a detection landed)."""

    def __init__(self, store: TileStore, threshold: float):
        self.store = store
        self.threshold = threshold
        self._tiles: dict = {}
        self._version: int | None = None
        self._cells = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))

    def cells(self) -> tuple[np.ndarray, np.ndarray]:
        """Lattice (rows, cols) at or above the threshold, sorted by row, then column."""
        store = self.store
        if self._version == store.version:
            return self._cells
        t = store.tile
        fresh = {}
        for key, tile in store.tiles.items():
            v = store.versions.get(key)
            hit = self._tiles.get(key)
            if hit is None or hit[0] != v:
                flat = np.flatnonzero(tile["evidence"].ravel() >= self.threshold)
                cells = np.empty((flat.size, 2), dtype=np.int64)
                cells[:, 0] = flat // t + key[0] * t
                cells[:, 1] = flat % t + key[1] * t
                hit = (v, cells)
            fresh[key] = hit
        self._tiles = fresh
        parts = [cells for _, cells in fresh.values() if cells.size]
        self._cells = merge_cells(parts, disjoint=True)
        self._version = store.version
        return self._cells


def merge_cells(parts: list[np.ndarray], disjoint: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Union of (n, 2) lattice cell arrays as (rows, cols), sorted by row, then column
    (``disjoint``: the parts share no cell, e.g. different tiles of one store)."""
    if not parts:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty.copy()
    cells = np.concatenate(parts)
    r, c = cells[:, 0], cells[:, 1]
    c0, width = int(c.min()), int(c.max() - c.min()) + 1
    key = (r - int(r.min())) * width + (c - c0)
    if disjoint:
        order = np.argsort(key, kind="stable")
        return r[order], c[order]
    key = np.unique(key)
    return key // width + int(r.min()), key % width + c0


def nearest_cell(
    cells: tuple[np.ndarray, np.ndarray], grid: GridSpec, x: float, y: float
) -> tuple[float, float, float] | None:
    """(x, y, distance) of the centre of the lattice cell (of ``cells``) nearest to (x, y), or None."""
    rows, cols = cells
    if rows.size == 0:
        return None
    cx, cy = grid.lattice_to_world(rows, cols)
    d = np.hypot(cx - x, cy - y)
    k = int(np.argmin(d))
    return float(cx[k]), float(cy[k]), float(d[k])


def fuse_evidence(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Multi-agent merge of goal evidence: element-wise max, like the occupancy merge."""
    return np.maximum(a, b)
