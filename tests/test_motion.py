"""Motion (``edge/decision/motion.py``) on hand-drawn maps, without an Agent: the blocked flag,
the forward guard's clearance and refusal worked by hand, the kept escape heading, a plan down an
open room, and the way back from beyond the hard limit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import hand_map, make_cfg

from edge.decision.actions import Action
from edge.decision.motion import Motion
from edge.geometry.transforms import Pose2D

RES = 0.05
ROOM = (-20, 20, -20, 60)  # rows (y) -1 .. 1 m, cols (x) -1 .. 3 m, all explored


def _motion(obstacle_cells=()):
    """go1 (radius 0.32 m, FORWARD 0.25 m, 30 degree turns) on ROOM, free but for the lattice
    ``obstacle_cells``."""
    cfg = make_cfg("go1")
    obstacle = np.zeros((ROOM[1] - ROOM[0], ROOM[3] - ROOM[2]), bool)
    for r, c in obstacle_cells:
        obstacle[r - ROOM[0], c - ROOM[2]] = True
    mapper, shared = hand_map(cfg, ROOM, obstacle)
    return cfg, Motion(cfg, mapper.grid, mapper.geometry), shared


def _centre(cell):
    return Pose2D((cell[1] + 0.5) * RES, (cell[0] + 0.5) * RES, 0.0)


def test_a_forward_that_did_not_move_is_blocked_and_marks_the_cells_ahead():
    _, m, shared = _motion()
    here = Pose2D(0.0, 0.0, 0.0)
    assert m.moved(None, None, here) is False and not m.has_marks()
    assert m.moved(Action.FORWARD, here, Pose2D(0.1, 0.0, 0.0)) is True  # 0.1 m < 0.2 m
    assert m.has_marks() and m.blocked
    assert m.forward_refusal(Pose2D(0.1, 0.0, 0.0), shared) == "the last FORWARD from here was blocked"
    assert m.moved(Action.FORWARD, Pose2D(0.1, 0.0, 0.0), Pose2D(0.35, 0.0, 0.0)) is False  # moved 0.25
    assert m.moved(Action.TURN_LEFT, Pose2D(0.35, 0.0, 0.0), Pose2D(0.35, 0.0, 0.5)) is False


def test_forward_clearance_and_refusal_by_hand():
    # One obstacle cell at lattice (0, 10): centre (0.525, 0.025). From (0.025, 0.025) facing +x,
    # one FORWARD ends at (0.275, 0.025): 0.25 m from it (the midpoint is 0.375 m away).
    _, m, shared = _motion([(0, 10)])
    pose = _centre((0, 0))
    assert m.forward_clearance(pose, 0.0, shared) == pytest.approx(0.25)
    # Refused below the radius less half a cell diagonal: 0.32 - 0.05 * sqrt(0.5) = 0.2846 m.
    assert m.forward_refusal(pose, shared) == "an obstacle 0.25 m from the footprint's path (radius 0.32 m)"
    # Turned 30 degrees left the end lands at (0.2415, 0.15): 0.3098 m from it, clear.
    assert m.forward_clearance(pose, math.radians(30), shared) == pytest.approx(0.3098, abs=1e-4)
    # Facing away nothing is within the radius: capped at 0.32 m.
    assert m.forward_clearance(pose, math.pi, shared) == pytest.approx(0.32)


def test_the_guard_turns_to_the_nearest_clear_heading_and_keeps_it_on_this_spot():
    _, m, shared = _motion([(0, 10)])
    pose = _centre((0, 0))
    trace: dict = {}
    # The plan's bearing is 0.1 rad left of straight ahead: +30 degrees is the nearest clear heading.
    assert m.guard(Action.FORWARD, pose, 0.1, shared, trace) == Action.TURN_LEFT
    assert trace["forward_vetoed"].startswith("an obstacle 0.25 m")
    assert m.veto == ((pose.x, pose.y), pytest.approx(math.radians(30)))
    back: dict = {}  # a plan saying TURN_RIGHT on this spot is not followed back into the refusal
    assert m.guard(Action.TURN_RIGHT, pose, 0.1, shared, back) == Action.TURN_LEFT
    assert back["forward_vetoed"] == "turning to the heading chosen after a refusal here"
    facing = Pose2D(pose.x, pose.y, math.radians(30))
    there: dict = {}
    assert m.guard(Action.TURN_RIGHT, facing, 0.1, shared, there) == Action.FORWARD
    assert there["forward_vetoed"] == "forward on the heading chosen after a refusal here"
    assert m.guard(Action.STOP, pose, 0.1, shared, {}) == Action.STOP  # a STOP is never vetoed
    elsewhere = Pose2D(1.0, 0.5, 0.0)  # moved on: the refusal was about another spot
    assert m.guard(Action.FORWARD, elsewhere, 0.0, shared, {}) == Action.FORWARD and m.veto is None


def test_a_plan_across_the_open_room_steps_five_cells_towards_the_goal():
    _, m, shared = _motion()
    start = (0, 0)

    def goal_mask(crop):
        g = np.zeros(crop.grid.shape, bool)
        g[crop.local((0, 40))] = True
        return g

    trace: dict = {}
    plan = m.plan(start, (0, 1, 40, 41), goal_mask, b"hand", shared, 0, trace)
    assert plan.reachable and not plan.reached and plan.stg == (0, 5)  # fmm.step_size_cells
    assert plan.distance_cells == pytest.approx(40, abs=1.0)
    # The crop: the agent and its goal grown by 5 m (100 cells), within the explored box grown by
    # the planner's 10 cells (rows -30 .. 30, cols -30 .. 70): 60 x 100 cells, at full resolution.
    assert trace["plan"]["crop"] == [60, 100] and "guided" not in trace["plan"]
    assert trace["plan"]["reused"] is False
    again: dict = {}
    m.plan(start, (0, 1, 40, 41), goal_mask, b"hand", shared, 1, again)
    assert again["plan"]["reused"] is True  # same goal, same map: the field is reused
    m.replan()
    m.plan(start, (0, 1, 40, 41), goal_mask, b"hand", shared, 2, again)
    assert again["plan"]["reused"] is False
    # Facing the short-term goal (0.275, 0.025) from the start's centre: FORWARD.
    assert m.move(_centre(start), plan, shared, {}) == Action.FORWARD


def test_beyond_the_hard_limit_the_agent_heads_back():
    # go1's hard limit is 100 m each way: from x = 150 m the mapped square lies due -x.
    _, m, shared = _motion()
    trace: dict = {}
    facing_up = Pose2D(150.0, 0.0, math.pi / 2)
    assert m.return_inside(facing_up, shared, trace) == Action.TURN_LEFT
    assert trace["mode"] == "map_limit" and "beyond the map's hard limit" in trace["map_limit"]
    assert m.return_inside(Pose2D(150.0, 0.0, math.pi), shared, {}) == Action.FORWARD
