"""The per-agent step: observation + goal -> action, the one function the robot and the simulator call.

Deterministic for the same observations, config and judge answers: no randomness, time only from
observation stamps, and all state lives on the instance (nothing at class level).

Per step: map the frame; then on the shared map
1. goal candidates (depth-backed detections) -> drive to the nearest reachable one, STOP within
   the stop distance, subject to DistGate and, with ``vlm.confirm_stops``, to the judge's Yes (a
   No holds the spot off for a while: ``confirm``);
2. else a remembered sighting that matches the goal -> drive there (object memory);
3. else explore: every Delta steps (or when the target is reached, vanished or unreachable)
   extract frontiers, score them (UCB ⊕ judge), allocate with the peers' targets, and follow the
   FMM plan to the chosen anchor.

Every cell the agent keeps (targets, blacklist, what this goal has seen, collision marks) is a
lattice cell, so it stays valid however far the map grows. The maps are never read whole: the
planner works on the box around the agent and its goal (``fmm.crop_margin_m``), frontiers are
searched in a window around the agent (``decision.frontier_window_m``), both within the explored
bounding box and retried on the whole explored area when they find nothing.

The agent never pushes against a wall: a FORWARD whose landing would put the footprint into a
known obstacle (mapped, or where an earlier FORWARD was blocked) is replaced by a turn; a blocked
FORWARD marks the cells ahead (but not where the body has been) and drops the cached distance
field; and a stuck detector (no
progress over ``nav.stuck_window_steps`` while motion is wanted) rotates in place to re-map, then
re-plans without the target it was stuck on; moving back and forth between two spots
(``oscillation``) gives the target up at once (goal candidates: for ``nav.goal_hold_steps``).
The trace records each of these.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter, deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from edge.config.schema import EdgeConfig
from edge.decision.actions import Action, action_towards, wrap_angle
from edge.decision.allocator import allocate, reidentify
from edge.decision.coarse import CoarseField, CoarseTiles
from edge.decision.confirm import Refusal, away_from, held_spots
from edge.decision.frontiers import Frontier, extract_frontiers, frontier_mask
from edge.decision.goals import Goal, GoalSession
from edge.decision.judge import FrontierJudge, JudgeAnswer, JudgeRequest, LateAnswer, NoJudge
from edge.decision.late import LatePending, carry_over
from edge.decision.memory import MemoryEntry, ObjectMemory
from edge.decision.oscillation import shuttle_trips
from edge.decision.planner import FMMPlanner, PlanResult, dilation_radius_cells
from edge.decision.scoring import score_frontiers
from edge.decision.shared_map import MapCrop, SharedMap
from edge.decision.stop_evidence import Sighting, features, posterior, within
from edge.decision.stop_gate import check_stop
from edge.geometry.grid import dilate_disk
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import CameraMount, Pose2D
from edge.mapping.frame import intrinsics_from_config
from edge.mapping.goal_projector import GoalDetection, nearest_cell
from edge.mapping.mapper import Mapper, MappingReport
from edge.mapping.occupancy import cells_ahead, cells_swept
from edge.mapping.tiles import Layer, Rect, TileStore, grow, intersect, union

Cell = tuple[int, int]


@dataclass(frozen=True)
class Observation:
    """One synchronised sensor sample. ``goal_detections`` is None when the detector did not run."""

    depth: np.ndarray
    pose: Pose2D
    stamp: float
    rgb: np.ndarray | None = None
    goal_detections: tuple[GoalDetection, ...] | None = None
    object_detections: tuple[GoalDetection, ...] = ()
    relevance: float | None = None


@dataclass(frozen=True)
class StepResult:
    """``action`` is None when the goal's budget is spent (the subtask ends without a STOP)."""

    action: Action | None
    status: str  # "running", "stopped", "budget_exhausted:<why>"
    target: tuple[int, int] | None  # lattice cell, announced to peers (allocation)
    trace: dict[str, Any] | None = None


@dataclass
class _Target:
    cell: Cell  # lattice cell
    kind: str  # "frontier", "revisit", "goal", "memory"
    score: float = 0.0


@dataclass
class _State:
    """Everything that changes between steps; replaced wholesale on a goal switch."""

    session: GoalSession
    seen: TileStore  # lattice cells in view since this goal started (for re-visiting)
    target: _Target | None = None
    last_eval: int | None = None
    force_eval: str | None = None
    blacklist: list[Cell] = dataclasses.field(default_factory=list)  # targets that proved unreachable
    exhausted: list[Cell] = dataclasses.field(default_factory=list)  # frontiers that stayed, reached
    memory_target: MemoryEntry | None = None
    goal_index: int = 0
    sightings: list[Sighting] = dataclasses.field(default_factory=list)  # this goal's accepted detections
    goal_hold_until: int | None = None  # no driving to goal candidates before this step (shuttled there)
    refused: list[Refusal] = dataclasses.field(default_factory=list)  # stops the judge said No to


def _point(cell: Cell) -> Rect:
    return (cell[0], cell[0] + 1, cell[1], cell[1] + 1)


def _cells_rect(rows: np.ndarray, cols: np.ndarray) -> Rect:
    return (int(rows.min()), int(rows.max()) + 1, int(cols.min()), int(cols.max()) + 1)


