"""GoalProjector: which detections become evidence, how evidence grows and decays, the projection distance."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import level_cfg, shoot, wall_ahead

from edge.demo.boxworld import Box
from edge.geometry.grid import GridSpec
from edge.geometry.transforms import Pose2D
from edge.mapping.goal_projector import GoalDetection, fuse_evidence
from edge.mapping.mapper import Mapper

ORIGIN = Pose2D(0.0, 0.0, 0.0)
CHAIR = Box(2.0, -0.25, 0.0, 2.5, 0.25, 0.9, id=7, label="chair")


def _ev(mapper):
    """Goal evidence over a 24 x 24 m window around the origin."""
    return mapper.goals.evidence(GridSpec.from_config(mapper.cfg.map).bounds)


def _scene():
    return [wall_ahead(4.02), CHAIR]


def _detect(mapper, cfg, conf, boxes=None, pose=ORIGIN, mask=None):
    depth, ids = shoot(cfg, boxes or _scene(), pose)
    m = ids == CHAIR.id if mask is None else mask
    return mapper.update(depth, pose, None, [GoalDetection(m, conf, "chair")]), depth, ids


def test_confident_detection_becomes_a_candidate_at_the_right_distance():
    cfg = level_cfg()
    mapper = Mapper(cfg)
    report, _, _ = _detect(mapper, cfg, 0.8)
    assert [p.reason for p in report.projections] == ["accepted"]
    # Nearest candidate cell: the chair's front face at x = 2.0 (cell centre 2.025).
    assert report.projection_distance_m == pytest.approx(2.025, abs=0.03)
    rows, cols = mapper.goals.candidate_cells()
    xs, ys = mapper.grid.lattice_to_world(rows, cols)
    assert rows.size and np.all((xs >= 2.0) & (xs <= 2.5) & (np.abs(ys) <= 0.3))
    assert _ev(mapper).max() == pytest.approx(0.8)


def test_low_confidence_is_ignored_and_threshold_is_inclusive():
    cfg = level_cfg()
    mapper = Mapper(cfg)
    report, _, _ = _detect(mapper, cfg, 0.29)
    assert report.projections[0].reason == "low_confidence"
    assert not _ev(mapper).any() and report.projection_distance_m is None
    report, _, _ = _detect(mapper, cfg, 0.30)
    assert report.projections[0].reason == "accepted"


def test_noisy_or_accumulation_needs_two_weak_sightings():
    cfg = level_cfg()
    mapper = Mapper(cfg)
    report, _, _ = _detect(mapper, cfg, 0.4)
    assert report.projection_distance_m is None  # 0.4 < map threshold 0.5
    report, _, _ = _detect(mapper, cfg, 0.4)
    assert _ev(mapper).max() == pytest.approx(1 - 0.6 * 0.6)  # 0.64
    assert report.projection_distance_m is not None


def test_mask_spanning_object_and_background_is_rejected_for_depth_spread():
    cfg = level_cfg()
    mapper = Mapper(cfg)
    depth, ids = shoot(cfg, _scene())
    leaky = (ids == CHAIR.id) | (ids == 1)  # the chair and the wall 2 m behind it
    report = mapper.update(depth, ORIGIN, None, [GoalDetection(leaky, 0.9)])
    assert report.projections[0].reason == "depth_spread"
    assert not _ev(mapper).any()


def test_too_far_is_rejected():
    cfg = level_cfg(**{"projector.max_distance_m": 1.5})
    mapper = Mapper(cfg)
    report, _, _ = _detect(mapper, cfg, 0.9)
    assert report.projections[0].reason == "too_far"
    assert report.projections[0].median_depth_m == pytest.approx(2.0, abs=0.05)


def test_detection_without_depth_is_rejected():
    """The transparent-object case: RGB sees it, depth has no return inside the mask."""
    cfg = level_cfg()
    mapper = Mapper(cfg)
    depth, ids = shoot(cfg, _scene())
    mask = ids == CHAIR.id
    depth[mask] = 0.0
    report = mapper.update(depth, ORIGIN, None, [GoalDetection(mask, 0.95)])
    assert report.projections[0].reason == "no_depth"
    assert report.projection_distance_m is None


def test_empty_mask_is_named():
    cfg = level_cfg()
    mapper = Mapper(cfg)
    empty = np.zeros((cfg.camera.height, cfg.camera.width), dtype=bool)
    report, _, _ = _detect(mapper, cfg, 0.9, mask=empty)
    assert report.projections[0].reason == "empty_mask"


def test_points_outside_the_mapped_area_are_rejected():
    # A hard limit of 2 x 2 m around the origin: the chair 2 m ahead projects beyond it.
    cfg = level_cfg(**{"map.max_extent_m": 2.0})
    mapper = Mapper(cfg)
    report, _, _ = _detect(mapper, cfg, 0.9)
    assert report.projections[0].reason == "outside_map"


def test_evidence_decays_where_expected_but_not_seen():
    cfg = level_cfg()
    mapper = Mapper(cfg)
    _, depth, _ = _detect(mapper, cfg, 0.8)
    before = _ev(mapper)
    # Detector did not run: nothing changes.
    mapper.update(depth, ORIGIN, None, None)
    assert np.array_equal(_ev(mapper), before)
    # Detector ran, chair in view, not detected: every evidence cell decays by 0.6.
    mapper.update(depth, ORIGIN, None, [])
    np.testing.assert_allclose(_ev(mapper), before * 0.6, rtol=1e-6)
    assert mapper.goals.candidate_cells()[0].size == 0  # 0.48 < 0.5


def test_evidence_out_of_view_does_not_decay():
    cfg = level_cfg()
    mapper = Mapper(cfg)
    _detect(mapper, cfg, 0.8)
    before = _ev(mapper)
    looking_away = Pose2D(0.0, 0.0, np.pi)
    depth, _ = shoot(cfg, [*_scene(), Box(-3.0, -6.0, 0.0, -2.9, 6.0, 2.5)], looking_away)
    mapper.update(depth, looking_away, None, [])
    assert np.array_equal(_ev(mapper), before)


def test_goal_switch_resets_evidence_only():
    cfg = level_cfg()
    mapper = Mapper(cfg)
    _detect(mapper, cfg, 0.8)
    grid = GridSpec.from_config(cfg.map)
    occ = mapper.occupancy.dense(grid).logodds
    mapper.start_goal()
    assert not _ev(mapper).any() and not mapper.goals.store.tiles
    assert np.array_equal(mapper.occupancy.dense(grid).logodds, occ)


def test_accepted_detection_raises_the_value_map_within_the_update_radius():
    cfg = level_cfg()
    mapper = Mapper(cfg)
    report, _, _ = _detect(mapper, cfg, 0.9)
    g = GridSpec.from_config(cfg.map)
    mu, _ = mapper.value_map.dense(g)
    p = report.projections[0]
    r, c = (int(v) for v in g.to_local(p.rows[0], p.cols[0]))
    assert mu[r, c] > 0.7
    # The seen surface ends at x = 2.15; the radius is 10 px = 0.5 m. Cells behind the chair are out
    # of view, so only the goal observation can touch them.
    assert float(g.lattice_to_world(p.rows, p.cols)[0].max()) < 2.2
    far_r, far_c = (int(v) for v in g.world_to_cell(2.8, 0.0))
    assert mu[far_r, far_c] == np.float32(0.5)
    near_r, near_c = (int(v) for v in g.world_to_cell(2.45, 0.0))
    assert mu[near_r, near_c] > 0.5


def test_several_detections_in_one_frame_are_judged_separately():
    cfg = level_cfg()
    mapper = Mapper(cfg)
    depth, ids = shoot(cfg, _scene())
    chair = ids == CHAIR.id
    report = mapper.update(depth, ORIGIN, None, [GoalDetection(chair, 0.9), GoalDetection(chair, 0.1)])
    assert [p.reason for p in report.projections] == ["accepted", "low_confidence"]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"mask": np.zeros((4, 4), bool), "confidence": 1.5}, r"confidence must be in \[0, 1\]"),
        ({"mask": np.zeros((4, 4), bool), "confidence": float("nan")}, r"confidence must be in \[0, 1\]"),
        ({"mask": np.zeros((4, 4, 1), bool), "confidence": 0.5}, "mask must be a 2-D array"),
    ],
)
def test_bad_detection_is_rejected(kwargs, message):
    with pytest.raises(ValueError, match=message):
        GoalDetection(**kwargs)


def test_mask_of_the_wrong_size_names_both_shapes():
    cfg = level_cfg()
    mapper = Mapper(cfg)
    depth, _ = shoot(cfg, _scene())
    with pytest.raises(ValueError, match=r"image shape \(10, 10\) does not match the camera's 240x424"):
        mapper.update(depth, ORIGIN, None, [GoalDetection(np.ones((10, 10), bool), 0.9)])


def test_evidence_fusion_is_elementwise_max():
    a = np.array([[0.2, 0.9]], dtype=np.float32)
    b = np.array([[0.5, 0.1]], dtype=np.float32)
    np.testing.assert_array_equal(fuse_evidence(a, b), np.array([[0.5, 0.9]], dtype=np.float32))
