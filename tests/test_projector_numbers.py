"""GoalProjector numbers: its quantiles against numpy's linear percentiles, the confidence a
detection adds, every verdict with its confidence and median depth, each threshold exactly at its
value (on a hand-made frame), and where evidence decays."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import level_cfg, shoot, wall_ahead

from edge.config.schema import ProjectorConfig
from edge.demo.boxworld import Box
from edge.geometry.grid import GridSpec
from edge.geometry.transforms import Pose2D
from edge.mapping.frame import ProjectedFrame
from edge.mapping.goal_projector import GoalDetection, check_detection, evidence_confidence, quantiles
from edge.mapping.mapper import Mapper

ORIGIN = Pose2D(0.0, 0.0, 0.0)
CHAIR = Box(2.0, -0.25, 0.0, 2.5, 0.25, 0.9, id=7, label="chair")


def test_quantiles_by_hand():
    # Sorted [1, 2, 3, 4]: positions 0.3, 1.5, 2.7.
    assert quantiles(np.array([4.0, 1.0, 3.0, 2.0]), (0.1, 0.5, 0.9)) == pytest.approx([1.3, 2.5, 3.7])
    assert quantiles(np.array([7.0]), (0.1, 0.5, 0.9)) == [7.0, 7.0, 7.0]
    assert quantiles(np.array([2.0, 1.0]), (0.1, 0.5, 0.9)) == pytest.approx([1.1, 1.5, 1.9])
    assert quantiles(np.array([3.0, 1.0, 2.0]), (0.0, 1.0)) == [1.0, 3.0]


@pytest.mark.parametrize("n", [3, 5, 10, 11, 37, 200])
def test_quantiles_equal_numpys_linear_percentiles(n):
    x = np.random.default_rng(n).permutation(np.arange(n, dtype=np.float64) ** 1.5)
    got = quantiles(x.copy(), (0.1, 0.25, 0.5, 0.9))
    assert got == pytest.approx(np.percentile(x, [10, 25, 50, 90]).tolist(), rel=1e-12)


def test_a_match_score_scales_the_evidence():
    mask = np.ones((2, 2), bool)
    assert evidence_confidence(GoalDetection(mask, 0.8)) == 0.8
    assert evidence_confidence(GoalDetection(mask, 0.8, match_score=0.5)) == pytest.approx(0.4)
    assert evidence_confidence(GoalDetection(mask, 0.8, match_score=0.0)) == 0.0


def test_every_verdict_carries_the_detections_confidence():
    cfg = level_cfg()
    mapper = Mapper(cfg)
    depth, ids = shoot(cfg, [wall_ahead(4.02), CHAIR])
    empty = np.zeros_like(ids, dtype=bool)
    dets = [
        GoalDetection(ids == CHAIR.id, 0.29),
        GoalDetection(empty, 0.9),
        GoalDetection(ids == CHAIR.id, 0.8),
    ]
    got = mapper.update(depth, ORIGIN, None, dets).projections
    assert [(p.reason, p.confidence) for p in got] == [
        ("low_confidence", 0.29),
        ("empty_mask", 0.9),
        ("accepted", 0.8),
    ]


def test_any_truthy_mask_is_a_mask():
    cfg = level_cfg()
    mapper = Mapper(cfg)
    depth, ids = shoot(cfg, [wall_ahead(4.02), CHAIR])
    mapper.update(depth, ORIGIN)
    frame = mapper.last_frame
    rect = frame.view[0]
    explored = mapper.occupancy.window(rect).explored
    grid = mapper.geometry.window(rect)
    strided = mapper.projector.strided(ids == CHAIR.id)
    as_bool = check_detection(cfg.projector, frame, strided, 0.9, explored, grid)
    as_float = check_detection(cfg.projector, frame, strided.astype(np.float32), 0.9, explored, grid)
    assert as_bool.accepted and as_float.accepted
    assert np.array_equal(as_float.rows, as_bool.rows) and np.array_equal(as_float.cols, as_bool.cols)


def _verdicts(cfg, depth, dets, pose=ORIGIN):
    return [
        (p.reason, p.confidence, p.median_depth_m)
        for p in Mapper(cfg).update(depth, pose, None, dets).projections
    ]


def test_every_verdict_names_its_confidence_and_median_depth():
    cfg = level_cfg()
    depth, ids = shoot(cfg, [wall_ahead(4.02), CHAIR])
    chair = ids == CHAIR.id
    leaky = chair | (ids == 1)  # the chair and the wall 2 m behind it
    (spread, accepted) = _verdicts(cfg, depth, [GoalDetection(leaky, 0.9), GoalDetection(chair, 0.8)])
    assert spread[:2] == ("depth_spread", 0.9) and 2.0 < spread[2] < 4.1
    assert accepted[:2] == ("accepted", 0.8) and accepted[2] == pytest.approx(2.03, abs=0.05)
    (far,) = _verdicts(level_cfg(**{"projector.max_distance_m": 1.5}), depth, [GoalDetection(chair, 0.7)])
    assert far[:2] == ("too_far", 0.7) and far[2] == pytest.approx(accepted[2])
    (outside,) = _verdicts(level_cfg(**{"map.max_extent_m": 2.0}), depth, [GoalDetection(chair, 0.6)])
    assert outside[:2] == ("outside_map", 0.6) and outside[2] == pytest.approx(accepted[2])
    holed = depth.copy()
    holed[chair] = 0.0
    assert _verdicts(cfg, holed, [GoalDetection(chair, 0.95)]) == [("no_depth", 0.95, None)]


def test_a_frame_that_observed_nothing_still_judges_its_detections():
    cfg = level_cfg()
    blind = np.zeros((cfg.camera.height, cfg.camera.width), np.float32)
    full = np.ones_like(blind, dtype=bool)
    assert _verdicts(cfg, blind, [GoalDetection(full, 0.9)]) == [("no_depth", 0.9, None)]


LATTICE = GridSpec.lattice(0.5)


def _frame(depths, cols) -> ProjectedFrame:
    """A one-row strided image whose every pixel is an obstacle hit in lattice row 0, ``cols``."""
    n = len(depths)
    d = np.array(depths, np.float32)
    yes = np.ones(n, bool)
    empty = np.zeros((0, 0), bool)
    return ProjectedFrame(
        ORIGIN, (0.0, 0.0), d.reshape(1, n), d, yes, yes, yes, np.zeros(n, np.int64), np.array(cols),
        (0, 0, 0, 0), empty, empty.astype(np.float32),
    )  # fmt: skip


def _check(frame, explored_cols=None, **cfg):
    grid = LATTICE.window(0, 1, 0, 12)
    explored = np.ones((1, 12), bool)
    if explored_cols is not None:
        explored[:] = False
        explored[0, explored_cols] = True
    mask = np.ones((1, frame.depth.size), bool)
    return check_detection(ProjectorConfig(**cfg), frame, mask, 0.9, explored, grid)


def test_each_threshold_accepts_exactly_at_its_value():
    # 11 pixels: sorted depths with P10 = s[1] = 1.0, median s[5] = 1.0, P90 = s[9] = 1.5.
    frame = _frame([1.5, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.5], list(range(11)))
    at = dict(min_valid_pixels=11, max_distance_m=1.0, max_depth_spread_m=0.5)
    got = _check(frame, **at)
    assert (got.reason, got.confidence, got.median_depth_m) == ("accepted", 0.9, 1.0)
    assert got.rows.tolist() == [0] * 11 and got.cols.tolist() == list(range(11))
    assert _check(frame, **{**at, "min_valid_pixels": 12}).reason == "no_depth"
    assert _check(frame, **{**at, "max_distance_m": 0.99}).reason == "too_far"
    assert _check(frame, **{**at, "max_depth_spread_m": 0.49}).reason == "depth_spread"


def test_inliers_are_the_mask_points_on_explored_cells_each_cell_once():
    # Four points: on explored cells 0 and 1, on unexplored cell 5, and off the window (30).
    frame = _frame([1.0] * 4, [0, 1, 5, 30])
    got = _check(frame, [0, 1], min_valid_pixels=1, min_inlier_fraction=0.5)
    assert got.accepted and got.cols.tolist() == [0, 1]
    assert _check(frame, [0, 1], min_valid_pixels=1, min_inlier_fraction=0.51).reason == "outside_map"
    twice = _check(_frame([1.0] * 3, [1, 1, 0]), min_valid_pixels=1)
    assert twice.cols.tolist() == [0, 1] and twice.rows.tolist() == [0, 0]


@pytest.mark.parametrize("score", [0.0, 1.0])
def test_match_scores_at_the_ends_are_valid(score):
    assert GoalDetection(np.zeros((2, 2), bool), 0.0, match_score=score).match_score == score
    assert GoalDetection(np.zeros((2, 2), bool), 1.0).confidence == 1.0


@pytest.mark.parametrize("score", [-0.01, 1.01])
def test_match_scores_outside_zero_one_are_named(score):
    msg = rf"^GoalDetection.match_score must be in \[0, 1\] or None, got {score}$"
    with pytest.raises(ValueError, match=msg):
        GoalDetection(np.zeros((2, 2), bool), 0.5, match_score=score)
    with pytest.raises(ValueError, match=r"^GoalDetection.mask must be a 2-D array, got shape \(3,\)$"):
        GoalDetection(np.zeros(3, bool), 0.5)


def test_evidence_in_a_tile_away_from_the_origin_decays_in_view():
    # Facing north from (1, 2): the chair 2 m ahead lies in lattice rows 80.., cols 15..25, tile (1, 0).
    cfg = level_cfg()
    pose = Pose2D(1.0, 2.0, math.pi / 2)
    chair = Box(0.75, 4.0, 0.0, 1.25, 4.5, 0.9, id=7)
    depth, ids = shoot(cfg, [Box(-6.0, 6.0, 0.0, 6.0, 6.1, 2.5, id=1), chair], pose)
    mapper = Mapper(cfg)
    mapper.update(depth, pose, None, [GoalDetection(ids == 7, 0.8)])
    assert sorted(mapper.goals.store.tiles) == [(1, 0)]
    assert mapper.goals.evidence((64, 128, 0, 64)).max() == pytest.approx(0.8)
    mapper.update(depth, pose, None, [])
    assert mapper.goals.evidence((64, 128, 0, 64)).max() == pytest.approx(0.48)


def test_evidence_in_view_decays_while_another_detection_is_accepted():
    cfg = level_cfg()
    left = Box(2.0, 0.5, 0.0, 2.5, 1.0, 0.9, id=7)
    right = Box(2.0, -1.0, 0.0, 2.5, -0.5, 0.9, id=8)
    depth, ids = shoot(cfg, [wall_ahead(4.02), left, right])
    mapper = Mapper(cfg)
    mapper.update(depth, ORIGIN, None, [GoalDetection(ids == 7, 0.8)])
    mapper.update(depth, ORIGIN, None, [GoalDetection(ids == 8, 0.8)])
    ev = mapper.goals.evidence((-40, 40, 0, 80))  # rows: y -2..2 m, cols: x 0..4 m
    assert ev[50:60].max() == pytest.approx(0.48)  # y 0.5..1.0: the left chair, decayed
    assert ev[20:30].max() == pytest.approx(0.8)  # y -1.0..-0.5: the right chair, new
