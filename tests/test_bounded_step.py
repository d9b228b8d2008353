"""Issue 9: a step's cost is bounded by what is near the robot, not by the explored extent.

Lifelong maps of a 50 x 50 m and a 90 x 90 m building (written into the agent's tiles, as a
restored checkpoint would be; ``edge.demo.building``, the map ``bench/step.py`` times) are
explored for a chair in an unexplored room 20 m away with the Go1 profile. On both, every grid
the planner marches at full resolution is the ``fmm.local_window_m`` window and the frontier
search is the ``decision.frontier_window_m`` window around the agent: the same sizes on either
map. Only the coarse guidance field covers the explored area, at 1/``fmm.coarse_factor`` per side.
"""

from __future__ import annotations

import pytest

from edge.config.loader import load_profile
from edge.decision.agent import Agent
from edge.decision.goals import Goal
from edge.demo.box_loop import drive
from edge.demo.building import LARGE_START, ROOM_M, large_building, prefill_building
from edge.demo.flat_demo import GOAL_ID

SMALL, LARGE = 5, 9  # rooms per side: 50 m and 90 m
STEPS = 12


@pytest.fixture(scope="module")
def cfg():
    return load_profile("go1")


@pytest.fixture(scope="module")
def runs(cfg):
    out = {}
    for rooms in (SMALL, LARGE):
        agent = Agent(cfg)
        boxes = large_building(rooms)
        prefill_building(agent, boxes, rooms)
        agent.start_goal(Goal("object", "chair"), 0.0)
        out[rooms] = (agent, drive(agent, cfg, boxes, LARGE_START, GOAL_ID, STEPS, "chair"))
    return out


def _sides(rect) -> tuple[int, int]:
    return rect[1] - rect[0], rect[3] - rect[2]


def test_planner_and_frontier_grids_are_the_configured_windows_on_any_extent(cfg, runs):
    res = cfg.map.resolution_m
    plan_side = round(cfg.fmm.local_window_m / res)  # 12 m: 240 cells
    # 32 m: 320 cells on each side of the agent's cell, 641 in all
    frontier_side = 2 * round(cfg.decision.frontier_window_m / 2 / res) + 1
    assert (plan_side, frontier_side) == (240, 641)
    for rooms, (agent, rec) in runs.items():
        explored = _sides(agent.mapper.bounds)
        assert min(explored) >= round(rooms * ROOM_M / res)  # 1000 and 1800 cells a side
        assert len(rec.results) == STEPS and len(set(rec.poses)) > 4  # the agent went somewhere
        # Nothing the planner was given in any step was larger (the trace below shows only the
        # last plan of a step).
        assert agent.planner.largest_plan_grid == (plan_side, plan_side), rooms
        assert agent.planner.largest_reach_grid == (frontier_side, frontier_side), rooms
        traces = [r.trace for r in rec.results]
        # The chair's room is beyond the local window: every plan follows the coarse guide
        # through the window around the agent, and reaches an exit of it.
        assert all(t["plan"]["guided"] and t["plan"]["crop"] == [plan_side] * 2 for t in traces)
        assert all(t["plan"]["dist"] is not None for t in traces)
        evals = [t["eval"] for t in traces if "eval" in t]
        assert evals and all("window" in e for e in evals)  # recorded when smaller than the area
        assert all(_sides(e["window"]) == (frontier_side,) * 2 for e in evals)
    small, large = runs[SMALL][0].planner, runs[LARGE][0].planner
    assert small.largest_plan_grid == large.largest_plan_grid
    assert small.largest_reach_grid == large.largest_reach_grid


def test_only_the_coarse_guide_covers_the_explored_area(cfg, runs):
    f, tile = cfg.fmm.coarse_factor, cfg.map.tile_cells
    for rooms, (agent, _) in runs.items():
        guide = agent.motion.guide
        # The explored box (-4 .. n + 4, n = 1000 or 1800 cells) grown by the planner's 10-cell
        # margin, in whole 64-cell tiles: -64 .. 1024 (50 m) or -64 .. 1856 (90 m).
        n = round(rooms * ROOM_M / cfg.map.resolution_m)
        hi = ((n + 4 + 10 - 1) // tile + 1) * tile
        assert guide.rect == (-tile, hi, -tile, hi)
        assert guide.field.shape == ((hi + tile) // f,) * 2  # 272 or 480 blocks a side
