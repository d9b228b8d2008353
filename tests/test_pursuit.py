"""Target pursuit (``edge/decision/pursuit.py``) on hand-drawn maps, without an Agent: the goal
candidates a refusal holds off, the hold after a shuttle, driving to the nearest candidate and
handing over to stopping within the stop distance, and remembered objects (driven to, or
forgotten when they prove wrong)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from helpers import hand_map, make_cfg

from edge.decision.actions import Action
from edge.decision.confirm import Refusal
from edge.decision.goals import Goal, GoalSession
from edge.decision.memory import ObjectMemory
from edge.decision.motion import Motion
from edge.decision.pursuit import Arrived, Pursuit
from edge.decision.state import GoalState, Target, bool_store
from edge.decision.stop_evidence import Sighting
from edge.geometry.transforms import Pose2D

RES = 0.05
ROOM = (-20, 20, -20, 80)  # rows (y) -1 .. 1 m, cols (x) -1 .. 4 m, explored and free
CHAIR = (slice(-1, 2), slice(60, 63))  # goal evidence on lattice rows -1..1, cols 60..62 (x 3.0 .. 3.15)
CHAIR_GOAL = Goal("object", "chair")


def _at(row, col, yaw=0.0):
    return Pose2D((col + 0.5) * RES, (row + 0.5) * RES, yaw)


def _setup(walls=(), chair=True):
    """go1 (stop distance 1 m: candidates grown by 20 - 3 - 1 = 16 cells) on ROOM."""
    cfg = make_cfg("go1")
    shape = (ROOM[1] - ROOM[0], ROOM[3] - ROOM[2])
    obstacle, goal = np.zeros(shape, bool), np.zeros(shape, bool)
    for r0, r1, c0, c1 in walls:
        obstacle[r0 - ROOM[0] : r1 - ROOM[0], c0 - ROOM[2] : c1 - ROOM[2]] = True
    if chair:
        rows, cols = CHAIR
        goal[rows.start - ROOM[0] : rows.stop - ROOM[0], cols.start - ROOM[2] : cols.stop - ROOM[2]] = True
    mapper, shared = hand_map(cfg, ROOM, obstacle, goal=goal)
    motion = Motion(cfg, mapper.grid, mapper.geometry)
    memory = ObjectMemory(cfg.memory)
    pursuit = Pursuit(cfg, mapper.grid, mapper.geometry, motion, memory)
    st = GoalState(GoalSession(CHAIR_GOAL, 0.0, 500, None), seen=bool_store(mapper.geometry))
    return pursuit, st, shared, memory


def test_the_candidates_without_those_a_refusal_holds_off():
    pursuit, st, shared, _ = _setup()
    assert pursuit.stop_cells == 16
    rows, cols = pursuit.candidates(st, shared)
    assert sorted(zip(rows.tolist(), cols.tolist(), strict=True)) == [
        (r, c) for r in range(-1, 2) for c in range(60, 63)
    ]
    st.refused = [Refusal(3.075, 0.025, 30)]  # the middle of the cluster, held before step 30
    st.session.steps = 29
    assert pursuit.candidates(st, shared)[0].size == 0  # all within vlm.confirm_radius_m (1 m)
    st.refused = [Refusal(2.0, 0.025, 30)]  # the nearest candidate (col 60) is 1.025 m away: all kept
    assert pursuit.candidates(st, shared)[0].size == 9
    st.refused = [Refusal(2.1, 0.025, 30)]  # col 60 (0.925 m) and col 61 (0.975 m) held off
    assert sorted(set(pursuit.candidates(st, shared)[1].tolist())) == [62]
    st.session.steps = 30  # the hold ran out
    assert pursuit.candidates(st, shared)[0].size == 9


def test_the_goal_is_held_until_the_step_named():
    pursuit, st, _, _ = _setup()
    assert pursuit.goal_held(st, {}) is False
    st.goal_hold_until, st.session.steps = 30, 10
    trace: dict = {}
    assert pursuit.goal_held(st, trace) is True
    assert trace["goal_held"] == "shuttled or stuck on the way to the goal: exploring until step 30"
    st.session.steps = 30
    assert pursuit.goal_held(st, {}) is False


def test_drives_to_the_nearest_candidate_and_arrives_within_the_stop_distance():
    pursuit, st, shared, _ = _setup()
    cands = pursuit.candidates(st, shared)
    trace: dict = {}
    assert pursuit.to_goal(st, (0, 0), _at(0, 0), shared, cands, trace) == Action.FORWARD
    assert st.target == Target((0, 60), "goal") and trace["mode"] == "goal"
    # The plan's goal set: the candidates grown by 16 cells, from col 44 on; 44 cells away.
    assert trace["plan"]["dist"] == pytest.approx(44, abs=1.0) and trace["plan"]["stg"] == [0, 5]
    # At col 42 (x 2.125) the nearest candidate (x 3.025) is 0.9 m away: within the stop distance.
    arrived = pursuit.to_goal(st, (0, 42), _at(0, 42), shared, cands, {})
    assert isinstance(arrived, Arrived) and arrived.near == pytest.approx((3.025, 0.025, 0.9))
    # At col 30 (1.5 m from it) facing +y: the short-term goal lies to the right.
    trace = {}
    assert pursuit.to_goal(st, (0, 30), _at(0, 30, math.pi / 2), shared, cands, trace) == Action.TURN_RIGHT
    assert trace["plan"]["stg"] == [0, 35] and not trace["plan"]["reached"]


def test_unreachable_candidates_are_no_action():
    box = [(-8, -6, -8, 9), (7, 9, -8, 9), (-8, 9, -8, -6), (-8, 9, 7, 9)]  # the agent walled in
    pursuit, st, shared, _ = _setup(walls=box)
    trace: dict = {}
    assert pursuit.to_goal(st, (0, 0), _at(0, 0), shared, pursuit.candidates(st, shared), trace) is None
    assert trace["goal_unreachable"] is True and st.target is None and "mode" not in trace


def test_a_remembered_chair_is_driven_to_and_forgotten_once_reached_unconfirmed():
    pursuit, st, shared, memory = _setup(chair=False)
    assert pursuit.to_memory(st, (0, 0), _at(0, 0), shared, {}) is None  # nothing remembered
    memory.remember("chair", 3.025, 0.025, 0.9, 0)
    trace: dict = {}
    assert pursuit.to_memory(st, (0, 0), _at(0, 0), shared, trace) == Action.FORWARD
    assert trace["memory"] == {"label": "chair", "xy": [3.025, 0.025], "confidence": 0.9}
    assert trace["mode"] == "memory" and st.target == Target((0, 60), "memory")
    there: dict = {}  # within 16 cells of it: reached, and the goal was not seen there
    assert pursuit.to_memory(st, (0, 46), _at(0, 46), shared, there) is None
    assert there["memory"]["dropped"] == "reached, not confirmed"
    assert memory.entries == [] and st.memory_target is None


def test_a_memory_beyond_the_hard_limit_is_forgotten():
    pursuit, st, shared, memory = _setup(chair=False)
    memory.remember("chair", 150.0, 0.0, 0.9, 0)  # go1's limit: 100 m
    trace: dict = {}
    assert pursuit.to_memory(st, (0, 0), _at(0, 0), shared, trace) is None
    assert trace["memory"]["dropped"] == "beyond the map's hard limit (map.max_extent_m): unreachable"
    assert memory.entries == [] and st.memory_target is None and "plan" not in trace


def test_a_weak_sighting_becomes_the_candidate_late_in_the_budget():
    """No candidate on the map (the goal's one detection stayed below the evidence threshold):
    from decision.fallback_after of the budget on, the strongest sighting is driven to."""
    pursuit, st, shared, _ = _setup(chair=False)
    pursuit.cfg = dataclasses.replace(
        pursuit.cfg, decision=dataclasses.replace(pursuit.cfg.decision, fallback_after=0.75)
    )
    st.sightings = [Sighting(2.0, 0.5, 0.4, 0.71), Sighting(3.0, -0.5, 0.5, 0.72), Sighting(1.0, 0.0, 0.2)]
    st.session.steps = 374  # 0.748 of 500
    assert pursuit.candidates(st, shared)[0].size == 0
    st.session.steps = 375
    rows, cols = pursuit.candidates(st, shared)
    assert (rows.tolist(), cols.tolist()) == ([-10], [60])  # 0.5 x 0.72 beats 0.4 x 0.71 and 0.2 x 1
    st.refused = [Refusal(3.0, -0.5, 1000)]  # held off: the next best
    assert [v.tolist() for v in pursuit.candidates(st, shared)] == [[10], [40]]
    action = pursuit.to_goal(st, (0, 0), _at(0, 0), shared, pursuit.candidates(st, shared), {})
    assert action is not None and st.target.kind == "goal"  # the planner reaches the fallback cell


def test_a_remembered_cell_outside_the_planning_window_marks_only_its_disk():
    """A guided plan rasterises the goal on a local window that may not hold the remembered cell:
    the disk is the one dilate_disk draws where the cell is inside, and stays correct outside (it
    used to index the window with the cell: an IndexError past its end, a wrapped cell before it)."""
    from edge.decision.pursuit import disk_mask
    from edge.geometry.grid import GridSpec, dilate_disk

    grid = GridSpec(20, 30, 0.05, row0=100, col0=200)
    inside = np.zeros(grid.shape, bool)
    inside[5, 7] = True
    assert np.array_equal(disk_mask(grid, (105, 207), 4), dilate_disk(inside, 4))
    right = disk_mask(grid, (110, 232), 4)  # local (10, 32): two columns past the window's last, 29
    # column 28 is 4 away (one cell, row 10), column 29 is 3 away (rows 8..12: 3^2 + 2^2 <= 4^2)
    assert right.sum() == 6 and right[10, 28:].tolist() == [True, True]
    assert right[8:13, 29].tolist() == [True] * 5
    before = disk_mask(grid, (95, 210), 3)  # five rows above the window: nothing in it
    assert not before.any()
