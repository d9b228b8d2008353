"""An agent that never pushes against a wall: a blocked FORWARD changes what it does within two
steps, it does not send a FORWARD into an obstacle it knows about, and when it makes no progress
while it wants to move, it rotates in place to re-map and re-plans (all recorded in the trace)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import closed_loop, level_cfg, make_cfg, shoot

from edge.decision.actions import Action, wrap_angle
from edge.decision.agent import Agent, Observation
from edge.decision.goals import Goal
from edge.decision.planner import FMMPlanner
from edge.demo.boxworld import Box, room_walls
from edge.geometry.transforms import Pose2D

UNICORN = Goal("object", "unicorn")  # nothing to find: the agent explores
ROOM = room_walls(-3.0, -2.0, 3.0, 2.0)

SCENARIOS = {
    # Facing a wall 0.3 m away: the Stretch camera reads 0.30 m everywhere (the reported failure).
    "wall": (ROOM, Pose2D(3.0 - 0.3, 0.0, 0.0)),
    # In a corner, 0.3 m from both walls, facing it.
    "corner": (ROOM, Pose2D(3.0 - 0.3, 2.0 - 0.3, math.pi / 4)),
    # A 0.3 m high box just ahead, below the camera's view (it sees the floor from ~1.9 m on).
    "low": ([*ROOM, Box(0.2, -0.6, 0.0, 0.5, 0.6, 0.3)], Pose2D(0.0, 0.0, 0.0)),
}


def _blocked_forwards(results, poses):
    """Indices of FORWARDs the world refused (the pose did not change)."""
    return [
        i for i in range(len(results) - 1) if results[i].action == Action.FORWARD and poses[i + 1] == poses[i]
    ]


@pytest.mark.parametrize(
    ("profile", "scenario"),
    [("sim_goat", "wall"), ("sim_goat", "corner"), ("sim_goat", "low"), ("go1", "wall")],
)
def test_the_agent_moves_freely_and_never_repeats_a_blocked_forward(profile, scenario):
    cfg = make_cfg(profile)
    boxes, start = SCENARIOS[scenario]
    agent = Agent(cfg)
    agent.start_goal(UNICORN, 0.0)
    results, poses = closed_loop(agent, cfg, boxes, start, 999, max_steps=30)
    blocked = _blocked_forwards(results, poses)
    # Never the same blocked FORWARD (same pose, same heading) more than twice, never three in a row.
    attempts: dict = {}
    for i in blocked:
        key = (round(poses[i].x, 3), round(poses[i].y, 3), round(poses[i].yaw % (2 * math.pi), 3))
        attempts[key] = attempts.get(key, 0) + 1
    assert max(attempts.values(), default=0) <= 2, attempts
    assert not any(
        b - a == 1 and c - b == 1 for a, b, c in zip(blocked, blocked[1:], blocked[2:], strict=False)
    )
    # Within two steps of a blocked FORWARD the agent does something else (here: the very next step).
    for i in blocked:
        assert results[i + 1].action != Action.FORWARD or poses[i + 2] != poses[i + 1], i
        assert results[i + 1].trace["blocked"] is True
    # It gets moving within a few steps, and away from where it started.
    moved = [
        i for i in range(len(results) - 1) if poses[i + 1] != poses[i] and results[i].action == Action.FORWARD
    ]
    assert moved and moved[0] <= 12, moved
    assert max(math.hypot(p.x - start.x, p.y - start.y) for p in poses) >= 0.5


def test_a_forward_into_a_mapped_wall_is_vetoed_and_not_turned_back_to():
    """The plan says FORWARD, the wall 0.3 m ahead is in the map: the agent turns to the nearest
    heading whose FORWARD is clear (recorded), does not turn straight back while on that spot,
    and goes forward once it faces that heading."""
    from helpers import shoot

    from edge.decision.shared_map import SharedMap

    cfg = make_cfg("sim_goat")
    boxes, pose = SCENARIOS["wall"]
    agent = Agent(cfg)
    agent.start_goal(UNICORN, 0.0)
    depth, _ = shoot(cfg, boxes, pose)
    agent.observe(Observation(depth, pose, 0.0))
    shared = SharedMap.from_mappers([agent.mapper])
    trace: dict = {}
    turned = agent.motion.guard(Action.FORWARD, pose, pose.yaw + 0.1, shared, trace)
    assert turned == Action.TURN_LEFT  # towards the side the plan's bearing lies on
    assert "from the footprint's path" in trace["forward_vetoed"]
    heading = agent.motion.veto[1]
    assert (
        agent.motion.forward_clearance(pose, heading, shared) >= cfg.nav.robot_radius_m - 0.05 * 0.7072
    )  # clear
    back: dict = {}
    assert agent.motion.guard(Action.TURN_RIGHT, pose, pose.yaw + 0.1, shared, back) == Action.TURN_LEFT
    assert back["forward_vetoed"] == "turning to the heading chosen after a refusal here"
    there = Pose2D(pose.x, pose.y, heading)
    assert agent.motion.guard(Action.TURN_RIGHT, there, pose.yaw + 0.1, shared, {}) == Action.FORWARD
    clear = Pose2D(0.0, 0.0, math.pi)  # elsewhere, facing open space: FORWARD goes through
    assert agent.motion.guard(Action.FORWARD, clear, clear.yaw, shared, {}) == Action.FORWARD


def test_collision_marks_drop_the_reused_distance_field():
    cfg = level_cfg()
    agent = Agent(cfg)
    agent.start_goal(UNICORN, 0.0)
    boxes = room_walls(-4.0, -4.0, 4.0, 4.0)
    pose = Pose2D(0.0, 0.0, 0.0)
    from helpers import shoot

    depth, _ = shoot(cfg, boxes, pose)
    first = agent.step(Observation(depth, pose, 0.0))
    again = agent.step(Observation(depth, pose, 0.5))
    assert again.trace["plan"]["reused"] is True  # nothing changed: the field is reused
    agent._last_action = Action.FORWARD  # that FORWARD did not move: a collision
    blocked = agent.step(Observation(depth, pose, 1.0))
    assert blocked.trace["blocked"] is True
    assert blocked.trace["plan"]["reused"] is False
    assert blocked.action != Action.FORWARD
    assert first.trace["plan"]["stg"] is not None


def test_no_progress_while_moving_triggers_a_recorded_recovery():
    """Wheels that slip: the camera sees open floor, every action is accepted, the robot never
    moves. After ``stuck_window_steps`` the agent rotates in place, then re-plans without the
    target it was stuck on."""
    cfg = level_cfg(**{"nav.stuck_window_steps": 12})
    agent = Agent(cfg)
    agent.start_goal(UNICORN, 0.0)
    depth = np.full((cfg.camera.height, cfg.camera.width), 50.0, np.float32)  # nothing within range
    yaw, steps = 0.0, []
    for t in range(40):
        res = agent.step(Observation(depth, Pose2D(0.0, 0.0, yaw), 0.5 * t))
        steps.append(res)
        if res.action == Action.TURN_LEFT:
            yaw += math.radians(cfg.nav.turn_deg)
        elif res.action == Action.TURN_RIGHT:
            yaw -= math.radians(cfg.nav.turn_deg)
    started = [i for i, r in enumerate(steps) if "reason" in r.trace.get("recovery", {})]
    assert started, "the stuck detector never fired"
    k = started[0]
    assert k <= 12 + 1
    rec = steps[k].trace["recovery"]
    assert rec["reason"].startswith("no progress") and rec["turns"] == 12
    turns = steps[k : k + 12]
    assert all(r.action == Action.TURN_LEFT and r.trace["mode"] == "recovery" for r in turns)
    assert steps[k + 12].trace["eval"]["due"] == "stuck recovery"  # then a fresh plan
    if rec["dropped_target"] is not None:
        assert rec["dropped_target"] != steps[k + 12].trace["target"]


def test_short_term_goals_keep_the_footprint_off_visible_obstacles():
    """A corridor (rows 2-14) with a pillar reaching down to row 7: the straight line at row 10
    passes 3 cells from it. With the robot's radius of 3.4 cells every short-term goal keeps its
    centre at least that far from every obstacle; without it (inflation 1) a waypoint comes closer."""
    obstacle = np.zeros((17, 80), bool)
    obstacle[0:2, :] = True
    obstacle[15:, :] = True
    obstacle[2:8, 30:33] = True
    explored = np.ones_like(obstacle)
    goal = np.zeros_like(obstacle)
    goal[10, 75] = True
    walls = np.argwhere(obstacle)

    def walk(planner):
        pos, closest = (10, 4), np.inf
        for _ in range(30):
            plan = planner.plan(pos, goal, obstacle, explored, False)
            if plan.reached or plan.stg is None:
                return plan, closest
            closest = min(closest, np.hypot(walls[:, 0] - plan.stg[0], walls[:, 1] - plan.stg[1]).min())
            pos = plan.stg
        return plan, closest

    plan, closest = walk(FMMPlanner(5, 3, 1, 1, footprint_cells=3.4))
    assert plan.reached and closest > 3.4
    plan, closest = walk(FMMPlanner(5, 3, 1, 1))
    assert plan.reached and closest < 3.4


def test_collision_marks_never_seal_the_way_the_body_came_in():
    """A doorway the body only just fits: from the spot inside it every FORWARD is blocked but the
    one back the way it came. The marks the blocked ones lay (a footprint wide, ahead) cover the
    way back as well; where the body has been no mark counts, so the agent still gets out (before,
    it turned on that spot for the rest of its life: whole chains of subtasks in the bundled set
    ended with the budget spent and the robot where it had started them)."""
    cfg = level_cfg(**{"nav.stuck_window_steps": 400, "nav.shuttle_window_steps": 0})
    agent = Agent(cfg)
    agent.start_goal(UNICORN, 0.0)
    turn = math.radians(cfg.nav.turn_deg)
    outside, inside = Pose2D(-0.25, 0.0, 0.0), Pose2D(0.0, 0.0, 0.0)

    def see(pose, t, forward_before=False):
        if forward_before:
            agent._last_action = Action.FORWARD  # imposed: what the agent would have sent
        return agent.step(Observation(shoot(cfg, [], pose)[0], pose, 0.5 * t))

    see(outside, 0)
    see(inside, 1, forward_before=True)  # it came in from the west
    n = round(2 * math.pi / turn)
    for k in range(1, n):  # every other heading was tried and blocked: a mark ahead of each
        see(Pose2D(0.0, 0.0, k * turn), 1 + k, forward_before=True)
    # The marks alone would refuse the way back: one lies within the footprint's clearance of it.
    marks = agent.motion.marks.collisions.read((-20, 20, -20, 20))["on"]
    rows, cols = np.nonzero(marks)
    x, y = agent.grid.lattice_to_world(rows - 20, cols - 20)
    clear = cfg.nav.robot_radius_m - cfg.map.resolution_m * math.sqrt(0.5)
    back = [(-0.5 * cfg.nav.forward_m, 0.0), (-cfg.nav.forward_m, 0.0)]
    assert min(np.hypot(x - bx, y - by).min() for bx, by in back) < clear

    pose, t = Pose2D(0.0, 0.0, 0.0), n + 1
    while (pose.x, pose.y) == (0.0, 0.0) and t < n + 60:
        res = see(pose, t)
        t += 1
        if res.action == Action.FORWARD and abs(wrap_angle(pose.yaw - math.pi)) < turn / 2:
            pose = pose.compose_forward(cfg.nav.forward_m)  # the only way out
        elif res.action in (Action.TURN_LEFT, Action.TURN_RIGHT):
            pose = Pose2D(pose.x, pose.y, pose.yaw + (turn if res.action == Action.TURN_LEFT else -turn))
    assert math.hypot(pose.x - outside.x, pose.y - outside.y) < 1e-6, f"still inside after {t - n - 1} steps"
