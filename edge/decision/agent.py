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
   FMM plan to the chosen anchor;
and watch the progress: no progress while motion is wanted rotates in place to re-map, then
re-plans without the target it was stuck on; a shuttle between two spots gives the target up and
backs out along the way the agent came.

The agent is a short loop over its policies, each in its own module and each given the goal's
state (``state.GoalState``) explicitly: ``pursuit`` (goal candidates, remembered objects),
``exploration`` (frontiers, scoring, the judge and its late answers), ``motion`` (planning, the
forward guard, collision marks), ``recovery`` (stuck and shuttle detectors) and ``stopping``
(proposal, DistGate, confirmation). The trace records what each of them did.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

import numpy as np

from edge.config.schema import EdgeConfig
from edge.decision.actions import Action
from edge.decision.exploration import Exploration
from edge.decision.goals import Goal, GoalSession
from edge.decision.judge import FrontierJudge, NoJudge
from edge.decision.late import LateAnswers
from edge.decision.memory import ObjectMemory
from edge.decision.motion import Motion
from edge.decision.planner import FMMPlanner
from edge.decision.pursuit import Arrived, Pursuit
from edge.decision.questions import Questions
from edge.decision.recovery import Recovery
from edge.decision.shared_map import SharedMap
from edge.decision.state import GoalState, Observation, StepResult, bool_store, mark_seen
from edge.decision.stop_evidence import Sighting
from edge.decision.stopping import Closer, Stopping
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import Pose2D
from edge.mapping.frame import intrinsics_from_config
from edge.mapping.goal_projector import nearest_cell
from edge.mapping.mapper import Mapper, MappingReport

