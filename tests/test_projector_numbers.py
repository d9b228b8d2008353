"""GoalProjector numbers: its quantiles against numpy's linear percentiles, the confidence a
detection adds, and the verdict carrying the detection's confidence on every branch."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import level_cfg, shoot, wall_ahead

from edge.demo.boxworld import Box
from edge.geometry.transforms import Pose2D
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