class Agent:
    def __init__(
        self,
        cfg: EdgeConfig,
        agent_id: int = 0,
        judge: FrontierJudge | None = None,
        intrinsics: Intrinsics | None = None,
    ):
        self.cfg = cfg
        self.id = agent_id
        self.judge = judge or NoJudge()
        self._intrinsics = intrinsics or intrinsics_from_config(cfg)
        self.mapper = Mapper(cfg, self._intrinsics)
        self.grid = self.mapper.grid  # the lattice: every cell the agent keeps is a lattice cell
        self.geometry = self.mapper.geometry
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
        self.memory = ObjectMemory(cfg.memory) if cfg.memory.enabled else None
        self.state: _State | None = None
        self.decisions = 0
        self._last_action: Action | None = None
        self._last_report: MappingReport | None = None
        self._blocked = False
        self._goals_started = 0
        # Where FORWARD was blocked though the camera saw nothing: this agent's own obstacles, kept
        # out of the shared map and forgotten around it when they box the agent in.
        self._collisions = self._bool_store()
        # Where the body has been (cells within the radius of every segment it moved along): no
        # collision mark there can be right. Marks laid from one spot in a tight place (a doorway
        # the body only just fits) otherwise cover the way it came in as well, and every FORWARD
        # from that spot is refused for the rest of the agent's life.
        self._swept = self._bool_store()
        self._last_pose: Pose2D | None = None
        # The planner calls a goal set reached within its stop threshold, and cells are coarse: grow
        # the candidates by less than the stop distance so that "reached" means within it.
        stop_cells = max(
            1, math.floor(cfg.nav.stop_distance_m / res + 1e-9) - cfg.fmm.stop_threshold_cells - 1
        )
        self._stop_cells = stop_cells
        self._turn = math.radians(cfg.nav.turn_deg)
        self._crop_margin = max(1, round(cfg.fmm.crop_margin_m / res))
        self._local_cells = max(16, round(cfg.fmm.local_window_m / res))
        self._window: Rect | None = None  # the local full-resolution window for far goals
        self._guide: CoarseField | None = None
        self._coarse = CoarseTiles(cfg.map.tile_cells, cfg.fmm.coarse_factor, self.planner.min_dilation)
        self._frontier_half = max(1, round(cfg.decision.frontier_window_m / 2 / res))
        # Stuck detector: poses while motion was wanted; turns left in a recovery rotation.
        self._progress: deque[tuple[float, float]] = deque(maxlen=cfg.nav.stuck_window_steps)
        # Shuttle detector (``oscillation``): the same poses, over a shorter window.
        self._positions: deque[tuple[float, float]] = deque(maxlen=max(1, cfg.nav.shuttle_window_steps))
        self._recovery_left = 0
        self._recoveries = 0
        self._veto: tuple[tuple[float, float], float] | None = None  # (where, the heading chosen instead)
        self._stuck_on: Cell | None = None  # the target of the last recovery
        # Late judge answers (vlm.late_answers apply): the decision still waiting for one, the one
        # that arrived this step, and what became of each (applied, or why it was dropped).
        self._late_pending: LatePending | None = None
        self._late_now: tuple[LateAnswer, LatePending] | None = None
        self.late_counts: Counter[str] = Counter()
        self.confirm_counts: Counter[str] = Counter()  # stop confirmations: confirmed, refused, unanswered
        self._obs: Observation | None = None

    def _bool_store(self) -> TileStore:
        return TileStore(self.geometry.tile, {"on": Layer(np.bool_, False)}, self.geometry.limit)

    # --- goal stream -----------------------------------------------------------------------

    def start_goal(
        self, goal: Goal, stamp: float, max_steps: int | None = None, max_wall_s: float | None = None
    ):
        """Switch goals: the occupancy map and the value map persist; goal evidence and targets do not."""
        nav = self.cfg.nav
        session = GoalSession(
            goal,
            stamp,
            nav.max_steps if max_steps is None else max_steps,
            nav.max_wall_s if max_wall_s is None else max_wall_s,
        )
        self.state = _State(session, seen=self._bool_store(), goal_index=self._goals_started)
        self._goals_started += 1
        self.mapper.start_goal()
        self.planner.reset()
        self._guide = None
        self._window = None
        self._progress.clear()
        self._positions.clear()
        self._recovery_left = 0
        self._stuck_on = None

    def interrupted(self) -> None:
        """The last action may have been cut short (a safety hold): do not judge the next pose
        against it (a FORWARD that was stopped would otherwise be marked as blocked)."""
        self._last_action = None

    # --- the step --------------------------------------------------------------------------

    def step(self, obs: Observation, peer_targets: list[tuple[int, int]] = ()) -> StepResult:
        """Single agent (or decentralized agent with its own map as the shared one)."""
        self.observe(obs)
        return self.decide(obs, SharedMap.from_mappers([self.mapper]), list(peer_targets))

    def observe(self, obs: Observation) -> MappingReport:
        self._blocked = False
        if self._last_action == Action.FORWARD and self._last_pose is not None:
            moved = math.hypot(obs.pose.x - self._last_pose.x, obs.pose.y - self._last_pose.y)
            self._blocked = moved < self.cfg.nav.collision_threshold_m
            if self._blocked:
                self._mark_collision(obs.pose)
        self._mark_swept(self._last_pose, obs.pose)
        detections = None if obs.goal_detections is None else list(obs.goal_detections)
        report = self.mapper.update(obs.depth, obs.pose, obs.relevance, detections, obs.object_detections)
        if self.memory is not None and self.state is not None:
            step = self.state.session.steps
            pairs = list(report.others)
            if detections:
                pairs += list(zip(detections, report.projections, strict=True))
            for det, proj in pairs:
                if proj.accepted and det.label:
                    x, y = self.grid.lattice_to_world(proj.rows, proj.cols)
                    self.memory.remember(
                        det.label, float(x.mean()), float(y.mean()), det.confidence, step, det.embedding
                    )
        if detections and self.state is not None:
            for det, proj in zip(detections, report.projections, strict=True):
                if proj.accepted:
                    x, y = self.grid.cell_to_world(proj.rows, proj.cols)
                    m = None if det.match_score is None else float(det.match_score)
                    self.state.sightings.append(
                        Sighting(float(x.mean()), float(y.mean()), float(det.confidence), m)
                    )
        self._last_pose = obs.pose
        self._last_report = report
        self._mark_seen()
        return report

    def decide(self, obs: Observation, shared: SharedMap, peer_targets: list[tuple[int, int]]) -> StepResult:
        st = self.state
        if st is None:
            raise RuntimeError("Agent.decide before start_goal: give the agent a goal first")
        pose = obs.pose
        trace: dict[str, Any] = {
            "agent": self.id,
            "step": st.session.steps,
            "goal": st.session.goal.describe(),
        }
        why = st.session.exhausted(obs.stamp)
        if why is not None:
            trace["status"] = f"budget_exhausted:{why}"
            return self._finish(None, f"budget_exhausted:{why}", trace)
        self._late_now = self._poll_late(obs.stamp, trace)
        self._obs = obs
        start = tuple(int(v) for v in self.grid.world_to_lattice(pose.x, pose.y))
        cands = self._candidates(shared)
        near = nearest_cell(cands, self.grid, pose.x, pose.y)
        trace["proj_dist"] = None if near is None else near[2]
        if self._last_report is not None and self._last_report.projections:
            trace["detections"] = [p.reason for p in self._last_report.projections]
        if self._blocked:
            trace["blocked"] = True

        if self._recovery_left > 0:
            return self._finish(self._recovery_turn(trace), "running", trace)
        if not bool(self.geometry.inside(*start)):
            action = self._return_inside(pose, shared, trace)
        else:
            action = None
            held = self._goal_held(trace)  # neither the candidates nor a memory of the goal, for now
            if cands[0].size and not held:
                action = self._drive_to_goal(start, pose, shared, cands, trace)
            if action is None and self.memory is not None and not held:
                action = self._drive_to_memory(start, pose, shared, trace)
            if action is None:
                action = self._explore(start, obs, shared, peer_targets, trace)
        action = self._check_progress(action, pose, trace)
        status = "stopped" if action == Action.STOP else "running"
        return self._finish(action, status, trace)

    # --- modes -----------------------------------------------------------------------------

    def _drive_to_goal(self, start, pose, shared: SharedMap, cands, trace) -> Action | None:
        rows, cols = cands
        goal_rect = grow(_cells_rect(rows, cols), self._stop_cells)
        spots = held_spots(self.state.refused, self.state.session.steps)

        def goal_mask(crop: MapCrop) -> np.ndarray:
            g = crop.goal_candidates
            if spots:
                g = g & away_from(*crop.grid.cell_to_world(*np.indices(g.shape)), spots, self._confirm_r)
            return dilate_disk(g, self._stop_cells)

        key = b"goal" + np.stack([rows, cols]).tobytes()
        plan = self._plan(start, goal_rect, goal_mask, key, shared, trace)
        if not plan.reachable:
            trace["goal_unreachable"] = True
            return None
        near = nearest_cell(cands, self.grid, pose.x, pose.y)
        self.state.target = _Target(
            tuple(int(v) for v in self.grid.world_to_lattice(near[0], near[1])), "goal"
        )
        trace["mode"] = "goal"
        if plan.reached and near is not None and near[2] <= self.cfg.nav.stop_distance_m:
            action = self._propose_stop(trace, trace["proj_dist"])
            if action == Action.STOP and not self._confirmed(near, trace):
                return None  # refused: explore (or drive to another candidate) this step
            return action
        bearing = math.atan2(near[1] - pose.y, near[0] - pose.x)
        if plan.stg is None or plan.stg == start:
            # At the planner's goal but not yet within the stop distance: face the goal and close in
            # (the forward guard turns away when that push is blocked).
            return self._guard(action_towards(pose.yaw, bearing, self._turn), pose, bearing, shared, trace)
        return self._move(pose, plan, shared, trace)

    def _drive_to_memory(self, start, pose, shared: SharedMap, trace) -> Action | None:
        st = self.state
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
        k = self._stop_cells

        def goal_mask(crop: MapCrop) -> np.ndarray:
            g = np.zeros(crop.grid.shape, dtype=bool)
            g[crop.local(cell)] = True
            return dilate_disk(g, self._stop_cells)

        plan = self._plan(
            start, grow(_point(cell), k), goal_mask, b"memory" + bytes(str(cell), "ascii"), shared, trace
        )
        if plan.reached or not plan.reachable or plan.stg is None:
            # Arrived (or cannot) and the goal was not confirmed by depth: the memory was wrong.
            trace["memory"]["dropped"] = "reached, not confirmed" if plan.reached else "unreachable"
            self.memory.forget(m)
            st.memory_target = None
            return None
        st.target = _Target(cell, "memory")
        trace["mode"] = "memory"
        return self._move(pose, plan, shared, trace)

    def _explore(self, start, obs: Observation, shared: SharedMap, peer_targets, trace) -> Action:
        st = self.state
        trace["mode"] = "explore"
        for _ in range(2):  # at most one immediate re-evaluation when the target fails
            due = self._eval_due(shared)
            late, self._late_now = self._late_now, None
            if due is not None or late is not None:
                self._evaluate(start, obs, shared, peer_targets, due, trace, late)
            if st.target is None:
                trace["nothing_to_explore"] = True
                return self._stop_nothing_left(obs.pose, shared, trace)
            cell = st.target.cell

            def goal_mask(crop: MapCrop, cell=cell) -> np.ndarray:
                g = np.zeros(crop.grid.shape, dtype=bool)
                g[crop.local(cell)] = True
                return g

            plan = self._plan(
                start, _point(cell), goal_mask, b"target" + bytes(str(cell), "ascii"), shared, trace
            )
            if plan.reached:
                if st.target.kind == "frontier":
                    # Still a frontier once the agent stands on it: what lies behind cannot be
                    # seen from here (occluded), so it is not chosen again for this goal.
                    st.exhausted.append(st.target.cell)
                st.force_eval = "target reached"
            elif not plan.reachable or plan.stg is None:
                st.blacklist.append(st.target.cell)
                st.force_eval = "target unreachable"
            elif self._blocked and plan.distance_cells * self.cfg.map.resolution_m <= self.cfg.nav.forward_m:
                # Minimal fix (issue 14, flagged for the agent's rewrite): a FORWARD that did not move
                # with the target closer than one step marks the obstacle beyond the target, so the
                # plan would not change and the agent would repeat the blocked motion forever.
                st.blacklist.append(st.target.cell)
                st.force_eval = "target blocked"
            else:
                return self._move(obs.pose, plan, shared, trace)
            st.target = None
        return Action.TURN_LEFT  # two targets failed in one step: look around, decide next step

    def _return_inside(self, pose: Pose2D, shared: SharedMap, trace) -> Action:
        """Beyond the hard limit nothing is mapped: head back towards the mapped square."""
        r0, r1, c0, c1 = self.geometry.limit
        g = self.grid
        x0, y0 = g.lattice_to_world(r0, c0)
        x1, y1 = g.lattice_to_world(r1 - 1, c1 - 1)
        tx, ty = min(max(pose.x, float(x0)), float(x1)), min(max(pose.y, float(y0)), float(y1))
        trace["mode"] = "map_limit"
        trace["map_limit"] = "the agent is beyond the map's hard limit (map.max_extent_m): heading back"
        bearing = math.atan2(ty - pose.y, tx - pose.x)
        return self._guard(action_towards(pose.yaw, bearing, self._turn), pose, bearing, shared, trace)

    # --- pieces ----------------------------------------------------------------------------

    def _eval_due(self, shared: SharedMap) -> str | None:
        st = self.state
        if st.force_eval is not None:
            return st.force_eval
        if st.target is None or st.target.kind not in ("frontier", "revisit"):
            return "no target"
        if (
            st.last_eval is None
            or st.session.steps - st.last_eval >= self.cfg.allocator.reeval_interval_steps
        ):
            return "interval"
        r = self.cfg.allocator.reidentify_radius_px
        win = grow(_point(st.target.cell), r)
        crop = shared.crop(win)
        if st.target.kind == "revisit":
            seen = st.seen.read(win)["on"]
            free, unknown = crop.free & seen, crop.free & ~seen
        else:
            free, unknown = crop.free, crop.unknown
        if not frontier_mask(free, unknown).any():
            return "target vanished"
        return None

    def _region(self, shared: SharedMap, extra: Rect) -> Rect:
        """The explored bounding box with ``extra`` (agent, goal), grown by the planner's margin:
        where paths and frontiers are worth searching."""
        return grow(union(shared.bounds, extra), self.planner.margin)

    def _evaluate(
        self, start, obs: Observation, shared: SharedMap, peer_targets, due: str | None, trace, late=None
    ) -> None:
        """Extract, score and allocate. ``due``: why an evaluation is due (None: only ``late``, an
        answer that arrived after its decision's budget, is to be applied: re-score and
        re-allocate now, keeping the evaluation schedule; nothing changes if it is dropped)."""
        st = self.state
        cfg = self.cfg
        region = self._region(shared, _point(start))
        window = intersect(grow(_point(start), self._frontier_half), region)
        crop, frontiers, kind = self._find_frontiers(start, shared, window, trace)
        if not frontiers and window != region:
            crop, frontiers, kind = self._find_frontiers(start, shared, region, trace)
            window = region
        anchors = np.array([f.anchor for f in frontiers], dtype=np.float64).reshape(-1, 2)
        carried = None if late is None else self._carry_late(late, anchors, kind, trace)
        if carried is None and due is None:
            return  # a dropped late answer: the target and the schedule stay
        if due is not None:
            st.force_eval = None
            st.last_eval = st.session.steps
        ev: dict[str, Any] = {"due": due or "late answer", "n_frontiers": len(frontiers), "kind": kind}
        if window != region:
            ev["window"] = list(window)
        trace["eval"] = ev
        prev = st.target.cell if st.target is not None and st.target.kind == kind else None
        if not frontiers:
            st.target = None
            return
        if cfg.decision.policy == "nearest_frontier":
            k = int(np.argmin([f.distance_cells for f in frontiers]))
            ev.update(policy="nearest_frontier", frontiers=[_frontier_record(f) for f in frontiers], choice=k)
            st.target = _Target(frontiers[k].anchor, kind, -frontiers[k].distance_cells)
            return
        if carried is not None:
            prev = late[1].prev if late[1].prev is not None and late[1].kind == kind else None
            answer, why = carried[0], ""
            detail = {**(late[0].detail or {}), "marked": carried[1]}
            ev["late"] = {
                "decision": late[0].decision_id,
                "p_vlm": list(answer.p_vlm),
                "matched": carried[1],
                "prev": None if prev is None else list(prev),
            }
        else:
            answer, why = self._ask_judge(obs, frontiers, crop)
            detail = getattr(self.judge, "last_detail", None) if why != "no_judge" else None
            self._track_late(why, anchors, kind, prev, trace)
        scores = score_frontiers(frontiers, answer, cfg.bvm, cfg.scoring, why)
        if detail:
            ev["vlm"] = detail
        alloc = allocate(scores.s, anchors, list(peer_targets), prev, cfg.allocator)
        ev.update(
            policy="anygoal",
            scoring=scores.source,
            gate=scores.gate,
            gate_open=scores.gate_open,
            peers=[list(p) for p in peer_targets],
            frontiers=[
                {
                    **_frontier_record(f),
                    "ucb": float(scores.ucb[i]),
                    "ucb_norm": float(scores.ucb_norm[i]),
                    "p_vlm": float(scores.p_vlm[i]),
                    "s": float(scores.s[i]),
                    "s_alloc": float(alloc.adjusted[i]),
                }
                for i, f in enumerate(frontiers)
            ],
            choice=alloc.index,
            held=alloc.held,
            reason=alloc.reason,
        )
        st.target = _Target(frontiers[alloc.index].anchor, kind, float(alloc.adjusted[alloc.index]))

    def _find_frontiers(self, start, shared: SharedMap, rect: Rect, trace):
        """Frontiers in ``rect`` (anchors in lattice cells): unknown ones, else (revisit) free
        space this goal has not seen. Returns (crop, frontiers, kind)."""
        st = self.state
        crop = shared.crop(rect)
        local = crop.local(start)
        obstacles = self._obstacles(crop)
        f = 1 if self._fits(rect) else self.cfg.fmm.coarse_factor  # a large window: coarse reach
        reach = self.planner.reach_from(local, obstacles, crop.explored, crop.visited, f)
        if np.isfinite(reach).sum() < 100 and self._has_collisions():
            self._forget_collisions_near(start, 1.0)
            obstacles = self._obstacles(crop)
            reach = self.planner.reach_from(local, obstacles, crop.explored, crop.visited, f)
            trace["unstuck"] = "collision marks around the agent forgotten"
        kind = "frontier"
        frontiers = self._frontiers(crop.free, crop.unknown, reach, crop, "frontier")
        if not frontiers and self._has_collisions() and "unstuck" not in trace:
            # Collision marks are guesses (a blocked FORWARD marks the cells ahead, wherever the
            # contact was): when they cut the agent off from every frontier, they go.
            cut = self._frontiers(crop.free, crop.unknown, np.full_like(reach, 1e6), crop, "frontier")
            if cut:
                self._forget_collisions_near(start, 2.0)
                obstacles = self._obstacles(crop)
                reach = self.planner.reach_from(local, obstacles, crop.explored, crop.visited, f)
                frontiers = self._frontiers(crop.free, crop.unknown, reach, crop, "frontier")
                trace["unstuck"] = "collision marks cutting the agent off from every frontier forgotten"
        if not frontiers and self.cfg.decision.revisit:
            # Nothing unknown is left: the goal may still be somewhere not looked at since it was
            # given (the maps persist, the goal evidence does not). Tour the free space this goal has
            # not seen; when that is exhausted too, start a fresh tour from here.
            kind = "revisit"
            seen = st.seen.read(rect)["on"]
            frontiers = self._frontiers(crop.free & seen, crop.free & ~seen, reach, crop, kind)
            if not frontiers:
                st.seen.clear()
                self._mark_seen()
                seen = st.seen.read(rect)["on"]
                frontiers = self._frontiers(crop.free & seen, crop.free & ~seen, reach, crop, kind)
        return crop, frontiers, kind

    def _mark_seen(self) -> None:
        """Add the last frame's visible cells to what this goal has seen."""
        frame = self.mapper.last_frame
        if self.state is not None and frame is not None and frame.visible.size:
            seen = self.state.seen
            w = seen.read(frame.window)
            w["on"] |= frame.visible
            seen.write(frame.window, w, frame.visible)

    def _has_collisions(self) -> bool:
        return bool(self._collisions.tiles)

    def _obstacles(self, crop: MapCrop, limit: bool = True) -> np.ndarray:
        """What this agent plans around: the shared obstacles, its own collision marks, and (with
        ``limit``) the cells beyond the hard limit."""
        out = crop.obstacle | crop.outside if limit else crop.obstacle.copy()
        if self._has_collisions():
            bounds = crop.grid.bounds
            out |= self._collisions.read(bounds)["on"] & ~self._swept.read(bounds)["on"]
        return out

    def _mark_swept(self, last: Pose2D | None, pose: Pose2D) -> None:
        """The body covered the segment from the last pose to this one (just this spot at first)."""
        if last is not None and (last.x, last.y) == (pose.x, pose.y) and self._swept.tiles:
            return  # turning in place: nothing new
        jump = last is not None and math.hypot(pose.x - last.x, pose.y - last.y) > 2 * self.cfg.nav.forward_m
        a = pose if last is None or jump else last  # a jump (relocalised): only where it is now
        rows, cols = cells_swept(self.grid, a.x, a.y, pose.x, pose.y, self.cfg.nav.robot_radius_m)
        rect = _cells_rect(rows, cols)
        w = self._swept.read(rect)
        i, j = rows - rect[0], cols - rect[2]
        new = ~w["on"][i, j]
        if not new.any():
            return
        w["on"][i, j] = True
        self._swept.write(rect, w, w["on"])
        if self._has_collisions() and self._collisions.read(rect)["on"][i[new], j[new]].any():
            self.planner.reset()  # a mark there stopped counting: a reused distance field is stale

    def _mark_collision(self, pose: Pose2D) -> None:
        r = self.cfg.nav.robot_radius_m
        rows, cols = cells_ahead(self.grid, pose, r, 2 * self.cfg.map.resolution_m, r)
        rect = _cells_rect(rows, cols)
        w = self._collisions.read(rect)
        w["on"][rows - rect[0], cols - rect[2]] = True
        self._collisions.write(rect, w, w["on"])
        self.planner.reset()  # the agent's obstacles changed: a reused distance field is stale

    def _forget_collisions_near(self, cell: Cell, radius_m: float) -> None:
        r = max(1, round(radius_m / self.cfg.map.resolution_m))
        rect = grow(_point(cell), r)
        w = self._collisions.read(rect)
        if w["on"].any():
            was = w["on"].copy()
            w["on"][...] = False
            self._collisions.write(rect, w, was)
            self.planner.reset()

    def _frontiers(self, free: np.ndarray, unknown: np.ndarray, reach: np.ndarray, crop: MapCrop, kind: str):
        cfg = self.cfg
        found = extract_frontiers(
            free,
            unknown,
            reach,
            crop.mu,
            crop.var,
            cfg.nav.min_frontier_cells,
            cfg.nav.frontier_spacing_m / cfg.map.resolution_m,
            cfg.decision.frontier_stat_radius_px,
        )
        r0, c0 = crop.grid.row0, crop.grid.col0
        found = [dataclasses.replace(f, anchor=(f.anchor[0] + r0, f.anchor[1] + c0)) for f in found]
        skip = self.state.blacklist + (self.state.exhausted if kind == "frontier" else [])
        black = np.array(skip).reshape(-1, 2)
        return [
            f
            for f in found
            if f.distance_cells > self.planner.stop  # one the agent stands on is reached at once
            and reidentify(black, f.anchor, cfg.allocator.reidentify_radius_px) is None
        ]

    def _ask_judge(self, obs: Observation, frontiers: list[Frontier], crop: MapCrop):
        """(answer or None, why there is none). The judge returns within its own budget."""
        if isinstance(self.judge, NoJudge):
            return None, "no_judge"
        xs, ys = self.grid.lattice_to_world(
            [f.anchor[0] for f in frontiers], [f.anchor[1] for f in frontiers]
        )
        occupancy = np.where(self._obstacles(crop), 1, np.where(crop.explored, 0, -1)).astype(np.int8)
        labels = (
            ()
            if self._last_report is None
            else tuple(d.label for d, p in self._last_report.others if p.accepted and d.label)
        )
        request = self._judge_request(
            obs,
            frontiers,
            zip(map(float, xs), map(float, ys), strict=True),
            occupancy=occupancy,
            grid=crop.grid,
            detections=labels,
        )
        answer = self.judge.judge(request)
        if answer is None:
            return None, getattr(self.judge, "last_status", "no_answer")
        if answer.decision_id != request.decision_id:
            return None, "stale"  # an answer to an earlier decision is never applied to this one
        return answer, ""

    def _judge_request(self, obs: Observation, frontiers, frontier_xy, **extra) -> JudgeRequest:
        """A question for the judge under the next decision id, with what every question carries."""
        self.decisions += 1
        st = self.state
        return JudgeRequest(
            decision_id=self.decisions,
            agent=self.id,
            step=st.session.steps,
            goal=st.session.goal,
            pose=obs.pose,
            frontiers=tuple(frontiers),
            frontier_xy=tuple(frontier_xy),
            rgb=obs.rgb,
            goal_index=st.goal_index,
            steps_left=st.session.max_steps - st.session.steps,
            camera=(self._intrinsics, CameraMount.from_config(self.cfg.camera)),
            stamp=obs.stamp,
            **extra,
        )

    def _plan(
        self, start: Cell, goal_rect: Rect, goal_mask, key: bytes, shared: SharedMap, trace
    ) -> PlanResult:
        """Plan on the crop around the agent and its goal; if the goal is unreachable there, once
        more on the whole explored area. Crops larger than the local window are not marched at
        full resolution: the plan follows the coarse field instead (``_guided``).
        ``goal_mask(crop)`` rasterises the goal set on a crop."""
        region = self._region(shared, union(_point(start), goal_rect))
        rect = intersect(grow(union(_point(start), goal_rect), self._crop_margin), region)
        guided = False
        if self._fits(rect):
            plan = self._plan_on(start, rect, goal_mask, key, shared)
            if not plan.reachable and rect != region:
                if self._fits(region):
                    plan, rect = self._plan_on(start, region, goal_mask, key, shared), region
                else:
                    (plan, rect), guided = (
                        self._guided(start, goal_rect, goal_mask, key, shared, region),
                        True,
                    )
        else:
            (plan, rect), guided = self._guided(start, goal_rect, goal_mask, key, shared, region), True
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

    def _fits(self, rect: Rect) -> bool:
        return rect[1] - rect[0] <= self._local_cells and rect[3] - rect[2] <= self._local_cells

    def _guided(self, start: Cell, goal_rect: Rect, goal_mask, key: bytes, shared: SharedMap, region: Rect):
        """A far goal: full resolution only in a local window around the agent, towards the cells
        on its border that the coarse field over the explored area says are nearest the goal.
        Returns (plan, the rect planned on)."""
        window = self._local_window(start, region)
        if intersect(goal_rect, window) is not None:
            plan = self._plan_on(start, window, goal_mask, key, shared)
            if plan.reachable:
                return plan, window
        guide = self._coarse_guide(key, region, goal_rect, goal_mask, shared)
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
                self._obstacles(crop),
                crop.explored,
                crop.visited,
                (window[0], window[2]),
                ekey,
            )
            if plan.reachable and not plan.reached:
                stg = None if plan.stg is None else (plan.stg[0] + window[0], plan.stg[1] + window[2])
                return dataclasses.replace(plan, stg=stg, distance_cells=plan.distance_cells + best), window
            self._window = None  # at the border already (or cut off): re-centre and try once more
            window = self._local_window(start, region)
        return self._plan_on(start, region, goal_mask, key, shared), region  # rare: full resolution

    def _local_window(self, start: Cell, region: Rect) -> Rect:
        """The full-resolution window around the agent; kept (so its distance field can be reused)
        until the agent is within a quarter of a side of its border."""
        w, q = self._window, self._local_cells // 4
        if w is not None and w[0] + q <= start[0] < w[1] - q and w[2] + q <= start[1] < w[3] - q:
            return w
        h = self._local_cells // 2
        self._window = intersect((start[0] - h, start[0] + h, start[1] - h, start[1] + h), region)
        return self._window

    def _coarse_guide(
        self, key: bytes, region: Rect, goal_rect: Rect, goal_mask, shared: SharedMap
    ) -> CoarseField:
        """Distances to the goal over the explored area on blocks of ``fmm.coarse_factor`` cells,
        recomputed for a new goal or every ``fmm.global_replan_steps`` steps (and then only for
        the tiles that changed)."""
        g, step = self._guide, self.state.session.steps
        if g is not None and g.key == key and step - g.made_at < self.cfg.fmm.global_replan_steps:
            return g
        crop = shared.crop(goal_rect)
        rows, cols = np.nonzero(goal_mask(crop))
        goal = (rows + goal_rect[0], cols + goal_rect[2])
        self._guide = self._coarse.field(shared, region, self._obstacles, [self._collisions], goal, key, step)
        self.planner.fmm_calls += 1
        return self._guide

    def _plan_on(self, start: Cell, rect: Rect, goal_mask, key: bytes, shared: SharedMap) -> PlanResult:
        crop = shared.crop(rect)
        plan = self.planner.plan(
            crop.local(start),
            goal_mask(crop),
            self._obstacles(crop),
            crop.explored,
            True,
            crop.visited,
            origin=(rect[0], rect[2]),
            goal_key=key,
        )
        if plan.stg is None:
            return plan
        return dataclasses.replace(plan, stg=(plan.stg[0] + rect[0], plan.stg[1] + rect[2]))

    def _move(self, pose: Pose2D, plan: PlanResult, shared: SharedMap, trace) -> Action:
        x, y = self.grid.lattice_to_world(*plan.stg)
        bearing = math.atan2(float(y) - pose.y, float(x) - pose.x)
        return self._guard(action_towards(pose.yaw, bearing, self._turn), pose, bearing, shared, trace)

    # --- never push against a wall -----------------------------------------------------------

    def _guard(self, action: Action, pose: Pose2D, bearing: float, shared: SharedMap, trace) -> Action:
        """A FORWARD into a known obstacle (or repeating the one just blocked) is not sent: the
        agent turns to the nearest heading (to the plan's bearing) whose FORWARD is clear, and
        keeps to that heading while it stays on this spot (with 30 degree turns the plan's bearing
        often lies between a refused heading and the next, and turning straight back would loop)."""
        here = (pose.x, pose.y)
        if self._veto is not None and self._veto[0] != here:
            self._veto = None  # moved on: the refusal was about another spot
        if self._veto is not None and action != Action.STOP:
            err = wrap_angle(self._veto[1] - pose.yaw)
            if abs(err) > self._turn / 2:
                trace["forward_vetoed"] = "turning to the heading chosen after a refusal here"
                return Action.TURN_LEFT if err > 0 else Action.TURN_RIGHT
            if self._forward_refusal(pose, shared) is None:
                trace["forward_vetoed"] = "forward on the heading chosen after a refusal here"
                return Action.FORWARD
            action = Action.FORWARD  # that heading is refused now too: choose again
        if action != Action.FORWARD:
            return action
        why = self._forward_refusal(pose, shared)
        if why is None:
            return action
        heading = self._escape_heading(pose, bearing, shared)
        self._veto = (here, heading)
        trace["forward_vetoed"] = why
        return Action.TURN_LEFT if wrap_angle(heading - pose.yaw) > 0 else Action.TURN_RIGHT

    def _escape_heading(self, pose: Pose2D, bearing: float, shared: SharedMap) -> float:
        """Of the headings a whole number of turns away, the nearest to ``bearing`` whose FORWARD
        keeps the footprint off every known obstacle (else one turn left)."""
        n = max(2, round(2 * math.pi / self._turn))
        ks = [k for k in range(-(n // 2), n // 2 + 1) if k != 0]
        ks.sort(key=lambda k: (abs(wrap_angle(pose.yaw + k * self._turn - bearing)), -k))
        clear = self.cfg.nav.robot_radius_m - self.cfg.map.resolution_m * math.sqrt(0.5)
        for k in ks:
            h = pose.yaw + k * self._turn
            if self._forward_clearance(pose, h, shared) >= clear:
                return h
        return pose.yaw + self._turn

    def _forward_refusal(self, pose: Pose2D, shared: SharedMap) -> str | None:
        """Why a FORWARD from ``pose`` must not be sent, or None."""
        if self._blocked:
            return "the last FORWARD from here was blocked"
        radius = self.cfg.nav.robot_radius_m
        clearance = self._forward_clearance(pose, pose.yaw, shared)
        # A mapped obstacle cell's centre lies within half a cell diagonal of the surface that was
        # seen: closer than the radius minus that, the footprint certainly touches it.
        if clearance < radius - self.cfg.map.resolution_m * math.sqrt(0.5):
            return f"an obstacle {clearance:.2f} m from the footprint's path (radius {radius:g} m)"
        return None

    def _forward_clearance(self, pose: Pose2D, yaw: float, shared: SharedMap) -> float:
        """Distance from the midpoint and the end of one FORWARD along ``yaw`` to the nearest known
        obstacle cell centre (mapped or a collision mark; the hard limit is not a physical obstacle
        and the planner keeps to it), capped at the radius."""
        nav, g = self.cfg.nav, self.grid
        reach = nav.forward_m + nav.robot_radius_m
        cell = tuple(int(v) for v in g.world_to_lattice(pose.x, pose.y))
        crop = shared.crop(grow(_point(cell), math.ceil(reach / g.resolution) + 1))
        rows, cols = np.nonzero(self._obstacles(crop, limit=False))
        if rows.size == 0:
            return nav.robot_radius_m
        x, y = g.lattice_to_world(rows + crop.grid.row0, cols + crop.grid.col0)
        c, s = math.cos(yaw), math.sin(yaw)
        best = nav.robot_radius_m
        for d in (0.5 * nav.forward_m, nav.forward_m):
            px, py = pose.x + c * d, pose.y + s * d
            best = min(best, float(np.min(np.hypot(x - px, y - py))))
        return best

    def _check_progress(self, action: Action, pose: Pose2D, trace) -> Action:
        """The stuck detector: motion wanted but no progress over the window -> recovery."""
        nav = self.cfg.nav
        if action == Action.STOP:
            self._progress.clear()
            return action
        if trace.get("nothing_to_explore"):
            return action  # no motion wanted this step (but an alternation with one is no progress)
        self._progress.append((pose.x, pose.y))
        self._positions.append((pose.x, pose.y))
        if self._shuttled(trace):
            return Action.TURN_LEFT  # the target is given up: look around, decide afresh next step
        if len(self._progress) < self._progress.maxlen:
            return action
        moved = max(math.hypot(x - pose.x, y - pose.y) for x, y in self._progress)
        if moved >= nav.stuck_min_progress_m:
            return action
        self._progress.clear()
        self._positions.clear()
        self._recoveries += 1
        st = self.state
        dropped = None
        # The first recovery keeps the target (a tight spot: re-map and re-plan); stuck again on
        # the same one, it is given up for this goal (a goal candidate: for a while).
        if st.target is not None and self._stuck_on == st.target.cell:
            dropped = self._give_up_target()
        self._stuck_on = None if st.target is None else st.target.cell
        self._recovery_left = round(nav.recovery_turn_deg / nav.turn_deg)
        trace["recovery"] = {
            "reason": f"no progress ({moved:.2f} m) in {nav.stuck_window_steps} steps while moving",
            "turns": self._recovery_left,
            "dropped_target": dropped,
            "count": self._recoveries,
        }
        if self._recovery_left == 0:
            st.force_eval = "stuck recovery"
            self.planner.reset()
            return action
        return self._recovery_turn(trace)

    def _shuttled(self, trace) -> bool:
        """Moving back and forth between two spots: give the target up now (see ``oscillation``)."""
        nav = self.cfg.nav
        if nav.shuttle_window_steps == 0 or len(self._positions) < self._positions.maxlen:
            return False
        # A spot is 0.4 of a FORWARD across: turning in place keeps the position up to odometry
        # jitter, and two spots a shuttle moves between are at least 0.8 of a FORWARD apart (a
        # blocked FORWARD that moved less is the stuck detector's case).
        trips = shuttle_trips(self._positions, 0.4 * nav.forward_m)
        if trips < nav.shuttle_min_trips:
            return False
        self._positions.clear()
        self._progress.clear()
        self._recoveries += 1
        kind = None if self.state.target is None else self.state.target.kind
        trace["shuttle"] = {
            "trips": trips,
            "window_steps": nav.shuttle_window_steps,
            "target_kind": kind,
            "dropped_target": self._give_up_target(),
            "count": self._recoveries,
        }
        trace["mode"] = "shuttle"
        return True

    def _give_up_target(self) -> list[int] | None:
        """Drop the current target for this goal: a frontier is blacklisted, a memory forgotten, and
        goal candidates are not driven to for ``nav.goal_hold_steps`` (explore meanwhile: the
        map around them, or the way there, changes). The hold covers every candidate, not just
        this one: the others are mostly cells of the same detection cluster. ``_stuck_on`` is
        kept, so a candidate given up once and stuck on again after the hold is given up at
        once. Returns the cell given up."""
        st = self.state
        target = st.target
        if target is None:
            return None
        if target.kind in ("frontier", "revisit"):
            st.blacklist.append(target.cell)
        elif target.kind == "memory":
            if st.memory_target is not None:
                self.memory.forget(st.memory_target)
                st.memory_target = None
        elif target.kind == "goal":
            st.goal_hold_until = st.session.steps + 1 + self.cfg.nav.goal_hold_steps  # after this turn
        st.target = None
        st.force_eval = "target given up"
        self.planner.reset()
        return list(target.cell)

    def _goal_held(self, trace) -> bool:
        st = self.state
        if st.goal_hold_until is None or st.session.steps >= st.goal_hold_until:
            return False
        trace["goal_held"] = (
            f"shuttled or stuck on the way to the goal: exploring until step {st.goal_hold_until}"
        )
        return True

    def _recovery_turn(self, trace) -> Action:
        """One turn of the recovery rotation; the last one re-plans from scratch."""
        self._recovery_left -= 1
        trace.setdefault("recovery", {})["turns_left"] = self._recovery_left
        trace["mode"] = "recovery"
        if self._recovery_left == 0:
            self.state.force_eval = "stuck recovery"
            self.planner.reset()
        return Action.TURN_LEFT

    def _match_near(self) -> float | None:
        """Best match score of this goal's accepted detections within the stop-gate distance."""
        p, limit = self._last_pose, self.cfg.stop_gate.max_stop_distance_m
        if p is None:
            return None
        matches = [s.match for s in within(self.state.sightings, p.x, p.y, limit) if s.match is not None]
        return max(matches) if matches else None

    def _stop_nothing_left(self, pose: Pose2D, shared: SharedMap, trace) -> Action:
        """Nothing left to explore: STOP subject to DistGate and, near a candidate, to the judge's
        Yes like any other stop (never a second question in a step that was just refused)."""
        near = nearest_cell(self._candidates(shared), self.grid, pose.x, pose.y)
        trace["proj_dist"] = None if near is None else near[2]
        action = self._propose_stop(trace, trace["proj_dist"])
        if action != Action.STOP or near is None:
            return action
        if "confirm" in trace or not self._confirmed(near, trace):
            return self._rejected_action()
        return action

    def _rejected_action(self) -> Action:
        return Action.FORWARD if self.cfg.stop_gate.rejected_action == "forward" else Action.TURN_LEFT

    def _propose_stop(self, trace, proj_dist: float | None) -> Action:
        gate = check_stop(
            proj_dist, self.cfg.stop_gate, self._match_near(), self.cfg.perception.match_threshold
        )
        trace["stop_gate"] = {"allowed": gate.allowed, "reason": gate.reason}
        if gate.allowed:
            return Action.STOP
        return self._rejected_action()

    # --- stop confirmation (vlm.confirm_stops) --------------------------------------------------

    @property
    def _confirm_r(self) -> float:
        return self.cfg.vlm.confirm_radius_m

    def _candidates(self, shared: SharedMap) -> tuple[np.ndarray, np.ndarray]:
        """The shared map's goal candidates without those near a spot whose stop was refused."""
        rows, cols = shared.goal_candidate_cells()
        spots = held_spots(self.state.refused, self.state.session.steps)
        if not spots or rows.size == 0:
            return rows, cols
        keep = away_from(*self.grid.lattice_to_world(rows, cols), spots, self._confirm_r)
        return rows[keep], cols[keep]

    def _confirmed(self, near: tuple[float, float, float], trace) -> bool:
        """Ask the judge whether the candidate about to be stopped at is the goal. No answer (no
        judge, late, failed) stops as without the check, and so does a goal with less than
        ``vlm.confirm_min_budget_left`` of its step budget left; with ``vlm.confirm_prior`` the Yes is
        weighed by what the detector saw of the candidate (``stop_evidence``); a No holds the spot off
        for ``vlm.confirm_hold_steps`` and re-plans."""
        v, st, obs = self.cfg.vlm, self.state, self._obs
        if not v.confirm_stops or isinstance(self.judge, NoJudge):
            return True
        steps_left = st.session.max_steps - st.session.steps
        if steps_left < v.confirm_min_budget_left * st.session.max_steps:
            trace["confirm"] = {"xy": [near[0], near[1]], "outcome": "skipped", "steps_left": steps_left}
            self.confirm_counts["skipped"] += 1
            return True
        request = self._judge_request(obs, (), [(near[0], near[1])], purpose="confirm")
        answer = self.judge.judge(request)
        rec: dict[str, Any] = {"decision": self.decisions, "xy": [near[0], near[1]]}
        trace["confirm"] = rec
        if answer is None or answer.decision_id != request.decision_id or answer.gate is None:
            if answer is None:
                rec["status"] = getattr(self.judge, "last_status", "no_answer")
            else:
                rec["status"] = "stale" if answer.decision_id != request.decision_id else "no_gate"
            rec["outcome"] = "unanswered"
            self.confirm_counts["unanswered"] += 1
            return True
        rec["p_yes"] = answer.gate
        f = features(st.sightings, near[0], near[1], self._confirm_r)
        rec["evidence"] = list(f)  # logged either way: what calibration.gate fits the prior from
        if any(v.confirm_prior):  # the detector's evidence on this candidate weighs the Yes
            rec["posterior"] = posterior(answer.gate, f, v.confirm_prior)
            ok = rec["posterior"] >= v.confirm_threshold
        else:
            ok = answer.gate >= v.confirm_threshold
        rec["outcome"] = "confirmed" if ok else "refused"
        self.confirm_counts[rec["outcome"]] += 1
        if not ok:
            st.refused.append(Refusal(near[0], near[1], st.session.steps + 1 + v.confirm_hold_steps))
            st.target = None
            st.force_eval = "stop refused"
            self.planner.reset()
        return ok

    # --- late judge answers -------------------------------------------------------------------

    def _poll_late(self, now: float, trace) -> tuple[LateAnswer, LatePending] | None:
        """The late answer that arrived for the pending decision, if any (never waits)."""
        poll = getattr(self.judge, "late_answer", None)
        if poll is None:
            return None
        late = poll(now)
        if late is None:
            return None
        pend = self._late_pending
        if pend is None or pend.decision_id != late.decision_id:
            self._late_outcome(trace, late.decision_id, "dropped:not_pending")
            return None
        self._late_pending = None
        if late.answer is None:
            self._late_outcome(trace, late.decision_id, f"dropped:{late.status}")
            return None
        if pend.goal_index != self.state.goal_index:
            self._late_outcome(trace, late.decision_id, "dropped:goal_changed")
            return None
        return late, pend

    def _carry_late(
        self, late, anchors: np.ndarray, kind: str, trace
    ) -> tuple[JudgeAnswer, list[int]] | None:
        arrived, pend = late
        carried = None
        if kind == pend.kind:
            carried = carry_over(arrived.answer, pend.anchors, anchors, self.cfg.vlm.late_match_px)
        self._late_outcome(trace, arrived.decision_id, "applied" if carried else "dropped:frontiers_gone")
        return carried

    def _track_late(self, why: str, anchors: np.ndarray, kind: str, prev, trace) -> None:
        """After asking the judge: a newer decision supersedes the pending one; an unanswered one
        (late) waits for its answer when late answers are applied."""
        if why == "no_judge":
            return
        if self._late_pending is not None:
            self._late_outcome(trace, self._late_pending.decision_id, "dropped:superseded")
            self._late_pending = None
        if why == "late" and self.cfg.vlm.late_answers == "apply" and hasattr(self.judge, "late_answer"):
            self._late_pending = LatePending(
                self.decisions, anchors.copy(), kind, self.state.goal_index, prev
            )

    def _late_outcome(self, trace, decision: int, outcome: str) -> None:
        self.late_counts[outcome] += 1
        trace["late_vlm"] = {"decision": decision, "outcome": outcome}

    def _finish(self, action: Action | None, status: str, trace) -> StepResult:
        st = self.state
        if self._late_now is not None:  # arrived while the agent was not exploring
            self._late_outcome(trace, self._late_now[0].decision_id, "dropped:not_exploring")
            self._late_now = None
        if action is not None:
            st.session.steps += 1
        self._last_action = action
        trace["action"] = None if action is None else action.name
        target = None if st.target is None else st.target.cell
        trace["target"] = None if target is None else list(target)
        return StepResult(action, status, target, trace if self.cfg.decision.trace else None)


def _frontier_record(f: Frontier) -> dict[str, Any]:
    return {"anchor": list(f.anchor), "size": f.size, "mu": f.mu, "var": f.var, "dist": f.distance_cells}
