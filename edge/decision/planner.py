"""FMM planner on the traversible map (SemExp-style), with distance-field reuse.

Sizes are configured in metres and derived in cells here. ``plan`` returns a short-term goal a
few cells ahead on the geodesic to the goal set, or says the goal is reached or unreachable.
Reuse: a distance field stays valid for the agent while the goal set is the same and no cell
within the agent's current geodesic distance (the only region a shortest path from the agent,
or any shortcut, can pass through) changed traversibility.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import skfmm

UNREACHABLE = np.inf


def dilation_radius_cells(robot_radius_m: float, resolution_m: float) -> int:
    """Cells of inflation around obstacles: 0.17 m at 0.05 m gives 3, the paper's 7x7 kernel."""
    return max(0, round(robot_radius_m / resolution_m))


def inflate(obstacle: np.ndarray, radius_cells: int) -> np.ndarray:
    """Obstacles grown by a square kernel of side 2r+1 (MORPH_RECT, as the reference planner)."""
    if radius_cells <= 0:
        return obstacle.copy()
    k = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * radius_cells + 1, 2 * radius_cells + 1))
    return cv2.dilate(obstacle.astype(np.uint8), k).astype(bool)


def traversible_map(
    obstacle: np.ndarray,
    explored: np.ndarray,
    radius_cells: int,
    unknown_is_free: bool,
    keep_free: np.ndarray | None = None,
) -> np.ndarray:
    """Free (and, for frontier goals, unknown) cells not within ``radius_cells`` of an obstacle.

    ``keep_free`` (e.g. the visited footprint) is forced traversible: the robot stood there.
    """
    trav = ~inflate(obstacle, radius_cells)
    if not unknown_is_free:
        trav &= explored
    if keep_free is not None:
        trav |= keep_free & ~obstacle
    return trav


def distance_field(traversible: np.ndarray, goal: np.ndarray, region: np.ndarray | None = None) -> np.ndarray:
    """Geodesic distance in cells from every traversible cell to the goal set; inf where unreachable.

    ``region``: optional bool mask; the march runs only on its bounding box (cells outside are
    treated as blocked), which is what keeps skfmm's cost proportional to the mapped area.
    """
    goal = goal & traversible
    out = np.full(traversible.shape, UNREACHABLE)
    if not goal.any():
        return out
    if region is None:
        box = (slice(0, traversible.shape[0]), slice(0, traversible.shape[1]))
    else:
        rows, cols = np.nonzero(region | goal)
        box = (slice(int(rows.min()), int(rows.max()) + 1), slice(int(cols.min()), int(cols.max()) + 1))
    trav, g = traversible[box], goal[box]
    phi = np.ma.MaskedArray(np.where(g, 0.0, 1.0), mask=~trav)
    try:
        d = skfmm.distance(phi, dx=1.0)
    except ValueError:  # skfmm refuses a field without a zero contour inside the mask
        return out
    sub = np.where(np.ma.getmaskarray(d), UNREACHABLE, np.ma.getdata(d))
    sub[g] = 0.0
    # skfmm leaves regions without a path to the goal at their (meaningless) initial value.
    sub[~_connected_to(g, trav)] = UNREACHABLE
    out[box] = sub
    return out


def planning_region(explored: np.ndarray, start: tuple[int, int], margin: int) -> np.ndarray:
    """The bounding box of the explored cells (plus the goal) and the agent, grown by ``margin``
    cells: where paths are worth searching."""
    rows = np.flatnonzero(explored.any(axis=1))
    cols = np.flatnonzero(explored.any(axis=0))
    r0, r1 = (min(rows[0], start[0]), max(rows[-1], start[0])) if rows.size else (start[0], start[0])
    c0, c1 = (min(cols[0], start[1]), max(cols[-1], start[1])) if cols.size else (start[1], start[1])
    h, w = explored.shape
    out = np.zeros_like(explored)
    out[max(0, r0 - margin) : min(h, r1 + margin + 1), max(0, c0 - margin) : min(w, c1 + margin + 1)] = True
    return out


def disk_kernel(radius_cells: float) -> np.ndarray:
    """Cells whose centre lies within ``radius_cells`` of the centre cell (uint8, for cv2)."""
    r = int(np.floor(radius_cells))
    k = np.arange(-r, r + 1)
    return ((k[:, None] ** 2 + k[None, :] ** 2) <= radius_cells**2).astype(np.uint8)


