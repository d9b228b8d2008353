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
        # The largest grids (rows, cols) given so far, read-only, for tests and benchmarks: the
        # crops plans were given (their distance fields are marched or reused on them), and the
        # crops reach_from was given (marched at full resolution or on blocks).
        self.largest_plan_grid = (0, 0)
        self.largest_reach_grid = (0, 0)
        self._towards_best = UNREACHABLE  # the exits' cost behind the cached field (plan_towards)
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
        self.largest_plan_grid = _larger(self.largest_plan_grid, obstacle.shape)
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

    def plan_towards(
        self,
        start: tuple[int, int],
        cost: np.ndarray,
        tolerance: float,
        obstacle: np.ndarray,
        explored: np.ndarray,
        keep_free: np.ndarray | None,
        origin: tuple[int, int],
        goal_key: bytes,
    ) -> tuple[PlanResult, float]:
        """Plan to the best of several exits: the cells with finite ``cost`` (a coarse distance
        beyond them) that the agent can reach in this crop, within ``tolerance`` of the lowest
        such cost. Returns (plan, that lowest cost); unreachable when no exit is connected."""
        self.largest_plan_grid = _larger(self.largest_plan_grid, obstacle.shape)
        region = planning_region(explored | np.isfinite(cost), start, self.margin)
        cache = self._cache
        if cache is not None and cache[0].startswith(goal_key) and cache[1] == origin:
            # The exits chosen last time, if their field still holds (no labelling needed).
            trav = traversible_map(obstacle, explored, cache[4], True, keep_free)
            trav[start] = True
            trav &= region
            field = self._reuse(trav, cache[4], start, origin, cache[0])
            if field is not None and np.isfinite(field[start]):
                self._cache = (cache[0], origin, trav, field, cache[4])
                return self._step_from(start, field, True, cache[4], obstacle), self._towards_best
        for dil in range(self.dilation, self.min_dilation - 1, -1):
            trav = traversible_map(obstacle, explored, dil, True, keep_free)
            trav[start] = True
            trav &= region
            _, labels = cv2.connectedComponents(trav.astype(np.uint8), connectivity=8)
            mine = labels == labels[start]
            exits = mine & np.isfinite(cost)
            if not exits.any():
                continue
            best = float(cost[exits].min())
            goal = exits & (cost <= best + tolerance)
            # The exit set moves a little with every change to the map along the window's border;
            # it is the same goal while its extent (to 8 cells) is.
            rows, cols = np.nonzero(goal)
            extent = np.array([rows.min(), rows.max(), cols.min(), cols.max()]) // 8
            field, reused = self._field(goal, trav, dil, start, origin, goal_key + extent.tobytes())
            if np.isfinite(field[start]):
                self._towards_best = best
                return self._step_from(start, field, reused, dil, obstacle), best
        return PlanResult(None, False, False, UNREACHABLE, False, self.min_dilation), UNREACHABLE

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
        """The cached field on this crop, if it still gives the shortest path from the agent.

        Only cells within the agent's geodesic distance d0 matter (a shorter path or any shortcut
        stays inside that disk). Among those, a cell that became traversible (or that the crop
        gained) may open a shortcut: recompute. A cell that became blocked matters only if the
        path the field leads along now crosses it: otherwise the path is as short as it was, and
        the blocked cells are removed from the field so that it never leads through them.
        """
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
        if pts.size:
            dist = np.hypot(pts[:, 0] - start[0], pts[:, 1] - start[1])
            keep = dist <= d0 + 2.0
            pts, dist = pts[keep], dist[keep]
            opened = trav[pts[:, 0], pts[:, 1]]
            # The footprint the robot stands on is always traversible (visited): that it opens
            # as the robot moves cannot shorten the way from where the robot already is.
            if (opened & (dist > self.footprint + 1.5)).any():
                return None  # something opened near the agent: a shorter path may exist
            pts = pts[~opened]
        if dr == 0 and dc == 0 and (h, w) == (ch, cw):
            field = c_field.copy() if pts.size else c_field
        else:
            field = np.full(trav.shape, UNREACHABLE)
            field[r0:r1, c0:c1] = c_field[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
        if pts.size:
            field[pts[:, 0], pts[:, 1]] = UNREACHABLE
            if not self._path_clear(field, start, float(d0), pts):
                return None
        return field

    def _path_clear(self, field: np.ndarray, start: tuple[int, int], d0: float, blocked: np.ndarray) -> bool:
        """Does the path the field leads along (its short-term goals, joined) avoid ``blocked``?"""
        mask = np.zeros(field.shape, dtype=bool)
        mask[blocked[:, 0], blocked[:, 1]] = True
        pos, d = start, d0
        for _ in range(int(d0 / max(self.step, 1)) * 2 + 8):
            if d <= self.stop:
                return True
            nxt = self._best_in_ring(field, pos)
            if nxt is None or not field[nxt] < d:
                return False  # the field no longer leads anywhere from here
            # Hops are at most ``step`` cells and a blocked patch is a whole inflated obstacle
            # (at least 2 * dilation + 1 cells across): its end and its midpoint suffice.
            mid = ((pos[0] + nxt[0]) // 2, (pos[1] + nxt[1]) // 2)
            if mask[nxt] or mask[mid]:
                return False
            pos, d = nxt, float(field[nxt])
        return True

    def _best_in_ring(self, field: np.ndarray, pos: tuple[int, int]) -> tuple[int, int] | None:
        r0, c0 = pos
        s = self.step
        h, w = field.shape
        rr0, rr1, cc0, cc1 = max(0, r0 - s), min(h, r0 + s + 1), max(0, c0 - s), min(w, c0 + s + 1)
        ring = self._ring[rr0 - (r0 - s) : rr1 - (r0 - s), cc0 - (c0 - s) : cc1 - (c0 - s)]
        cand = np.where(ring, field[rr0:rr1, cc0:cc1], UNREACHABLE)
        k = int(np.argmin(cand))
        kr, kc = divmod(k, cand.shape[1])
        return None if not np.isfinite(cand[kr, kc]) else (rr0 + kr, cc0 + kc)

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
        self,
        start: tuple[int, int],
        obstacle: np.ndarray,
        explored: np.ndarray,
        keep_free: np.ndarray | None,
        coarse_factor: int = 1,
    ) -> np.ndarray:
        """Geodesic distance from the agent (unknown as free).

        Inflation is relaxed while it boxes the agent in: the largest inflation is used whose
        connected space around the agent is at least half of what the smallest one allows (an
        agent beside furniture must not conclude that the whole flat is out of reach).
        ``coarse_factor`` > 1 marches on blocks of that many cells a side (a large area at the
        cost of a small one), then gives every traversible cell its block's distance.
        """
        self.largest_reach_grid = _larger(self.largest_reach_grid, obstacle.shape)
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
        if coarse_factor <= 1:
            return distance_field(trav, me, trav)
        f = coarse_factor
        coarse = block_any(trav, f)
        goal = np.zeros_like(coarse)
        goal[start[0] // f, start[1] // f] = True
        field = upsample(distance_field(coarse, goal, coarse) * f, f, trav.shape)
        field[~trav] = UNREACHABLE
        return field


def _larger(a: tuple[int, int], b: tuple[int, ...]) -> tuple[int, int]:
    return max(a[0], b[0]), max(a[1], b[1])


def block_any(mask: np.ndarray, factor: int) -> np.ndarray:
    """Blocks of ``factor`` x ``factor`` cells that hold a true cell (the last ones padded).

    For traversibility this is the optimistic reading: inflation already makes every wall a
    band at least two blocks thick, so nothing leaks through, and a door that leaves one free
    cell across stays open."""
    f = factor
    h, w = mask.shape
    H, W = -(-h // f), -(-w // f)
    padded = np.zeros((H * f, W * f), dtype=bool)
    padded[:h, :w] = mask
    return padded.reshape(H, f, W, f).any(axis=(1, 3))


def upsample(coarse: np.ndarray, factor: int, shape: tuple[int, int]) -> np.ndarray:
    """Each block's value on its cells, cropped to ``shape``."""
    return np.repeat(np.repeat(coarse, factor, axis=0), factor, axis=1)[: shape[0], : shape[1]]
