"""The coarse guidance for goals beyond the local window (``edge/decision/coarse.py``), by hand on
synthetic maps: the block field's sampling, its distances in a sealed corridor, its route through
the one gap in a wall, the unreachable case, the per-tile cache; and the guided plans the agent
follows with it (a local window of 2 m, 40 cells, so every goal below lies beyond it)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from helpers import make_cfg

from edge.decision.agent import Agent
from edge.decision.coarse import CoarseField, CoarseTiles
from edge.decision.goals import Goal
from edge.decision.shared_map import SharedMap
from edge.demo.building import write_explored

INF = np.inf
TILE, F, DIL = 16, 4, 2  # map tiles, cells per block, the coarse field's inflation (go1's minimum)
PAD = 16  # mapped obstacle around the free space: unknown space beyond it counts as free
CORRIDOR = (0, 16, 0, 128)  # rows 0..15, cols 0..127: 0.8 x 6.4 m
GATE = ((0, 130, 40, 44), (150, 160, 40, 44))  # a wall at cols 40..43 with a gap at rows 130..149
ROOM = (0, 160, 0, 96)
HAND_VIA_GAP = 256.7  # cells from (10, 10) to the goal (6..13, 76..83) through the gap


def _cfg():
    return make_cfg("go1", **{"map.tile_cells": TILE, "fmm.local_window_m": 2.0, "fmm.crop_margin_m": 0.5})


def _agent(free: tuple[int, int, int, int], walls=()) -> Agent:
    """An agent whose map holds ``free`` (lattice rows/cols, end exclusive) explored and free,
    ``walls`` inside it, and a band of ``PAD`` obstacle cells all round, all explored."""
    agent = Agent(_cfg())
    rect = (free[0] - PAD, free[1] + PAD, free[2] - PAD, free[3] + PAD)
    obstacle = np.ones((rect[1] - rect[0], rect[3] - rect[2]), bool)
    obstacle[PAD:-PAD, PAD:-PAD] = False
    for r0, r1, c0, c1 in walls:
        obstacle[r0 - rect[0] : r1 - rect[0], c0 - rect[2] : c1 - rect[2]] = True
    write_explored(agent.mapper, rect, obstacle, np.ones_like(obstacle))
    agent.start_goal(Goal("object", "chair"), 0.0)
    return agent


def _obstacles(crop):
    return crop.obstacle | crop.outside


def _cells(rect):
    rows, cols = np.mgrid[rect[0] : rect[1], rect[2] : rect[3]]
    return rows.ravel(), cols.ravel()


def _field(agent: Agent, goal_rect, tiles=None, step: int = 0, region=None) -> CoarseField:
    shared = SharedMap.from_mappers([agent.mapper])
    region = region or shared.bounds
    tiles = tiles or CoarseTiles(TILE, F, DIL)
    return tiles.field(shared, region, _obstacles, [], _cells(goal_rect), b"goal", step)


# --- the block field -----------------------------------------------------------------------------


def test_sample_spreads_each_block_over_its_cells_and_is_inf_outside():
    field = CoarseField(b"k", (4, 8, 2, 8), 2, np.array([[0.0, 1, 2], [3, 4, 5]]), 0)
    # rows 3..6 x cols 1..4: row 3 and col 1 lie outside; rows 4-5 are block row 0, row 6 block
    # row 1; cols 2-3 are block col 0, col 4 block col 1
    assert np.array_equal(
        field.sample((3, 7, 1, 5)),
        [[INF, INF, INF, INF], [INF, 0, 0, 1], [INF, 0, 0, 1], [INF, 3, 3, 4]],
    )
    assert np.array_equal(field.sample((5, 6, 3, 6)), [[0, 1, 1]])  # starting mid-block
    assert np.isinf(field.sample((20, 22, 0, 3))).all()  # disjoint


def test_the_factor_must_divide_the_tile():
    with pytest.raises(ValueError, match=r"fmm.coarse_factor \(3\) must divide map.tile_cells \(16\)"):
        CoarseTiles(16, 3, 2)


def test_corridor_distances_grow_by_one_block_per_block():
    agent = _agent(CORRIDOR)
    guide = _field(agent, (0, 16, 120, 128))  # the corridor's east end
    # The explored box (-16..32, -16..144) in whole tiles, on blocks of 4 cells.
    assert guide.rect == (-16, 32, -16, 144) and guide.field.shape == (12, 40)
    d = guide.sample((8, 9, 0, 128))[0]  # along the corridor's middle row
    assert np.all(d[120:] == 0)  # the goal's blocks
    # Every block farther west adds 4 cells; the march starts half a block out of the goal, so
    # block col k (cells 4k..4k+3) is 4 * (30 - k - 0.5) away: col 0 is 118.
    far = d[:80].reshape(20, 4)
    assert np.allclose(far, 4 * (29.5 - np.arange(20))[:, None], atol=1e-4)
    assert np.all(np.diff(d[:120]) <= 0)  # nearer the goal, never farther
    # The corridor is sealed: off it every block is unreachable (the wall band's blocks, after
    # inflation by 2 cells, and the unknown space beyond).
    full = guide.sample((-16, 32, -16, 144))
    assert np.isinf(full[:16]).all() and np.isinf(full[32:]).all()  # rows -16..-1 and 16..31
    assert np.isinf(full[:, :16]).all() and np.isinf(full[:, 144:]).all()  # cols -16..-1, 128..143


def test_the_field_crosses_a_wall_only_through_its_gap():
    agent = _agent(ROOM, GATE)
    goal = (6, 14, 76, 84)  # east of the wall, near the top
    d = _field(agent, goal).sample((0, 160, 0, 96))
    west_face = d[:, 32]  # the column of blocks just west of the wall's inflated band
    gap = slice(132, 148)
    # Along the wall's west face the distance falls towards the gap and is least there.
    assert np.argmin(west_face) in range(130, 150)
    assert np.all(np.diff(west_face[:128:4]) < 0)
    # From (10, 10) the way is down to the gap and back up, not the 70 cells straight across.
    # After the coarse inflation (2 cells) the gap is rows 132..147 and the wall cols 38..45:
    # |(10,10)->(132,37)| + 9 across + |(132,46)->(13,76)| = 125.0 + 9 + 122.7 = 256.7 cells,
    # to within two blocks (blocks are free when any of their cells is; the march's grid).
    assert d[10, 10] == pytest.approx(HAND_VIA_GAP, abs=2 * F)
    assert np.isfinite(west_face[gap]).all()


def test_an_unreachable_goal_leaves_the_field_infinite_on_the_agents_side():
    agent = _agent(ROOM, [(0, 160, 40, 44)])  # the wall has no gap
    d = _field(agent, (6, 14, 76, 84)).sample((0, 160, 0, 96))
    assert np.isinf(d[:, :36]).all()  # everything west of the wall
    assert np.isfinite(d[:, 52:]).all()  # the goal's side is reachable from the goal
    assert np.isinf(_field(agent, (400, 410, 400, 410)).field).all()  # a goal outside the map


def test_unknown_space_counts_as_free():
    # Only a 16 x 16 patch is mapped (free); the goal lies 96 cells east of it in unknown space.
    agent = Agent(_cfg())
    write_explored(agent.mapper, (0, 16, 0, 16), np.zeros((16, 16), bool), np.ones((16, 16), bool))
    guide = _field(agent, (0, 16, 112, 128), region=(0, 16, 0, 128))
    assert guide.rect == (0, 16, 0, 128)
    # One row of tiles, a planar front: block col 2 (cells 8..11) is 4 * (28 - 2 - 0.5) away.
    assert guide.sample((8, 9, 8, 9))[0, 0] == pytest.approx(102.0, abs=1e-4)
    assert np.isfinite(guide.field).all()


def test_only_tiles_around_a_change_are_recomputed():
    agent = _agent(CORRIDOR)
    tiles = CoarseTiles(TILE, F, DIL)
    first = _field(agent, (0, 16, 120, 128), tiles)
    assert tiles.recomputed == 3 * 10  # every tile of the 48 x 160 cell explored box once
    _field(agent, (0, 16, 120, 128), tiles, step=1)
    assert tiles.recomputed == 30  # nothing changed: all cached
    # A table in the corridor, in tile (0, 4) (rows 0..15, cols 64..79): that tile and its eight
    # neighbours read it through the inflation.
    occ = agent.mapper.occupancy.store
    table = (6, 10, 70, 74)
    w = occ.read(table)
    w["logodds"][...] = 3.5
    occ.write(table, w, np.ones((4, 4), bool))
    second = _field(agent, (0, 16, 120, 128), tiles, step=2)
    assert tiles.recomputed == 30 + 9
    # The table's blocks (plus inflation) close in the middle rows; the corridor stays open.
    row = second.sample((8, 9, 60, 84))[0]
    assert np.isinf(row[8:16]).all() and np.isfinite(first.sample((8, 9, 60, 84))).all()
    assert np.isfinite(second.sample((1, 2, 0, 64))).all()


# --- the guided plans ----------------------------------------------------------------------------


def _goal_mask(goal_rect):
    def mask(crop):
        out = np.zeros(crop.grid.shape, bool)
        r0, c0 = crop.grid.row0, crop.grid.col0
        g = (goal_rect[0] - r0, goal_rect[1] - r0, goal_rect[2] - c0, goal_rect[3] - c0)
        out[max(0, g[0]) : max(0, g[1]), max(0, g[2]) : max(0, g[3])] = True
        return out

    return mask


def _follow(agent: Agent, start, goal_rect, max_plans: int = 120):
    """Plan from ``start``, jump to the short-term goal, plan again: (cells visited, plan traces)."""
    shared = SharedMap.from_mappers([agent.mapper])
    path, traces = [start], []
    for _ in range(max_plans):
        trace: dict = {}
        plan = agent.motion.plan(
            path[-1], goal_rect, _goal_mask(goal_rect), b"goal", shared, agent.state.session.steps, trace
        )
        traces.append(trace["plan"])
        if plan.reached or plan.stg is None:
            break
        path.append(tuple(int(v) for v in plan.stg))
    return path, traces


def test_guided_plan_down_a_corridor_exits_the_window_towards_the_goal():
    agent = _agent(CORRIDOR)
    path, traces = _follow(agent, (8, 8), (0, 16, 120, 128))
    first = traces[0]
    assert first["guided"] and first["crop"] == [40, 40]  # rows -12..27, cols -12..27
    # 112 cells to the goal's edge, to within the exit tolerance (1.5 blocks)
    assert first["dist"] == pytest.approx(112, abs=1.5 * F)
    # The window around (8, 8) is rows and cols -12..27; its exits are its outer two rows and
    # columns. The coarse cost there: inf on three sides (the corridor's walls), and on the
    # corridor's rows of the east border (cols 26, 27: block col 6) 4 * (29.5 - 6) = 94, which
    # with the 18 cells from col 8 gives the 112.
    cost = agent.motion.guide.sample((-12, 28, -12, 28))
    assert np.isinf(cost[:2]).all() and np.isinf(cost[-2:]).all() and np.isinf(cost[:, :2]).all()
    assert np.allclose(cost[12:28, -2:], 94.0, atol=1e-4)  # the corridor's rows 0..15
    # Each short-term goal is one step (5 cells) east along the corridor, to the goal.
    assert all(p == (8, 8 + 5 * k) for k, p in enumerate(path))
    assert traces[-1]["reached"] and path[-1][1] >= 120 - 3


def test_guided_plan_goes_through_the_gap_in_a_wall():
    agent = _agent(ROOM, GATE)
    path, traces = _follow(agent, (10, 10), (6, 14, 76, 84))
    assert traces[0]["guided"] and traces[-1]["reached"]
    # The goal is 70 cells east, but the first step heads south, towards the gap.
    assert path[1][0] > path[0][0] and path[1][1] == path[0][1]
    # The coarse field's distance by hand (test_the_field_crosses_a_wall_only_through_its_gap),
    # the first step being on the way.
    assert traces[0]["dist"] == pytest.approx(HAND_VIA_GAP, abs=2 * F)
    # The path crosses the wall's band (cols 34..49 after go1's 6-cell inflation) only in the gap.
    for (r0, c0), (r1, c1) in itertools.pairwise(path):
        for t in np.linspace(0, 1, 11):
            r, c = r0 + t * (r1 - r0), c0 + t * (c1 - c0)
            if 40 <= c < 44:
                assert 130 <= r < 150, ((r0, c0), (r1, c1))
    assert math.dist(path[-1], (10, 80)) <= 10


def test_guided_plan_to_a_goal_behind_a_closed_wall_is_unreachable_on_the_whole_area():
    agent = _agent((0, 48, 0, 96), [(0, 48, 40, 44)])
    path, traces = _follow(agent, (10, 10), (6, 14, 76, 84))
    # No exit of the window has a finite coarse cost, so the plan is retried once at full
    # resolution on the explored area grown by the planner's margin: rows -16..63 and
    # cols -16..111 plus 10 cells a side, 100 x 148, with every inflation down to the minimum.
    assert path == [(10, 10)]
    assert traces == [
        {
            "dist": None,
            "stg": None,
            "reached": False,
            "reused": False,
            "dilation": 2,
            "crop": [100, 148],
            "guided": True,
        }
    ]
