"""Motion: from "go to this goal set" to one action, without ever pushing against a wall.

Planning is FMM on the box around the agent and its goal (``fmm.crop_margin_m``) within the
explored bounding box, retried once on the whole explored area when the goal is unreachable there.
A crop larger than the local window (``fmm.local_window_m``) is not marched at full resolution:
the plan runs in the window around the agent towards the cells on its border that a coarse field
over the explored area (``coarse``) says are nearest the goal.

The forward guard: a FORWARD whose landing would put the footprint into a known obstacle (mapped,
or a collision mark, ``marks``) or that repeats the one just blocked is replaced by a turn to the
nearest clear heading, and that heading is kept while the agent stays on the spot. A blocked
FORWARD marks the cells ahead and drops the cached distance field.

Beyond the map's hard limit nothing is mapped: the agent heads back towards the mapped square.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np

from edge.decision.actions import Action, action_towards, wrap_angle
from edge.decision.coarse import CoarseField, CoarseTiles
from edge.decision.marks import BodyMarks
from edge.decision.planner import FMMPlanner, PlanResult, dilation_radius_cells
from edge.decision.shared_map import MapCrop, SharedMap
from edge.decision.state import Cell, point
from edge.geometry.transforms import Pose2D
from edge.mapping.tiles import Rect, grow, intersect, union

if TYPE_CHECKING:  # the config only as a type: at run time, geometry, mapping and decision alone
    from edge.config.schema import EdgeConfig


class Motion:
    """The agent's planner, its own obstacles and its forward guard. ``blocked``: the last FORWARD
    did not move (``moved``)."""

    def __init__(self, cfg: EdgeConfig, grid, geometry):
        self.cfg, self.grid = cfg, grid
        res = cfg.map.resolution_m
        k = cfg.fmm.dilation_kernel_cells
        dil = (k - 1) // 2 if k is not None else dilation_radius_cells(cfg.nav.robot_radius_m, res)
        self.planner = FMMPlanner(
            cfg.fmm.step_size_cells,
            cfg.fmm.stop_threshold_cells,
            dil,
            cfg.fmm.min_dilation_cells,
            footprint_cells=cfg.nav.robot_radius_m / res,
        )
        self.marks = BodyMarks(cfg, grid, geometry)
        self.blocked = False
        self.geometry = geometry  # the lattice and its hard limit
        self.turn = math.radians(cfg.nav.turn_deg)
        self.crop_margin = max(1, round(cfg.fmm.crop_margin_m / res))
        self.local_cells = max(16, round(cfg.fmm.local_window_m / res))
        self.window: Rect | None = None  # the local full-resolution window for far goals
        self.guide: CoarseField | None = None
        self.coarse = CoarseTiles(cfg.map.tile_cells, cfg.fmm.coarse_factor, self.planner.min_dilation)
        self.veto: tuple[tuple[float, float], float] | None = None  # (where, the heading chosen instead)

    def start_goal(self) -> None:
        self.planner.reset()
        self.guide = None
        self.window = None

    def replan(self) -> None:
        """Drop the cached distance field (the target or the obstacles changed)."""
        self.planner.reset()

    # --- what the last motion did ----------------------------------------------------------

    def moved(self, last_action: Action | None, last: Pose2D | None, pose: Pose2D) -> bool:
        """The agent is at ``pose`` after ``last_action`` from ``last``: a FORWARD that did not
        move marks a collision ahead; the body swept the way. Returns ``blocked``."""
        self.blocked = False
        if last_action == Action.FORWARD and last is not None:
            moved = math.hypot(pose.x - last.x, pose.y - last.y)
            self.blocked = moved < self.cfg.nav.collision_threshold_m
            if self.blocked:
                self.marks.mark_collision(pose)
                self.planner.reset()  # the agent's obstacles changed: a reused distance field is stale
        if self.marks.mark_swept(last, pose):
            self.planner.reset()  # a mark there stopped counting: a reused distance field is stale
        return self.blocked

    def obstacles(self, crop: MapCrop, limit: bool = True) -> np.ndarray:
        return self.marks.obstacles(crop, limit)

    def has_marks(self) -> bool:
        return self.marks.any()

    def forget_marks_near(self, cell: Cell, radius_m: float) -> None:
        if self.marks.forget_near(cell, radius_m):
            self.planner.reset()

    # --- planning --------------------------------------------------------------------------

    def region(self, shared: SharedMap, extra: Rect) -> Rect:
        """The explored bounding box with ``extra`` (agent, goal), grown by the planner's margin:
        where paths and frontiers are worth searching."""
        return grow(union(shared.bounds, extra), self.planner.margin)

    def fits(self, rect: Rect) -> bool:
        return rect[1] - rect[0] <= self.local_cells and rect[3] - rect[2] <= self.local_cells

    def reach(self, crop: MapCrop, start: Cell, factor: int) -> np.ndarray:
        """Geodesic distance from the agent over ``crop`` (blocks of ``factor`` cells)."""
        obstacles = self.obstacles(crop)
        return self.planner.reach_from(crop.local(start), obstacles, crop.explored, crop.visited, factor)

    def plan(
        self, start: Cell, goal_rect: Rect, goal_mask, key: bytes, shared: SharedMap, step: int, trace
    ) -> PlanResult:
        """Plan on the crop around the agent and its goal; if the goal is unreachable there, once
        more on the whole explored area. Crops larger than the local window are not marched at
        full resolution: the plan follows the coarse field instead (``_guided``).
        ``goal_mask(crop)`` rasterises the goal set on a crop; ``step``: the goal's step count."""
        region = self.region(shared, union(point(start), goal_rect))
        rect = intersect(grow(union(point(start), goal_rect), self.crop_margin), region)
        guided = False
        if self.fits(rect):
            plan = self._plan_on(start, rect, goal_mask, key, shared)
            if not plan.reachable and rect != region:
                if self.fits(region):
                    plan, rect = self._plan_on(start, region, goal_mask, key, shared), region
                else:
                    (plan, rect), guided = (
                        self._guided(start, goal_rect, goal_mask, key, shared, region, step),
                        True,
                    )
        else:
            (plan, rect), guided = self._guided(start, goal_rect, goal_mask, key, shared, region, step), True
        trace["plan"] = {
            "dist": plan.distance_cells if math.isfinite(plan.distance_cells) else None,
            "stg": None if plan.stg is None else list(plan.stg),
            "reached": plan.reached,
            "reused": plan.reused,
            "dilation": plan.dilation_cells,
            "crop": [rect[1] - rect[0], rect[3] - rect[2]],
        }
        if guided:
            trace["plan"]["guided"] = True
        return plan

    def _guided(
        self, start: Cell, goal_rect: Rect, goal_mask, key: bytes, shared: SharedMap, region: Rect, step: int
    ):
        """A far goal: full resolution only in a local window around the agent, towards the cells
        on its border that the coarse field over the explored area says are nearest the goal.
        Returns (plan, the rect planned on)."""
        window = self._local_window(start, region)
        if intersect(goal_rect, window) is not None:
            plan = self._plan_on(start, window, goal_mask, key, shared)
            if plan.reachable:
                return plan, window
        guide = self._coarse_guide(key, region, goal_rect, goal_mask, shared, step)
        for _ in range(2):
            crop = shared.crop(window)
            cost = guide.sample(window)
            inner = cost[2:-2, 2:-2]
            inner[...] = np.inf  # exits are the two outer rows and columns of the window
            ekey = key + b"exit" + np.array([*window, guide.made_at], dtype=np.int64).tobytes()
            plan, best = self.planner.plan_towards(
                crop.local(start),
                cost,
                1.5 * self.cfg.fmm.coarse_factor,
                self.obstacles(crop),
                crop.explored,
                crop.visited,
                (window[0], window[2]),
                ekey,
            )
            if plan.reachable and not plan.reached:
                stg = None if plan.stg is None else (plan.stg[0] + window[0], plan.stg[1] + window[2])
                return dataclasses.replace(plan, stg=stg, distance_cells=plan.distance_cells + best), window
            self.window = None  # at the border already (or cut off): re-centre and try once more
            window = self._local_window(start, region)
        return self._plan_on(start, region, goal_mask, key, shared), region  # rare: full resolution

    def _local_window(self, start: Cell, region: Rect) -> Rect:
        """The full-resolution window around the agent; kept (so its distance field can be reused)
        until the agent is within a quarter of a side of its border."""
        w, q = self.window, self.local_cells // 4
        if w is not None and w[0] + q <= start[0] < w[1] - q and w[2] + q <= start[1] < w[3] - q:
            return w
        h = self.local_cells // 2
        self.window = intersect((start[0] - h, start[0] + h, start[1] - h, start[1] + h), region)
        return self.window

    def _coarse_guide(
        self, key: bytes, region: Rect, goal_rect: Rect, goal_mask, shared: SharedMap, step: int
    ) -> CoarseField:
        """Distances to the goal over the explored area on blocks of ``fmm.coarse_factor`` cells,
        recomputed for a new goal or every ``fmm.global_replan_steps`` steps (and then only for
        the tiles that changed)."""
        g = self.guide
        if g is not None and g.key == key and step - g.made_at < self.cfg.fmm.global_replan_steps:
            return g
        crop = shared.crop(goal_rect)
        rows, cols = np.nonzero(goal_mask(crop))
        goal = (rows + goal_rect[0], cols + goal_rect[2])
        own = [self.marks.collisions]
        self.guide = self.coarse.field(shared, region, self.obstacles, own, goal, key, step)
        self.planner.fmm_calls += 1
        return self.guide

    def _plan_on(self, start: Cell, rect: Rect, goal_mask, key: bytes, shared: SharedMap) -> PlanResult:
        crop = shared.crop(rect)
        plan = self.planner.plan(
            crop.local(start),
            goal_mask(crop),
            self.obstacles(crop),
            crop.explored,
            True,
            crop.visited,
            origin=(rect[0], rect[2]),
            goal_key=key,
        )
        if plan.stg is None:
            return plan
        return dataclasses.replace(plan, stg=(plan.stg[0] + rect[0], plan.stg[1] + rect[2]))

    # --- actions ---------------------------------------------------------------------------

    def move(self, pose: Pose2D, plan: PlanResult, shared: SharedMap, trace) -> Action:
        """Towards the plan's short-term goal."""
        x, y = self.grid.lattice_to_world(*plan.stg)
        bearing = math.atan2(float(y) - pose.y, float(x) - pose.x)
        return self.head(pose, bearing, shared, trace)

    def head(self, pose: Pose2D, bearing: float, shared: SharedMap, trace) -> Action:
        """Turn towards ``bearing``, or FORWARD when facing it (guarded)."""
        return self.guard(action_towards(pose.yaw, bearing, self.turn), pose, bearing, shared, trace)

    def return_inside(self, pose: Pose2D, shared: SharedMap, trace) -> Action:
        """Beyond the hard limit nothing is mapped: head back towards the mapped square."""
        r0, r1, c0, c1 = self.geometry.limit
        g = self.grid
        x0, y0 = g.lattice_to_world(r0, c0)
        x1, y1 = g.lattice_to_world(r1 - 1, c1 - 1)
        tx, ty = min(max(pose.x, float(x0)), float(x1)), min(max(pose.y, float(y0)), float(y1))
        trace["mode"] = "map_limit"
        trace["map_limit"] = "the agent is beyond the map's hard limit (map.max_extent_m): heading back"
        bearing = math.atan2(ty - pose.y, tx - pose.x)
        return self.head(pose, bearing, shared, trace)

    # --- never push against a wall ---------------------------------------------------------

    def guard(self, action: Action, pose: Pose2D, bearing: float, shared: SharedMap, trace) -> Action:
        """A FORWARD into a known obstacle (or repeating the one just blocked) is not sent: the
        agent turns to the nearest heading (to the plan's bearing) whose FORWARD is clear, and
        keeps to that heading while it stays on this spot (with 30 degree turns the plan's bearing
        often lies between a refused heading and the next, and turning straight back would loop)."""
        here = (pose.x, pose.y)
        if self.veto is not None and self.veto[0] != here:
            self.veto = None  # moved on: the refusal was about another spot
        if self.veto is not None and action != Action.STOP:
            err = wrap_angle(self.veto[1] - pose.yaw)
            if abs(err) > self.turn / 2:
                trace["forward_vetoed"] = "turning to the heading chosen after a refusal here"
                return Action.TURN_LEFT if err > 0 else Action.TURN_RIGHT
            if self.forward_refusal(pose, shared) is None:
                trace["forward_vetoed"] = "forward on the heading chosen after a refusal here"
                return Action.FORWARD
            action = Action.FORWARD  # that heading is refused now too: choose again
        if action != Action.FORWARD:
            return action
        why = self.forward_refusal(pose, shared)
        if why is None:
            return action
        heading = self._escape_heading(pose, bearing, shared)
        self.veto = (here, heading)
        trace["forward_vetoed"] = why
        return Action.TURN_LEFT if wrap_angle(heading - pose.yaw) > 0 else Action.TURN_RIGHT

    def _escape_heading(self, pose: Pose2D, bearing: float, shared: SharedMap) -> float:
        """Of the headings a whole number of turns away, the nearest to ``bearing`` whose FORWARD
        keeps the footprint off every known obstacle (else one turn left)."""
        n = max(2, round(2 * math.pi / self.turn))
        ks = [k for k in range(-(n // 2), n // 2 + 1) if k != 0]
        ks.sort(key=lambda k: (abs(wrap_angle(pose.yaw + k * self.turn - bearing)), -k))
        clear = self.cfg.nav.robot_radius_m - self.cfg.map.resolution_m * math.sqrt(0.5)
        for k in ks:
            h = pose.yaw + k * self.turn
            if self.forward_clearance(pose, h, shared) >= clear:
                return h
        return pose.yaw + self.turn

    def forward_refusal(self, pose: Pose2D, shared: SharedMap) -> str | None:
        """Why a FORWARD from ``pose`` must not be sent, or None."""
        if self.blocked:
            return "the last FORWARD from here was blocked"
        radius = self.cfg.nav.robot_radius_m
        clearance = self.forward_clearance(pose, pose.yaw, shared)
        # A mapped obstacle cell's centre lies within half a cell diagonal of the surface that was
        # seen: closer than the radius minus that, the footprint certainly touches it.
        if clearance < radius - self.cfg.map.resolution_m * math.sqrt(0.5):
            return f"an obstacle {clearance:.2f} m from the footprint's path (radius {radius:g} m)"
        return None

    def forward_clearance(self, pose: Pose2D, yaw: float, shared: SharedMap) -> float:
        """Distance from the midpoint and the end of one FORWARD along ``yaw`` to the nearest known
        obstacle cell centre (mapped or a collision mark; the hard limit is not a physical obstacle
        and the planner keeps to it), capped at the radius."""
        nav, g = self.cfg.nav, self.grid
        reach = nav.forward_m + nav.robot_radius_m
        cell = tuple(int(v) for v in g.world_to_lattice(pose.x, pose.y))
        crop = shared.crop(grow(point(cell), math.ceil(reach / g.resolution) + 1))
        rows, cols = np.nonzero(self.obstacles(crop, limit=False))
        if rows.size == 0:
            return nav.robot_radius_m
        x, y = g.lattice_to_world(rows + crop.grid.row0, cols + crop.grid.col0)
        c, s = math.cos(yaw), math.sin(yaw)
        best = nav.robot_radius_m
        for d in (0.5 * nav.forward_m, nav.forward_m):
            px, py = pose.x + c * d, pose.y + s * d
            best = min(best, float(np.min(np.hypot(x - px, y - py))))
        return best
