"""The per-agent step: observation + goal -> action, the one function the robot and the simulator call.

Deterministic for the same observations, config and judge answers: no randomness, time only from
observation stamps, and all state lives on the instance (nothing at class level).

Per step: map the frame; then on the shared map
1. goal candidates (depth-backed detections) -> drive to the nearest reachable one, STOP within
   the stop distance, subject to DistGate;
2. else a remembered sighting that matches the goal -> drive there (object memory);
3. else explore: every Delta steps (or when the target is reached, vanished or unreachable)
   extract frontiers, score them (UCB ⊕ judge), allocate with the peers' targets, and follow the
   FMM plan to the chosen anchor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from edge.config.schema import EdgeConfig
from edge.decision.actions import Action, action_towards
from edge.decision.allocator import allocate, reidentify
from edge.decision.frontiers import Frontier, extract_frontiers, frontier_mask
from edge.decision.goals import Goal, GoalSession
from edge.decision.judge import FrontierJudge, JudgeRequest, NoJudge
from edge.decision.memory import MemoryEntry, ObjectMemory
from edge.decision.planner import (
    FMMPlanner,
    PlanResult,
    dilation_radius_cells,
)
from edge.decision.scoring import score_frontiers
from edge.decision.shared_map import SharedMap
from edge.decision.stop_gate import check_stop
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import CameraMount, Pose2D
from edge.mapping.frame import intrinsics_from_config
from edge.mapping.goal_projector import GoalDetection
from edge.mapping.mapper import Mapper, MappingReport
from edge.mapping.occupancy import cells_ahead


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
    target: tuple[int, int] | None  # announced to peers (allocation)
    trace: dict[str, Any] | None = None


@dataclass
class _Target:
    cell: tuple[int, int]
    kind: str  # "frontier", "goal", "memory"
    score: float = 0.0


@dataclass
class _State:
    """Everything that changes between steps; replaced wholesale on a goal switch."""

    session: GoalSession
    target: _Target | None = None
    last_eval: int | None = None
    force_eval: str | None = None
    blacklist: list[tuple[int, int]] = field(default_factory=list)
    memory_target: MemoryEntry | None = None
    goal_index: int = 0
    seen: np.ndarray | None = None  # cells in view since this goal started (for re-visiting)
    matches: list[tuple[float, float, float]] = field(default_factory=list)  # x, y, match score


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
        self.grid = self.mapper.grid
        res = cfg.map.resolution_m
        k = cfg.fmm.dilation_kernel_cells
        dil = (k - 1) // 2 if k is not None else dilation_radius_cells(cfg.nav.robot_radius_m, res)
        self.planner = FMMPlanner(
            cfg.fmm.step_size_cells, cfg.fmm.stop_threshold_cells, dil, cfg.fmm.min_dilation_cells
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
        self._collisions = np.zeros(self.grid.shape, dtype=bool)
        self._last_pose: Pose2D | None = None
        # The planner calls a goal set reached within its stop threshold, and cells are coarse: grow
        # the candidates by less than the stop distance so that "reached" means within it.
        stop_cells = max(
            1, math.floor(cfg.nav.stop_distance_m / res + 1e-9) - cfg.fmm.stop_threshold_cells - 1
        )
        self._stop_kernel = cv2.getStructuringElement(
            cv2.MORPH_ELLIPSE, (2 * stop_cells + 1, 2 * stop_cells + 1)
        )
        self._turn = math.radians(cfg.nav.turn_deg)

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
        self.state = _State(
            session, goal_index=self._goals_started, seen=np.zeros(self.grid.shape, dtype=bool)
        )
        self._goals_started += 1
        self.mapper.start_goal()
        self.planner.reset()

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
        if self._last_action == Action.FORWARD and self._last_pose is not None:
            moved = math.hypot(obs.pose.x - self._last_pose.x, obs.pose.y - self._last_pose.y)
            self._blocked = moved < self.cfg.nav.collision_threshold_m
            if self._blocked:
                r = self.cfg.nav.robot_radius_m
                rows, cols = cells_ahead(self.grid, obs.pose, r, 2 * self.cfg.map.resolution_m, r)
                self._collisions[rows, cols] = True
        detections = None if obs.goal_detections is None else list(obs.goal_detections)
        report = self.mapper.update(obs.depth, obs.pose, obs.relevance, detections, obs.object_detections)
        if self.memory is not None and self.state is not None:
            step = self.state.session.steps
            pairs = list(report.others)
            if detections:
                pairs += list(zip(detections, report.projections, strict=True))
            for det, proj in pairs:
                if proj.accepted and det.label:
                    x, y = self.grid.cell_to_world(proj.rows, proj.cols)
                    self.memory.remember(
                        det.label, float(x.mean()), float(y.mean()), det.confidence, step, det.embedding
                    )
        if detections and self.state is not None:
            for det, proj in zip(detections, report.projections, strict=True):
                if proj.accepted and det.match_score is not None:
                    x, y = self.grid.cell_to_world(proj.rows, proj.cols)
                    self.state.matches.append((float(x.mean()), float(y.mean()), float(det.match_score)))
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
        start = tuple(int(v) for v in self.grid.world_to_cell(pose.x, pose.y))
        if not self.grid.in_bounds(*start):
            raise ValueError(
                f"agent {self.id} at ({pose.x:.2f}, {pose.y:.2f}) is outside the map {self.grid}"
            )
        near = shared.nearest_candidate(pose.x, pose.y)
        trace["proj_dist"] = None if near is None else near[2]
        if self._last_report is not None and self._last_report.projections:
            trace["detections"] = [p.reason for p in self._last_report.projections]

        action = None
        if shared.goal_candidates.any():
            action = self._drive_to_goal(start, pose, shared, trace)
        if action is None and self.memory is not None:
            action = self._drive_to_memory(start, pose, shared, trace)
        if action is None:
            action = self._explore(start, obs, shared, peer_targets, trace)
        status = "stopped" if action == Action.STOP else "running"
        return self._finish(action, status, trace)

    # --- modes -----------------------------------------------------------------------------

    def _drive_to_goal(self, start, pose, shared: SharedMap, trace) -> Action | None:
        goal = cv2.dilate(shared.goal_candidates.astype(np.uint8), self._stop_kernel).astype(bool)
        plan = self._plan(start, goal, shared, trace)
        if not plan.reachable:
            trace["goal_unreachable"] = True
            return None
        near = shared.nearest_candidate(pose.x, pose.y)
        self.state.target = _Target(tuple(int(v) for v in self.grid.world_to_cell(near[0], near[1])), "goal")
        trace["mode"] = "goal"
        if plan.reached and near is not None and near[2] <= self.cfg.nav.stop_distance_m:
            return self._propose_stop(trace, trace["proj_dist"])
        if plan.stg is None or plan.stg == start:
            # At the planner's goal but not yet within the stop distance: face the goal and close in
            # (and when that push was blocked, turn away and let the marked obstacle reroute us).
            towards = action_towards(pose.yaw, math.atan2(near[1] - pose.y, near[0] - pose.x), self._turn)
            return Action.TURN_LEFT if towards == Action.FORWARD and self._blocked else towards
        return self._move(pose, plan, trace)

    def _drive_to_memory(self, start, pose, shared: SharedMap, trace) -> Action | None:
        st = self.state
        if st.memory_target is None:
            st.memory_target = self.memory.match(st.session.goal)
            if st.memory_target is None:
                return None
        m = st.memory_target
        cell = tuple(int(v) for v in self.grid.world_to_cell(m.x, m.y))
        if not self.grid.in_bounds(*cell):
            self.memory.forget(m)
            st.memory_target = None
            return None
        goal = np.zeros(self.grid.shape, dtype=np.uint8)
        goal[cell] = 1
        goal = cv2.dilate(goal, self._stop_kernel).astype(bool)
        plan = self._plan(start, goal, shared, trace)
        trace["memory"] = {"label": m.label, "xy": [m.x, m.y], "confidence": m.confidence}
        if plan.reached or not plan.reachable or plan.stg is None:
            # Arrived (or cannot) and the goal was not confirmed by depth: the memory was wrong.
            trace["memory"]["dropped"] = "reached, not confirmed" if plan.reached else "unreachable"
            self.memory.forget(m)
            st.memory_target = None
            return None
        st.target = _Target(cell, "memory")
        trace["mode"] = "memory"
        return self._move(pose, plan, trace)

    def _explore(self, start, obs: Observation, shared: SharedMap, peer_targets, trace) -> Action:
        st = self.state
        trace["mode"] = "explore"
        for _ in range(2):  # at most one immediate re-evaluation when the target fails
            due = self._eval_due(shared)
            if due is not None:
                self._evaluate(start, obs, shared, peer_targets, due, trace)
            if st.target is None:
                trace["nothing_to_explore"] = True
                return self._propose_stop(trace, trace["proj_dist"])
            goal = np.zeros(self.grid.shape, dtype=bool)
            goal[st.target.cell] = True
            plan = self._plan(start, goal, shared, trace)
            if plan.reached:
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
                return self._move(obs.pose, plan, trace)
            st.target = None
        return Action.TURN_LEFT  # two targets failed in one step: look around, decide next step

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
        r0, c0 = st.target.cell
        win = (slice(max(0, r0 - r), r0 + r + 1), slice(max(0, c0 - r), c0 + r + 1))
        if st.target.kind == "revisit":
            free, unknown = shared.free[win] & st.seen[win], shared.free[win] & ~st.seen[win]
        else:
            free, unknown = shared.free[win], shared.unknown[win]
        if not frontier_mask(free, unknown).any():
            return "target vanished"
        return None

    def _evaluate(self, start, obs: Observation, shared: SharedMap, peer_targets, due: str, trace) -> None:
        st = self.state
        cfg = self.cfg
        st.force_eval = None
        st.last_eval = st.session.steps
        reach = self.planner.reach_from(start, self._obstacles(shared), shared.explored, shared.visited)
        if np.isfinite(reach).sum() < 100 and self._collisions.any():
            self._forget_collisions_near(start, 1.0)
            reach = self.planner.reach_from(start, self._obstacles(shared), shared.explored, shared.visited)
            trace["unstuck"] = "collision marks around the agent forgotten"
        kind = "frontier"
        frontiers = self._frontiers(shared.free, shared.unknown, reach, shared)
        if not frontiers and cfg.decision.revisit:
            # Nothing unknown is left: the goal may still be somewhere not looked at since it was
            # given (the maps persist, the goal evidence does not). Tour the free space this goal has
            # not seen; when that is exhausted too, start a fresh tour from here.
            kind = "revisit"
            frontiers = self._frontiers(shared.free & st.seen, shared.free & ~st.seen, reach, shared)
            if not frontiers:
                st.seen[...] = False
                self._mark_seen()
                frontiers = self._frontiers(shared.free & st.seen, shared.free & ~st.seen, reach, shared)
        ev: dict[str, Any] = {"due": due, "n_frontiers": len(frontiers), "kind": kind}
        trace["eval"] = ev
        prev = st.target.cell if st.target is not None and st.target.kind == kind else None
        if not frontiers:
            st.target = None
            return
        anchors = np.array([f.anchor for f in frontiers], dtype=np.float64)
        if cfg.decision.policy == "nearest_frontier":
            k = int(np.argmin([f.distance_cells for f in frontiers]))
            ev.update(policy="nearest_frontier", frontiers=[_frontier_record(f) for f in frontiers], choice=k)
            st.target = _Target(frontiers[k].anchor, kind, -frontiers[k].distance_cells)
            return
        answer, why = self._ask_judge(obs, frontiers, shared)
        scores = score_frontiers(frontiers, answer, cfg.bvm, cfg.scoring, why)
        detail = getattr(self.judge, "last_detail", None) if why != "no_judge" else None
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

    def _mark_seen(self) -> None:
        """Add the last frame's visible cells to what this goal has seen."""
        frame = self.mapper.last_frame
        if self.state is not None and frame is not None and frame.visible.size:
            r0, r1, c0, c1 = frame.window
            self.state.seen[r0:r1, c0:c1] |= frame.visible

    def _obstacles(self, shared: SharedMap) -> np.ndarray:
        return shared.obstacle | self._collisions if self._collisions.any() else shared.obstacle

    def _forget_collisions_near(self, cell: tuple[int, int], radius_m: float) -> None:
        r = max(1, round(radius_m / self.cfg.map.resolution_m))
        r0, c0 = cell
        self._collisions[max(0, r0 - r) : r0 + r + 1, max(0, c0 - r) : c0 + r + 1] = False

    def _frontiers(self, free: np.ndarray, unknown: np.ndarray, reach: np.ndarray, shared: SharedMap):
        cfg = self.cfg
        found = extract_frontiers(
            free,
            unknown,
            reach,
            shared.mu,
            shared.var,
            cfg.nav.min_frontier_cells,
            cfg.nav.frontier_spacing_m / cfg.map.resolution_m,
            cfg.decision.frontier_stat_radius_px,
        )
        black = np.array(self.state.blacklist).reshape(-1, 2)
        return [f for f in found if reidentify(black, f.anchor, cfg.allocator.reidentify_radius_px) is None]

    def _ask_judge(self, obs: Observation, frontiers: list[Frontier], shared: SharedMap):
        """(answer or None, why there is none). The judge returns within its own budget."""
        if isinstance(self.judge, NoJudge):
            return None, "no_judge"
        self.decisions += 1
        st = self.state
        xs, ys = self.grid.cell_to_world([f.anchor[0] for f in frontiers], [f.anchor[1] for f in frontiers])
        occupancy = np.where(self._obstacles(shared), 1, np.where(shared.explored, 0, -1)).astype(np.int8)
        labels = (
            ()
            if self._last_report is None
            else tuple(d.label for d, p in self._last_report.others if p.accepted and d.label)
        )
        request = JudgeRequest(
            decision_id=self.decisions,
            agent=self.id,
            step=st.session.steps,
            goal=st.session.goal,
            pose=obs.pose,
            frontiers=tuple(frontiers),
            frontier_xy=tuple(zip(map(float, xs), map(float, ys), strict=True)),
            rgb=obs.rgb,
            goal_index=st.goal_index,
            steps_left=st.session.max_steps - st.session.steps,
            occupancy=occupancy,
            grid=self.grid,
            camera=(self._intrinsics, CameraMount.from_config(self.cfg.camera)),
            detections=labels,
        )
        answer = self.judge.judge(request)
        if answer is None:
            return None, getattr(self.judge, "last_status", "no_answer")
        if answer.decision_id != request.decision_id:
            return None, "stale"  # an answer to an earlier decision is never applied to this one
        return answer, ""

    def _plan(self, start, goal: np.ndarray, shared: SharedMap, trace) -> PlanResult:
        plan = self.planner.plan(start, goal, self._obstacles(shared), shared.explored, True, shared.visited)
        trace["plan"] = {
            "dist": plan.distance_cells if math.isfinite(plan.distance_cells) else None,
            "stg": None if plan.stg is None else list(plan.stg),
            "reached": plan.reached,
            "reused": plan.reused,
            "dilation": plan.dilation_cells,
        }
        return plan

    def _move(self, pose: Pose2D, plan: PlanResult, trace) -> Action:
        x, y = self.grid.cell_to_world(*plan.stg)
        return action_towards(pose.yaw, math.atan2(float(y) - pose.y, float(x) - pose.x), self._turn)

    def _match_near(self) -> float | None:
        """Best match score of this goal's accepted detections within the stop-gate distance."""
        p, limit = self._last_pose, self.cfg.stop_gate.max_stop_distance_m
        near = [m for x, y, m in self.state.matches if p and math.hypot(x - p.x, y - p.y) <= limit]
        return max(near) if near else None

    def _propose_stop(self, trace, proj_dist: float | None) -> Action:
        gate = check_stop(
            proj_dist, self.cfg.stop_gate, self._match_near(), self.cfg.perception.match_threshold
        )
        trace["stop_gate"] = {"allowed": gate.allowed, "reason": gate.reason}
        if gate.allowed:
            return Action.STOP
        return Action.FORWARD if self.cfg.stop_gate.rejected_action == "forward" else Action.TURN_LEFT

    def _finish(self, action: Action | None, status: str, trace) -> StepResult:
        st = self.state
        if action is not None:
            st.session.steps += 1
        self._last_action = action
        trace["action"] = None if action is None else action.name
        target = None if st.target is None else st.target.cell
        trace["target"] = None if target is None else list(target)
        return StepResult(action, status, target, trace if self.cfg.decision.trace else None)


def _frontier_record(f: Frontier) -> dict[str, Any]:
    return {"anchor": list(f.anchor), "size": f.size, "mu": f.mu, "var": f.var, "dist": f.distance_cells}