def _connected_to(goal: np.ndarray, traversible: np.ndarray) -> np.ndarray:
    _, labels = cv2.connectedComponents(traversible.astype(np.uint8), connectivity=8)
    ids = np.unique(labels[goal])
    ids = ids[ids > 0]
    return np.isin(labels, ids)


@dataclass(frozen=True)
class PlanResult:
    """``stg``: short-term goal cell; ``reached``: within the stop threshold; ``reachable``: a path exists."""

    stg: tuple[int, int] | None
    reached: bool
    reachable: bool
    distance_cells: float
    reused: bool
    dilation_cells: int


class FMMPlanner:
    """Per-agent planner state: only the cached distance field (no class-level state).

    ``footprint_cells``: the robot's radius in cells. A short-term goal whose centre would be
    closer than that to an obstacle the planner was given is not chosen while another candidate
    that makes progress keeps the radius (inflation may have been relaxed to find a path at all,
    so a path may pass closer than the footprint; its waypoints should not).
    """

    def __init__(
        self,
        step_size_cells: int,
        stop_threshold_cells: int,
        dilation_cells: int,
        min_dilation_cells: int,
        margin_cells: int = 10,
        footprint_cells: float = 0.0,
    ):
        self.margin = margin_cells
        self.step = step_size_cells
        self.stop = stop_threshold_cells
        self.dilation = dilation_cells
        self.min_dilation = min(min_dilation_cells, dilation_cells)
        self.footprint = float(footprint_cells)
        self._foot_kernel = disk_kernel(self.footprint) if self.footprint > 0 else None
        # goal key, crop origin, trav, field, dilation
        self._cache: tuple[bytes, tuple[int, int], np.ndarray, np.ndarray, int] | None = None
        self.fmm_calls = 0
        r = np.arange(-self.step, self.step + 1)
        self._ring = (r[:, None] ** 2 + r[None, :] ** 2) <= self.step**2

    def reset(self) -> None:
        """Forget the cached distance field (the agent's own obstacles changed, or a new goal)."""
        self._cache = None

    def plan(
        self,
        start: tuple[int, int],
        goal: np.ndarray,
        obstacle: np.ndarray,
        explored: np.ndarray,
        unknown_is_free: bool,
        keep_free: np.ndarray | None = None,
        origin: tuple[int, int] = (0, 0),
        goal_key: bytes | None = None,
    ) -> PlanResult:
        """Plan from ``start`` to the goal set, relaxing the inflation until a path exists.

        All arrays are one crop of the map whose lattice corner is ``origin``; ``goal_key``
        identifies the goal set independently of the crop (default: the mask's bits), so a field
        computed on one crop is reused on a moved or grown crop of the same goal.
        """
        region = planning_region(explored | goal, start, self.margin)
        key = (
            goal_key
            if goal_key is not None
            else np.packbits(goal).tobytes() + bytes(str(goal.shape), "ascii")
        )
        for dil in range(self.dilation, self.min_dilation - 1, -1):
            trav = traversible_map(obstacle, explored, dil, unknown_is_free, keep_free)
            trav[start] = True  # the robot's own cell
            trav &= region
            field, reused = self._field(goal, trav, dil, start, origin, key)
            d0 = field[start]
            if np.isfinite(d0):
                return self._step_from(start, field, reused, dil, obstacle)
        return PlanResult(None, False, False, UNREACHABLE, False, self.min_dilation)

    def _field(self, goal, trav, dil: int, start: tuple[int, int], origin: tuple[int, int], key: bytes):
        reused = self._reuse(trav, dil, start, origin, key)
        if reused is not None:
            self._cache = (key, origin, trav, reused, dil)
            return reused, True
        field = distance_field(trav, goal, trav)
        self.fmm_calls += 1
        self._cache = (key, origin, trav, field, dil)
        return field, False

    def _reuse(self, trav, dil: int, start, origin, key) -> np.ndarray | None:
        """The cached field on this crop, if no traversibility change (including cells the crop
        gained) lies within the agent's geodesic distance: only there can a shorter path pass."""
        if self._cache is None:
            return None
        c_key, c_origin, c_trav, c_field, c_dil = self._cache
        if c_key != key or c_dil != dil:
            return None
        dr, dc = origin[0] - c_origin[0], origin[1] - c_origin[1]  # this crop's corner, cached coords
        h, w = trav.shape
        ch, cw = c_trav.shape
        sr, sc = start[0] + dr, start[1] + dc
        if not (0 <= sr < ch and 0 <= sc < cw):
            return None
        d0 = c_field[sr, sc]
        if not np.isfinite(d0):
            return None
        r0, r1, c0, c1 = max(0, -dr), min(h, ch - dr), max(0, -dc), min(w, cw - dc)
        if r0 >= r1 or c0 >= c1:
            return None
        changed = trav.copy()  # cells the crop gained count as changed where traversible
        changed[r0:r1, c0:c1] = trav[r0:r1, c0:c1] != c_trav[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
        pts = np.argwhere(changed)
        if pts.size and np.hypot(pts[:, 0] - start[0], pts[:, 1] - start[1]).min() <= d0 + 2.0:
            return None
        if dr == 0 and dc == 0 and (h, w) == (ch, cw):
            return c_field
        field = np.full(trav.shape, UNREACHABLE)
        field[r0:r1, c0:c1] = c_field[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
        return field

    def _step_from(
        self, start: tuple[int, int], field: np.ndarray, reused: bool, dil: int, obstacle: np.ndarray
    ) -> PlanResult:
        d0 = float(field[start])
        if d0 <= self.stop:
            return PlanResult(start, True, True, d0, reused, dil)
        r0, c0 = start
        s = self.step
        h, w = field.shape
        rr0, rr1, cc0, cc1 = max(0, r0 - s), min(h, r0 + s + 1), max(0, c0 - s), min(w, c0 + s + 1)
        win = field[rr0:rr1, cc0:cc1]
        ring = self._ring[rr0 - (r0 - s) : rr1 - (r0 - s), cc0 - (c0 - s) : cc1 - (c0 - s)]
        cand = np.where(ring, win, UNREACHABLE)
        if self._foot_kernel is not None:
            clear = self._clear(obstacle, (rr0, rr1, cc0, cc1))
            kept = np.where(clear, cand, UNREACHABLE)
            if np.min(kept) < d0:  # some candidate keeps the footprint and makes progress
                cand = kept
        k = int(np.argmin(cand))  # first minimum in raster order: deterministic
        kr, kc = divmod(k, cand.shape[1])
        if not cand[kr, kc] < d0:
            return PlanResult(None, False, True, d0, reused, dil)
        return PlanResult((rr0 + kr, cc0 + kc), False, True, d0, reused, dil)

    def _clear(self, obstacle: np.ndarray, rect: tuple[int, int, int, int]) -> np.ndarray:
        """Cells of ``rect`` whose centre is at least the footprint away from every obstacle."""
        k = self._foot_kernel.shape[0] // 2
        r0, r1, c0, c1 = rect
        h, w = obstacle.shape
        R0, R1, C0, C1 = max(0, r0 - k), min(h, r1 + k), max(0, c0 - k), min(w, c1 + k)
        near = cv2.dilate(obstacle[R0:R1, C0:C1].astype(np.uint8), self._foot_kernel, borderValue=0)
        return near[r0 - R0 : r1 - R0, c0 - C0 : c1 - C0] == 0

    def reach_from(
        self, start: tuple[int, int], obstacle: np.ndarray, explored: np.ndarray, keep_free: np.ndarray | None
    ) -> np.ndarray:
        """Geodesic distance from the agent (unknown as free).

        Inflation is relaxed while it boxes the agent in: the largest inflation is used whose
        connected space around the agent is at least half of what the smallest one allows (an
        agent beside furniture must not conclude that the whole flat is out of reach).
        """
        me = np.zeros(obstacle.shape, dtype=bool)
        me[start] = True
        region = planning_region(explored, start, self.margin)
        levels = []
        for dil in range(self.dilation, self.min_dilation - 1, -1):
            trav = traversible_map(obstacle, explored, dil, True, keep_free)
            trav[start] = True
            trav &= region
            _, labels = cv2.connectedComponents(trav.astype(np.uint8), connectivity=8)
            levels.append((trav, int((labels == labels[start]).sum())))
        most = max(size for _, size in levels)
        trav = next(t for t, size in levels if size >= 0.5 * most)
        self.fmm_calls += 1
        return distance_field(trav, me, trav)
