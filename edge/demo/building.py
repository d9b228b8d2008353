"""A large building of square rooms, and a lifelong map of it written straight into an agent's
tiles (as a map restored from a checkpoint would be), for benchmarks and tests of per-step cost
on a large explored area.

The default is 6 x 6 rooms of 10 x 10 m on [0, 60]^2, a 1.2 m door in the middle of every shared
wall, a table in every room, and a chair in room (1, 4); the map lacks four rooms.
"""

from __future__ import annotations

import numpy as np

from edge.decision.agent import Agent
from edge.demo.boxworld import Box, room_walls
from edge.demo.flat_demo import GOAL_ID
from edge.geometry.transforms import Pose2D
from edge.mapping.mapper import Mapper
from edge.mapping.tiles import Rect

ROOMS, ROOM_M, DOOR_M, WALL_M = 6, 10.0, 1.2, 0.1
UNEXPLORED = ((0, 4), (1, 4), (4, 1), (5, 5))  # (row, column) of the rooms the map lacks
LARGE_START = Pose2D(25.0, 25.0, 0.0)  # centre of room (2, 2)
LARGE_CHAIR = Box(44.0, 12.0, 0.0, 44.5, 12.5, 0.9, id=GOAL_ID, label="chair")  # room (1, 4)


def large_building(rooms: int = ROOMS, chair: Box | None = LARGE_CHAIR) -> list[Box]:
    """``rooms`` x ``rooms`` rooms of ``ROOM_M`` on [0, rooms * ROOM_M]^2, a door in the middle of
    every shared wall."""
    side = rooms * ROOM_M
    boxes = room_walls(0.0, 0.0, side, side)
    h, d = WALL_M / 2, DOOR_M / 2
    for k in range(1, rooms):
        w = k * ROOM_M
        for r in range(rooms):
            lo, mid, hi = r * ROOM_M, r * ROOM_M + ROOM_M / 2, (r + 1) * ROOM_M
            boxes += [Box(w - h, lo, 0, w + h, mid - d, 2.5), Box(w - h, mid + d, 0, w + h, hi, 2.5)]
            boxes += [Box(lo, w - h, 0, mid - d, w + h, 2.5), Box(mid + d, w - h, 0, hi, w + h, 2.5)]
    for r in range(rooms):
        for c in range(rooms):  # a table in every room, off the door lines
            x, y = c * ROOM_M + 2.0, r * ROOM_M + 2.0
            boxes.append(Box(x, y, 0.0, x + 1.2, y + 0.8, 0.75, id=100 + r * rooms + c, label="table"))
    return boxes if chair is None else [*boxes, chair]


def prefill_building(agent: Agent, boxes: list[Box], rooms: int = ROOMS, unexplored=UNEXPLORED) -> None:
    """Write the building into the agent's tiles as explored (obstacles where boxes stand below
    the camera's band top), leaving the ``unexplored`` rooms unknown; seen once by the value map."""
    cfg = agent.cfg
    res = cfg.map.resolution_m
    n = round(rooms * ROOM_M / res)
    rect = (-4, n + 4, -4, n + 4)
    rows = np.arange(rect[0], rect[1])
    cols = np.arange(rect[2], rect[3])
    x = (cols + 0.5) * res
    y = (rows + 0.5) * res
    obstacle = np.zeros((rows.size, cols.size), dtype=bool)
    for b in boxes:
        if b.zmin < cfg.occupancy.obstacle_max_height_m and b.zmax > cfg.occupancy.obstacle_min_height_m:
            obstacle[np.ix_((y >= b.ymin) & (y <= b.ymax), (x >= b.xmin) & (x <= b.xmax))] = True
    explored = np.zeros_like(obstacle)
    explored[np.ix_((y > -0.2) & (y < n * res + 0.2), (x > -0.2) & (x < n * res + 0.2))] = True
    for r, c in unexplored:
        inside_y = (y > r * ROOM_M + WALL_M) & (y < (r + 1) * ROOM_M - WALL_M)
        inside_x = (x > c * ROOM_M + WALL_M) & (x < (c + 1) * ROOM_M - WALL_M)
        explored[np.ix_(inside_y, inside_x)] = False
    write_explored(agent.mapper, rect, obstacle, explored)


def write_explored(mapper: Mapper, rect: Rect, obstacle: np.ndarray, explored: np.ndarray) -> None:
    """Write a map into the mapper's tiles over lattice ``rect``: ``explored`` cells become
    confidently free or (``obstacle``) occupied, and seen once by the value map (mu 0.3)."""
    cfg, m = mapper.cfg, mapper
    logodds = np.where(obstacle, 3.5, -3.0).astype(np.float32) * explored
    m.occupancy.store.write(
        rect, {"logodds": logodds, "explored": explored, "visited": np.zeros_like(explored)}, explored
    )
    m.occupancy.recompute_bounds()
    mu = np.full(explored.shape, 0.3, np.float32)
    var = np.where(explored, 0.2, cfg.bvm.var0).astype(np.float32)
    m.value_map.store.write(rect, {"mu": np.where(explored, mu, cfg.bvm.mu0), "var": var}, explored)