__all__ = ["Agent", "Observation", "StepResult"]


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
        self.memory = ObjectMemory(cfg.memory) if cfg.memory.enabled else None
        self.state: GoalState | None = None
        self.questions = Questions(self.judge, agent_id, self._intrinsics, cfg.camera)
        self.late = LateAnswers(self.judge, cfg.vlm.late_answers == "apply", cfg.vlm.late_match_px)
        self.motion = Motion(cfg, self.grid, self.geometry)
        self.pursuit = Pursuit(cfg, self.grid, self.geometry, self.motion, self.memory)
        self.exploration = Exploration(cfg, self.grid, self.motion, self.questions, self.late)
        self.stopping = Stopping(cfg, self.grid, self.questions, self.motion.replan)
        self.recovery = Recovery(cfg.nav, self.memory, self.motion.replan)
        self._last_action: Action | None = None
        self._last_pose: Pose2D | None = None
        self._last_report: MappingReport | None = None
        self._goals_started = 0

    # What the runtime, the harness and the benchmarks read.
    @property
    def planner(self) -> FMMPlanner:
        return self.motion.planner

    @property
    def decisions(self) -> int:
        """The last decision id given to the judge."""
        return self.questions.decisions

    @property
    def late_counts(self) -> Counter[str]:
        return self.late.counts

    @property
    def confirm_counts(self) -> Counter[str]:
        return self.stopping.counts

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
        self.state = GoalState(session, seen=bool_store(self.geometry), goal_index=self._goals_started)
        self._goals_started += 1
        self.mapper.start_goal()
        self.motion.start_goal()
        self.recovery.start_goal()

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
        self.motion.moved(self._last_action, self._last_pose, obs.pose)
        detections = None if obs.goal_detections is None else list(obs.goal_detections)
        report = self.mapper.update(
            obs.depth, obs.pose, obs.relevance, detections, obs.object_detections, obs.detected_on
        )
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
        if self.state is not None:
            before = len(self.state.sightings)
            for det, proj in zip(detections, report.projections, strict=True) if detections else ():
                if proj.accepted:
                    x, y = self.grid.cell_to_world(proj.rows, proj.cols)
                    m = None if det.match_score is None else float(det.match_score)
                    self.state.sightings.append(
                        Sighting(float(x.mean()), float(y.mean()), float(det.confidence), m)
                    )
            if self.cfg.verify.enabled:
                hits = [(s.x, s.y) for s in self.state.sightings[before:]]  # this frame's sightings
                v = self.cfg.verify
                cells, rivals = None, []
                if v.by_cells or v.rival_ratio > 0:  # the places' coverage, in step with ``hits``
                    cells = [(p.rows, p.cols) for p in report.projections if p.accepted]
                if v.rival_ratio > 0:
                    goal = self.state.session.goal.label.strip().lower()
                    rivals = [
                        (p.rows, p.cols)
                        for d, p in report.others
                        if p.accepted and d.label.strip().lower() != goal
                    ]
                # misses only where the detections are this frame's (not an older frame's, async)
                frame = self.mapper.last_frame if obs.detected_on is None else None
                self.stopping.verification.observe(
                    self.state, obs.pose, hits, detections is not None, frame, cells, rivals
                )
        self._last_pose = obs.pose
        self._last_report = report
        mark_seen(self.state, self.mapper.last_frame)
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
        self.late.poll(obs.stamp, st.goal_index, trace)
        start = tuple(int(v) for v in self.grid.world_to_lattice(pose.x, pose.y))
        cands = self.pursuit.candidates(st, shared)
        near = nearest_cell(cands, self.grid, pose.x, pose.y)
        trace["proj_dist"] = None if near is None else near[2]
        if self._last_report is not None and self._last_report.projections:
            trace["detections"] = [p.reason for p in self._last_report.projections]
        if self.motion.blocked:
            trace["blocked"] = True

        if self.recovery.turning:
            return self._finish(self.recovery.turn(st, trace), "running", trace)
        if self.recovery.retracing:  # backing out of a shuttle: None when done, decide afresh
            back = self.recovery.back_out(pose, self.motion.blocked, self.motion.turn, trace)
            if back is not None:
                return self._finish(back, "running", trace)
        if not bool(self.geometry.inside(*start)):
            action = self.motion.return_inside(pose, shared, trace)
        else:
            action = None
            # Held: neither the candidates nor a memory of the goal, for now.
            held = self.pursuit.goal_held(st, trace)
            if cands[0].size and not held:
                action = self.pursuit.to_goal(st, start, pose, shared, cands, trace)
                if isinstance(action, Arrived):  # within the stop distance: DistGate, confirmation
                    # None: the judge refused the stop; explore (or drive to a memory) this step.
                    own = self._own_candidate(action.near, shared)
                    action = self.stopping.at_goal(st, obs, self._last_pose, action.near, trace, own)
                    if isinstance(action, Closer):  # another view before the STOP
                        bearing = math.atan2(action.near[1] - pose.y, action.near[0] - pose.x)
                        action = self.motion.head(pose, bearing, shared, trace)
            if action is None and self.memory is not None and not held:
                action = self.pursuit.to_memory(st, start, pose, shared, trace)
            if action is None and st.session.steps < self.cfg.decision.look_around_steps:
                # a goal next to the start but behind the camera is seen before the robot leaves
                trace["look_around"] = st.session.steps + 1
                action = Action.TURN_LEFT
            if action is None:
                action = self.exploration.explore(
                    st,
                    obs,
                    start,
                    shared,
                    peer_targets,
                    trace,
                    blocked=self.motion.blocked,
                    frame=self.mapper.last_frame,
                    report=self._last_report,
                )
            if action is None:  # nothing left to explore
                cands = self.pursuit.candidates(st, shared)
                action = self.stopping.nothing_left(st, obs, self._last_pose, cands, trace)
        action = self.recovery.check(st, action, pose, trace)
        status = "stopped" if action == Action.STOP else "running"
        return self._finish(action, status, trace)

    def _own_candidate(self, near: tuple[float, float, float], shared: SharedMap) -> bool:
        """Whether the candidate cell is on this agent's own goal evidence (always, alone)."""
        if len(shared.sources) == 1:
            return True
        r, c = (int(v) for v in self.grid.world_to_lattice(near[0], near[1]))
        rows, cols = self.mapper.candidate_cells()
        return bool(np.any((rows == r) & (cols == c)))

    def _finish(self, action: Action | None, status: str, trace) -> StepResult:
        st = self.state
        self.late.unclaimed(trace)  # an answer that arrived while the agent was not exploring
        if action is not None:
            st.session.steps += 1
        self._last_action = action
        trace["action"] = None if action is None else action.name
        target = None if st.target is None else st.target.cell
        trace["target"] = None if target is None else list(target)
        return StepResult(action, status, target, trace if self.cfg.decision.trace else None)
