"""FMM planner on synthetic grids: corridor, rooms joined by doors, a dead end; reuse of the field."""

from __future__ import annotations

import numpy as np
import pytest

from edge.decision.planner import (
    FMMPlanner,
    dilation_radius_cells,
    distance_field,
    inflate,
    traversible_map,
)


def _walk(planner, start, goal, obstacle, explored, unknown_is_free=False, limit=200):
    """Follow short-term goals until reached; returns the list of cells visited."""
    path = [start]
    for _ in range(limit):
        plan = planner.plan(path[-1], goal, obstacle, explored, unknown_is_free)
        if plan.reached or not plan.reachable or plan.stg is None:
            return path, plan
        path.append(plan.stg)
    return path, plan


def corridor(h=20, w=80):
    obstacle = np.ones((h, w), bool)
    obstacle[5:15, 2:78] = False
    return obstacle


def test_dilation_derives_from_metres():
    assert dilation_radius_cells(0.17, 0.05) == 3  # the paper's 7x7 kernel
    assert dilation_radius_cells(0.32, 0.05) == 6  # Go1
    assert dilation_radius_cells(0.17, 0.10) == 2
    obs = np.zeros((15, 15), bool)
    obs[7, 7] = True
    assert inflate(obs, 3).sum() == 49


def test_distance_field_hand_values():
    trav = np.ones((30, 30), bool)
    goal = np.zeros_like(trav)
    goal[0, 0] = True
    d = distance_field(trav, goal)
    assert d[0, 10] == pytest.approx(10.0, abs=0.1)
    assert d[10, 10] == pytest.approx(10 * np.sqrt(2), rel=0.05)
    trav[:, 15] = False  # a full wall: the right side is unreachable
    d = distance_field(trav, goal)
    assert np.isinf(d[5, 20]) and np.isinf(d[:, 15]).all()


def test_corridor_is_traversed_in_step_sized_hops():
    obstacle = corridor()
    explored = np.ones_like(obstacle)
    goal = np.zeros_like(obstacle)
    goal[10, 74] = True
    planner = FMMPlanner(5, 3, 3, 1)
    path, plan = _walk(planner, (10, 6), goal, obstacle, explored)
    assert plan.reached
    hops = np.diff(np.array(path), axis=0)
    assert np.all(np.hypot(hops[:, 0], hops[:, 1]) <= 5.0 + 1e-9)
    assert len(path) - 1 == pytest.approx(65 / 5, abs=2)
    assert np.hypot(path[-1][0] - 10, path[-1][1] - 74) <= 3


def _two_rooms(door_width):
    obstacle = np.zeros((40, 80), bool)
    obstacle[0, :] = obstacle[-1, :] = obstacle[:, 0] = obstacle[:, -1] = True
    obstacle[:, 40] = True
    top = 20 - door_width // 2
    obstacle[top : top + door_width, 40] = False
    return obstacle


def test_rooms_joined_by_a_wide_door():
    obstacle = _two_rooms(door_width=9)
    goal = np.zeros_like(obstacle)
    goal[20, 70] = True
    planner = FMMPlanner(5, 3, 3, 1)
    path, plan = _walk(planner, (20, 10), goal, obstacle, np.ones_like(obstacle))
    assert plan.reached and plan.dilation_cells == 3
    assert any(c[1] == 40 or abs(c[1] - 40) <= 5 for c in path)


def test_narrow_door_relaxes_the_inflation_then_passes():
    obstacle = _two_rooms(door_width=5)  # closed at radius 3 (needs 7), open at radius 2
    goal = np.zeros_like(obstacle)
    goal[20, 70] = True
    planner = FMMPlanner(5, 3, 3, 1)
    plan = planner.plan((20, 10), goal, obstacle, np.ones_like(obstacle), False)
    assert plan.reachable and plan.dilation_cells == 2


def test_dead_end_gives_up():
    obstacle = _two_rooms(door_width=0)
    goal = np.zeros_like(obstacle)
    goal[20, 70] = True
    planner = FMMPlanner(5, 3, 3, 1)
    plan = planner.plan((20, 10), goal, obstacle, np.ones_like(obstacle), False)
    assert not plan.reachable and plan.stg is None and plan.dilation_cells == 1


def test_unknown_cells_are_free_only_for_frontier_goals():
    obstacle = np.zeros((30, 60), bool)
    explored = np.zeros_like(obstacle)
    explored[:, :30] = True
    goal = np.zeros_like(obstacle)
    goal[15, 50] = True
    planner = FMMPlanner(5, 3, 3, 1)
    assert not planner.plan((15, 5), goal, obstacle, explored, unknown_is_free=False).reachable
    assert planner.plan((15, 5), goal, obstacle, explored, unknown_is_free=True).reachable


def test_visited_cells_stay_traversible():
    obstacle = np.zeros((20, 20), bool)
    obstacle[10, 12] = True
    visited = np.zeros_like(obstacle)
    visited[10, 10] = True
    trav = traversible_map(obstacle, np.ones_like(obstacle), 3, False, visited)
    assert trav[10, 10] and not trav[10, 11] and not trav[10, 12]


def test_start_within_stop_threshold_is_reached():
    obstacle = np.zeros((20, 20), bool)
    goal = np.zeros_like(obstacle)
    goal[10, 12] = True
    plan = FMMPlanner(5, 3, 3, 1).plan((10, 10), goal, obstacle, np.ones_like(obstacle), False)
    assert plan.reached and plan.distance_cells == pytest.approx(2.0, abs=0.05)


def test_distance_field_is_reused_until_the_map_near_the_path_changes():
    obstacle = corridor(h=60, w=80)
    obstacle[40:58, 2:78] = False  # a second, separate area far from the path
    explored = np.ones_like(obstacle)
    goal = np.zeros_like(obstacle)
    goal[10, 40] = True
    planner = FMMPlanner(5, 3, 1, 1)
    first = planner.plan((10, 10), goal, obstacle, explored, False)
    assert not first.reused and planner.fmm_calls == 1
    again = planner.plan((10, 15), goal, obstacle, explored, False)
    assert again.reused and planner.fmm_calls == 1
    far = obstacle.copy()
    far[50, 70] = True  # 60+ cells away; the agent's geodesic distance is about 25
    assert planner.plan((10, 15), goal, far, explored, False).reused
    # Half the corridor closed between agent and goal: the field is kept only if the path it now
    # leads along goes around the new obstacle; following it reaches the goal through free cells.
    near = far.copy()
    near[5:10, 30] = True
    blocked = inflate(near, 1)
    pos, plan = (10, 15), None
    for _ in range(20):
        plan = planner.plan(pos, goal, near, explored, False)
        if plan.reached:
            break
        assert not blocked[plan.stg], plan.stg
        pos = plan.stg
    assert plan.reached
    # The corridor closed across its whole width: no path, whatever was cached.
    closed = near.copy()
    closed[5:15, 35] = True
    assert not planner.plan((10, 15), goal, closed, explored, False).reachable
    # A wall cell that opens near the agent may give a shortcut: recomputed.
    calls = planner.fmm_calls
    planner.plan((10, 15), goal, far, explored, False)
    opened = far.copy()
    opened[2:5, 14:19] = False  # a niche: its lowest row becomes traversible
    assert not planner.plan((10, 15), goal, opened, explored, False).reused
    assert planner.fmm_calls > calls
    new_goal = goal.copy()
    new_goal[10, 50] = True
    assert not planner.plan((10, 15), new_goal, obstacle, explored, False).reused
