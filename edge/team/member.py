"""The runtime's side of the team: what one robot's step takes from, and gives to, its peers.

Per step (``Runtime._step_sync``, on the core thread): ``world_pose`` puts the robot's pose in
the shared frame; after ``observe``, ``before_decide`` takes in what arrived and says whether a
peer already ended the current goal (its accepted STOP ends the goal for the whole team, the
in-process team's rule); the agent decides on ``sources`` (its own map fused with every peer's
last known tiles, the prior counted once, as ``SharedMap`` does in process) with ``peer_targets``
(the live claims of the robots ahead of it in robot-id order, for the same goal); ``after_step``
publishes its map delta at ``map.update_hz``, its claim, a STOP as a goal event, and a heartbeat.

Goal consistency: a goal is named by its ``goal_id`` (the same on every robot: the operator's
goal stream, or the simulator's ``episode/subtask``) and its index in the stream. A STOP for a
goal id ends that goal on every robot that works on it, or that starts it later (goal events are
kept by the middleware for late joiners).

``pace``: in lockstep simulation only, a robot waits (at most ``pace_timeout_s``) until its live
peers have caught up, so that N processes advance step by step as the in-process team does. A
robot on real time never waits for anyone.
"""

from __future__ import annotations

import math
import time

from edge.config.schema import EdgeConfig
from edge.decision.actions import Action
from edge.decision.agent import StepResult
from edge.geometry.transforms import Pose2D
from edge.mapping.mapper import TiledLayers
from edge.team.link import TeamLink
from edge.team.transport import Transport


def to_world(pose: Pose2D, origin: tuple[float, float, float]) -> Pose2D:
    """``pose`` (in this robot's odometry frame) in the shared frame, given the odometry origin."""
    ox, oy, oyaw = origin
    c, s = math.cos(oyaw), math.sin(oyaw)
    yaw = math.atan2(math.sin(pose.yaw + oyaw), math.cos(pose.yaw + oyaw))
    return Pose2D(ox + c * pose.x - s * pose.y, oy + s * pose.x + c * pose.y, yaw)


class TeamMember:
    def __init__(
        self,
        cfg: EdgeConfig,
        transport: Transport,
        *,
        robot_id: str | None = None,
        pace: bool = False,
        pace_timeout_s: float = 2.0,
    ):
        self.cfg = cfg
        self.link = TeamLink(cfg, transport, robot_id)
        self.robot = self.link.robot
        self.pace, self.pace_timeout_s = pace, pace_timeout_s
        self.done_by_peer: dict[str, str] = {}  # goal id -> the robot whose STOP ended it
        self.found_by_peer: dict[
            str, list[tuple[str, tuple[float, float] | None]]
        ] = {}  # goal id -> (robot, xy)
        self._found_sent = False  # this robot announced the current goal as found
        self.goal_id = ""
        self.goal_index = -1
        self.steps = 0  # decisions on the current goal
        self.waited_s = 0.0

    def world_pose(self, pose: Pose2D) -> Pose2D:
        if self.cfg.team.frame == "initial_pose":
            return to_world(pose, self.cfg.team.initial_pose)
        return pose

    def start_goal(self, goal_id: str) -> None:
        """A new goal of the stream. Without an id it is named by its index in the stream
        (``#<index>``): every robot must then get the same goals in the same order."""
        if not goal_id or goal_id != self.goal_id:
            self.goal_index += 1
            self.goal_id = goal_id or f"#{self.goal_index}"
            self.steps = 0
            self._found_sent = False
            self.link.start_goal(self.goal_index)
            self.link.publish_goal_event("switch", self.goal_index, goal_id)

    def _take_events(self) -> None:
        for ev in self.link.take_events():
            if ev.event == "stop":
                self.done_by_peer.setdefault(ev.goal_id, ev.env.robot)
            elif ev.event == "found":
                self.found_by_peer.setdefault(ev.goal_id, []).append((ev.env.robot, ev.xy))

    def before_decide(self) -> str | None:
        """Take in the peers' messages; why the current goal is already over for the team (a
        peer's STOP, or live peers already on a later goal index), or None."""
        self.link.poll()
        self._take_events()
        if self.pace:
            self._wait_for_peers()
        by = self.done_by_peer.get(self.goal_id)
        if by is not None:
            return by
        ahead = [r for r, p in self.link.peers.items() if p.alive and p.goal_index > self.goal_index]
        if ahead:
            return f"the team (goal index {max(self.link.peers[r].goal_index for r in ahead)})"
        return None

    def _wait_for_peers(self) -> None:
        """Lockstep across processes: predecessors (lower ids) must have made this step's decision,
        successors the previous one (the in-process order: robot i sees targets of j < i)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < self.pace_timeout_s:
            behind = False
            for r, p in self.link.peers.items():
                if not p.alive or p.goal_index != self.goal_index:
                    continue  # a lost peer, or one on another goal, is not waited for
                need = self.steps + 1 if r < self.robot else self.steps
                if p.step < need:
                    behind = True
            if not behind or self.goal_id in self.done_by_peer:
                break
            time.sleep(0.002)
            self.link.poll()
            self._take_events()
        self.waited_s += time.monotonic() - t0

    def sources(self) -> list[TiledLayers]:
        return list(self.link.peer_maps())

    def peer_targets(self) -> list[tuple[int, int]]:
        return self.link.peer_targets(self.goal_index)

    def after_step(
        self,
        mapper: TiledLayers,
        result: StepResult | None,
        now: float,
        xy=None,
        score: float = 0.0,
        found: bool = False,
    ) -> None:
        """Publish what this step changed; ``now`` is the runtime's clock (the delta rate); ``score``
        the chosen target's allocation score; ``found``: the robot now drives to a goal candidate
        (announced once per goal, with the robot's position)."""
        self.link.publish_map(mapper, now)
        if result is not None:
            self.steps += 1
            self.link.publish_claim(self.goal_index, self.goal_id, result.target, score)
            if found and not self._found_sent:
                self._found_sent = True
                self.link.publish_goal_event("found", self.goal_index, self.goal_id, xy)
            if result.action == Action.STOP:
                for _ in range(2):  # sent twice: a reliable topic, but the goal's end must not be missed
                    self.link.publish_goal_event("stop", self.goal_index, self.goal_id, xy)
        self.link.heartbeat(
            self.goal_index, mapper.version, self.steps, force=self.pace or result is not None
        )

    def status(self) -> dict:
        return {**self.link.status(), "goal_index": self.goal_index, "waited_s": round(self.waited_s, 3)}

    def close(self) -> None:
        self.link.close()
