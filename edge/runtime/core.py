"""The core thread's side of the robot process: the one agent, fed one perceived frame at a time
(mapping, then the decision, and the team's step around it), and what the pipeline needs back
(timings, the map snapshot for the event hooks, the goal's progress for checkpoints).

Everything here runs on the runtime's single core thread; the loop only hands work over and reads
the results, so the agent and its maps are never touched by two threads."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from edge.config.schema import EdgeConfig
from edge.decision.agent import Agent, Observation, StepResult
from edge.decision.goals import Goal
from edge.decision.shared_map import SharedMap
from edge.deferred import raw
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import Pose2D
from edge.perception.interface import PerceptionOutput
from edge.runtime.errors import SourceError
from edge.runtime.interfaces import CameraFrame, MapSnapshot
from edge.runtime.lifelong import Sections, export_sections, import_into


@dataclass
class StepOut:
    result: StepResult | None
    mapping_ms: float
    decision_ms: float | None
    snapshot: MapSnapshot | None


class CoreStep:
    """The agent and its per-goal bookkeeping. ``pending``: map and memory sections restored from a
    checkpoint, imported when the agent is built (the first frame brings the intrinsics)."""

    def __init__(self, cfg: EdgeConfig, judge=None, team=None, want_maps: bool = False):
        self.cfg, self.judge, self.team, self.want_maps = cfg, judge, team, want_maps
        self.agent: Agent | None = None
        self.pending: Sections | None = None
        self.progress: tuple[int, int, float] | None = None  # (goal gen, steps, seconds spent)
        self._intrinsics: Intrinsics | None = None
        self._gen: int | None = None

    def step(
        self,
        frame: CameraFrame,
        out: PerceptionOutput,
        goal: Goal | None,
        pose: Pose2D,
        gen: int | None,
        budget,
        decide: bool,
        interrupted: bool,
        goal_id: str = "",
    ) -> StepOut:
        team = self.team
        src = out.detected_on  # an async detector's result: its own frame, posed by the runtime
        if team is not None:
            pose = team.world_pose(pose)
            if src is not None:
                src = dataclasses.replace(src, pose=team.world_pose(src.pose))
        agent = self.ensure_agent(frame.intrinsics)
        if interrupted:
            agent.interrupted()
        if gen is not None and gen != self._gen:
            agent.start_goal(goal, frame.stamp, max_steps=budget[0], max_wall_s=budget[1])
            self._gen = gen
            if team is not None:
                team.start_goal(goal_id)
        obs = Observation(
            depth=frame.depth,
            pose=pose,
            stamp=frame.stamp,
            rgb=raw(frame, "rgb"),
            goal_detections=out.goal_detections,
            object_detections=out.object_detections,
            relevance=out.relevance,
            detected_on=src,
        )
        t0 = time.perf_counter()
        agent.observe(obs)
        t1 = time.perf_counter()
        result = None
        if decide and team is None:
            result = agent.decide(obs, SharedMap.from_mappers([agent.mapper]), [])
        elif decide:
            over = team.before_decide()
            if over is not None:  # the team's rule: a peer's accepted STOP ends the goal for everyone
                result = StepResult(None, f"goal ended by {over}", None, None)
            else:
                shared = SharedMap([agent.mapper, *team.sources()], self.cfg)
                result = agent.decide(obs, shared, team.peer_targets())
        if team is not None:
            target = agent.state.target if agent.state is not None else None
            score = target.score if target is not None else 0.0
            found = target is not None and target.kind == "goal"
            team.after_step(agent.mapper, result, frame.stamp, (pose.x, pose.y), score, found)
        t2 = time.perf_counter()
        if agent.state is not None and gen == self._gen:
            s = agent.state.session
            self.progress = (gen, s.steps, frame.stamp - s.start_stamp)
        snap = map_snapshot(agent, frame, pose, result, interrupted) if self.want_maps else None
        return StepOut(result, (t1 - t0) * 1e3, (t2 - t1) * 1e3 if decide else None, snap)

    def ensure_agent(self, intrinsics: Intrinsics) -> Agent:
        if self.agent is None:
            self.agent = Agent(self.cfg, 0, judge=self.judge, intrinsics=intrinsics)
            self._intrinsics = intrinsics
            if self.pending is not None:
                import_into(self.agent.mapper, self.agent.memory, self.pending)
                self.pending = None
        elif intrinsics != self._intrinsics:
            raise SourceError(
                f"camera intrinsics changed while running ({self._intrinsics} -> {intrinsics}); restart"
            )
        return self.agent

    def export(self) -> tuple[Sections, tuple[int, int, float] | None]:
        """The map and memory sections to checkpoint (the restored ones while no agent exists yet)."""
        if self.agent is None:
            return dict(self.pending or {}), None
        return export_sections(self.agent.mapper, self.agent.memory), self.progress


def map_snapshot(
    agent: Agent, frame: CameraFrame, pose: Pose2D, result: StepResult | None, interrupted: bool
) -> MapSnapshot:
    """What the map publishers and the recorder see of one step."""
    grid = agent.grid
    target = kind = None
    if agent.state is not None and agent.state.target is not None:
        x, y = grid.cell_to_world(*agent.state.target.cell)
        target, kind = (float(x), float(y)), agent.state.target.kind
    frontiers: tuple = ()
    ev = (result.trace or {}).get("eval") if result is not None else None
    if ev and ev.get("frontiers"):
        cells = [f["anchor"] for f in ev["frontiers"]]
        xs, ys = grid.cell_to_world([c[0] for c in cells], [c[1] for c in cells])
        frontiers = tuple(zip(map(float, xs), map(float, ys), strict=True))
    rows, cols = agent.mapper.candidate_cells()
    xs, ys = grid.cell_to_world(rows[:500], cols[:500])
    ros = agent.mapper.to_ros_occupancy()  # the explored bounding box (None before any update)
    if ros is None:
        occupancy, origin = np.zeros((0, 0), np.int8), (grid.origin_x, grid.origin_y)
    else:
        occupancy, origin = ros.data.reshape(ros.height, ros.width), (ros.origin_x, ros.origin_y)
    return MapSnapshot(
        stamp=frame.stamp,
        occupancy=occupancy,
        resolution_m=grid.resolution,
        origin_xy=origin,
        frontiers=frontiers,
        target=target,
        target_kind=kind,
        goal_candidates=tuple(zip(map(float, xs), map(float, ys), strict=True)),
        pose=pose,
        frame_seq=frame.seq,
        interrupted=interrupted,
        decided=result is not None,
    )
