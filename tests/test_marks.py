"""The agent's own obstacles (``edge/decision/marks.py``) by hand: a blocked FORWARD marks a
footprint-wide band two cells deep ahead; where the body has been no mark counts; marks are
forgotten around a cell. Every change that matters to the planner is reported."""

from __future__ import annotations

import numpy as np
from helpers import hand_map, make_cfg

from edge.decision.marks import BodyMarks
from edge.decision.state import bool_store, cells_rect, point
from edge.geometry.transforms import Pose2D

AREA = (-10, 10, -10, 12)
POSE = Pose2D(0.025, 0.025, 0.0)  # the centre of lattice cell (0, 0), facing +x


def _marks():
    cfg = make_cfg("go1")  # radius 0.32 m, 0.05 m cells
    mapper, shared = hand_map(cfg, AREA)
    return BodyMarks(cfg, mapper.grid, mapper.geometry), shared.crop(AREA)


def _on(store):
    rows, cols = np.nonzero(store.read(AREA)["on"])
    return set(zip((rows + AREA[0]).tolist(), (cols + AREA[2]).tolist(), strict=True))


def test_a_collision_marks_the_band_ahead():
    marks, crop = _marks()
    assert not marks.any() and not marks.obstacles(crop).any()
    marks.mark_collision(POSE)
    # x from 0.32 + 0.025 to 0.42 + 0.025 m: cols 6..8; y within 0.32 m of 0.025: rows -6..6.
    assert _on(marks.collisions) == {(r, c) for r in range(-6, 7) for c in range(6, 9)}
    assert marks.any()
    planning = marks.obstacles(crop)
    assert planning[0 - AREA[0], 7 - AREA[2]] and not crop.obstacle.any()  # its own, not the map's
    assert not marks.obstacles(crop, limit=False)[0 - AREA[0], 0 - AREA[2]]


def test_no_mark_counts_where_the_body_has_been():
    marks, crop = _marks()
    marks.mark_collision(POSE)
    # Standing at POSE the body covers the cells within 0.32 m of it: (0, 6) (0.30 m) but not
    # (0, 7) (0.35 m). Marks there stopped counting: reported.
    assert marks.mark_swept(None, POSE) is True
    planning = marks.obstacles(crop)
    assert not planning[0 - AREA[0], 6 - AREA[2]] and planning[0 - AREA[0], 7 - AREA[2]]
    assert marks.mark_swept(POSE, Pose2D(POSE.x, POSE.y, 1.0)) is False  # turning in place
    # Moving 0.1 m forward sweeps (0, 8) (0.32 m from the new spot, 0.425 - 0.125 = 0.30 m ahead).
    assert marks.mark_swept(POSE, Pose2D(0.125, 0.025, 0.0)) is True
    assert not marks.obstacles(crop)[0 - AREA[0], 8 - AREA[2]]


def test_nothing_new_swept_is_reported_as_no_change():
    marks, _ = _marks()
    assert marks.mark_swept(None, POSE) is False  # no marks at all
    marks.mark_collision(Pose2D(-0.475, 0.025, np.pi))  # x -0.895 .. -0.795: cols -18..-16
    assert marks.any()
    # Swept to x = 0.125 (cols -7 .. 8 within 0.32 m): new cells, but no mark under them.
    assert marks.mark_swept(POSE, Pose2D(0.125, 0.025, 0.0)) is False


def test_marks_are_forgotten_around_a_cell():
    marks, crop = _marks()
    marks.mark_collision(POSE)
    assert marks.forget_near((0, 20), 0.5) is False  # 10 cells around col 20: cols 10..30, none
    assert marks.forget_near((0, 7), 0.1) is True  # 2 cells around (0, 7): rows -2..2, cols 5..9
    left = _on(marks.collisions)
    assert (0, 7) not in left and (3, 7) in left and (-3, 6) in left and len(left) == 39 - 15
    assert marks.forget_near((0, 7), 1.0) is True and not _on(marks.collisions)
    assert marks.forget_near((0, 7), 1.0) is False
    assert not marks.obstacles(crop).any()


def test_the_small_shared_helpers():
    assert point((3, -4)) == (3, 4, -4, -3)
    assert cells_rect(np.array([2, -1, 5]), np.array([0, 7, 3])) == (-1, 6, 0, 8)
    store = bool_store(hand_map(make_cfg("go1"), AREA)[0].geometry)
    assert not store.tiles and not store.read((0, 2, 0, 2))["on"].any()
