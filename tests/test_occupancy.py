"""Log-odds occupancy against analytic scenes: a wall ahead, low and hanging boxes, no-return rays."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import level_cfg, shoot, wall_ahead
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from edge.demo.boxworld import Box
from edge.geometry.grid import GridSpec
from edge.geometry.transforms import Pose2D
from edge.mapping.frame import FrameProjector
from edge.mapping.occupancy import OccupancyGrid, fuse_occupancy

L_OCC, L_FREE = np.float32(0.7), np.float32(-0.2)


def _setup(cfg=None):
    cfg = cfg or level_cfg()
    grid = GridSpec.from_config(cfg.map)
    return cfg, grid, FrameProjector(cfg, grid), OccupancyGrid(grid, cfg.occupancy)


def _cell(grid, x, y):
    r, c = grid.world_to_cell(x, y)
    return int(r), int(c)


def test_wall_ahead_one_update():
    cfg, grid, proj, occ = _setup()
    depth, _ = shoot(cfg, [wall_ahead(2.02)])
    occ.integrate(proj.project(depth, Pose2D(0.0, 0.0, 0.0)))
    L = occ.logodds
    for x in (0.3, 1.0, 1.9):
        assert L[_cell(grid, x, 0.0)] == L_FREE, x
    assert L[_cell(grid, 2.03, 0.0)] == L_OCC
    assert L[_cell(grid, 1.0, 0.8)] == L_FREE  # 39 deg left, inside the 87 deg HFOV
    assert not occ.explored[_cell(grid, 1.0, 1.0)]  # 45 deg: just outside
    behind, side, outside_fov = _cell(grid, 2.5, 0.0), _cell(grid, 0.0, 1.5), _cell(grid, 1.5, 1.6)
    for cell in (behind, side, outside_fov):
        assert L[cell] == 0.0 and not occ.explored[cell]
    # The wall is the only obstacle and sits on its surface column.
    rows, cols = np.nonzero(occ.obstacle_mask())
    xs, _ = grid.cell_to_world(rows, cols)
    assert np.all((xs > 2.0) & (xs < 2.1))


def test_repeated_updates_clip():
    cfg, grid, proj, occ = _setup()
    depth, _ = shoot(cfg, [wall_ahead(2.02)])
    frame = proj.project(depth, Pose2D(0.0, 0.0, 0.0))
    for _ in range(3):
        occ.integrate(frame)
    assert occ.logodds[_cell(grid, 1.0, 0.0)] == pytest.approx(-0.6, abs=1e-6)
    assert occ.logodds[_cell(grid, 2.03, 0.0)] == pytest.approx(2.1, abs=1e-6)
    for _ in range(20):
        occ.integrate(frame)
    assert occ.logodds[_cell(grid, 1.0, 0.0)] == pytest.approx(-3.0)
    assert occ.logodds[_cell(grid, 2.03, 0.0)] == pytest.approx(3.5)


def test_exports():
    cfg, grid, proj, occ = _setup()
    depth, _ = shoot(cfg, [wall_ahead(2.02)])
    frame = proj.project(depth, Pose2D(0.0, 0.0, 0.0))
    occ.integrate(frame)
    free, wall, unknown = _cell(grid, 1.0, 0.0), _cell(grid, 2.03, 0.0), _cell(grid, -1.0, 0.0)
    tri = occ.trinary()
    assert (tri[free], tri[wall], tri[unknown]) == (0, 1, -1)
    ros = occ.to_ros_occupancy()
    assert ros.dtype == np.int8
    # One hit: sigmoid(0.7) = 66.8 % (below the 1.5 publish threshold); one free: sigmoid(-0.2) = 45.0 %.
    assert (ros[free], ros[wall], ros[unknown]) == (45, 67, -1)
    occ.integrate(frame)
    occ.integrate(frame)  # 2.1 >= 1.5: published as certain
    ros = occ.to_ros_occupancy()
    assert ros[wall] == 100 and ros[free] == 35  # sigmoid(-0.6) = 35.4 %
    assert set(np.unique(ros)) <= set(range(-1, 101))
    assert np.array_equal(occ.unknown_mask(), ~occ.explored)
    assert not np.any(occ.free_mask() & occ.obstacle_mask())


def test_obstacle_band_ignores_low_and_hanging_boxes():
    cfg, grid, proj, occ = _setup()
    low = Box(2.5, -0.5, 0.0, 3.0, 0.5, 0.05)  # below the 0.10 m band bottom: floor clutter
    hanging = Box(1.5, 0.8, 1.6, 2.0, 1.2, 2.0)  # above the 1.5 m band top: passes over the robot
    depth, _ = shoot(cfg, [wall_ahead(4.02), low, hanging])
    occ.integrate(proj.project(depth, Pose2D(0.0, 0.0, 0.0)))
    assert occ.logodds[_cell(grid, 2.75, 0.0)] == L_FREE
    assert not occ.obstacle_mask()[_cell(grid, 1.75, 1.0)]
    assert occ.logodds[_cell(grid, 4.03, 0.0)] == L_OCC


def test_no_return_rays_are_free_to_max_range_but_never_obstacles():
    cfg, grid, proj, occ = _setup()
    depth = np.full((cfg.camera.height, cfg.camera.width), 50.0, dtype=np.float32)  # beyond max_depth
    occ.integrate(proj.project(depth, Pose2D(0.0, 0.0, 0.0)))
    assert occ.logodds[_cell(grid, 4.8, 0.0)] == L_FREE
    assert not occ.explored[_cell(grid, 5.3, 0.0)]
    assert not occ.obstacle_mask().any()


@pytest.mark.parametrize("bad", [0.0, np.nan, -1.0])
def test_invalid_depth_is_never_projected(bad):
    cfg, _, proj, occ = _setup()
    depth = np.full((cfg.camera.height, cfg.camera.width), bad, dtype=np.float32)
    frame = proj.project(depth, Pose2D(0.0, 0.0, 0.0))
    occ.integrate(frame)
    assert frame.points.shape == (0, 3)
    assert not occ.explored.any() and not occ.logodds.any()


def test_holes_in_depth_leave_their_columns_unknown():
    cfg, grid, proj, occ = _setup()
    depth, _ = shoot(cfg, [wall_ahead(2.02)])
    depth[:, : cfg.camera.width // 2] = 0.0  # left half of the image (the robot's left) has no returns
    occ.integrate(proj.project(depth, Pose2D(0.0, 0.0, 0.0)))
    assert not occ.explored[_cell(grid, 1.5, 0.8)]
    assert occ.logodds[_cell(grid, 1.5, -0.8)] == L_FREE


def test_rotated_pose_maps_in_the_map_frame():
    cfg, grid, proj, occ = _setup()
    wall_north = Box(-6.0, 2.02, 0.0, 6.0, 2.12, 2.5)
    depth, _ = shoot(cfg, [wall_north], Pose2D(0.0, 0.0, math.pi / 2))
    occ.integrate(proj.project(depth, Pose2D(0.0, 0.0, math.pi / 2)))
    assert occ.logodds[_cell(grid, 0.0, 1.0)] == L_FREE
    assert occ.logodds[_cell(grid, 0.0, 2.03)] == L_OCC


def test_camera_offset_moves_the_view_origin():
    cfg, grid, proj, occ = _setup(level_cfg(**{"camera.x_offset_m": 0.5}))
    depth, _ = shoot(cfg, [wall_ahead(2.02)])
    frame = proj.project(depth, Pose2D(0.0, 0.0, 0.0))
    assert frame.camera_xy == (0.5, 0.0)
    occ.integrate(frame)
    assert occ.logodds[_cell(grid, 2.03, 0.0)] == L_OCC


def test_visited_marks_the_footprint_disk():
    _, grid, _, occ = _setup()
    occ.mark_visited(Pose2D(0.0, 0.0, 0.0), 0.32)
    n = int(occ.visited.sum())
    assert abs(n - math.pi * 0.32**2 / 0.05**2) < 15
    assert occ.visited[_cell(grid, 0.0, 0.0)] and occ.visited[_cell(grid, 0.3, 0.0)]
    assert not occ.visited[_cell(grid, 0.4, 0.0)]


def test_fusion_is_max_over_observed_cells_and_commutative():
    cfg, grid, proj, a = _setup()
    b = OccupancyGrid(grid, cfg.occupancy)
    depth, _ = shoot(cfg, [wall_ahead(2.02)])
    a.integrate(proj.project(depth, Pose2D(0.0, 0.0, 0.0)))
    depth_b, _ = shoot(cfg, [wall_ahead(1.02)])
    b.integrate(proj.project(depth_b, Pose2D(0.0, 0.0, 0.0)))
    ab, ba = fuse_occupancy(a, b), fuse_occupancy(b, a)
    assert np.array_equal(ab.logodds, ba.logodds) and np.array_equal(ab.explored, ba.explored)
    assert ab.logodds[_cell(grid, 1.03, 0.0)] == L_OCC  # b's obstacle beats a's free
    assert ab.logodds[_cell(grid, 1.5, 0.0)] == L_FREE  # only a saw it: a's evidence, not 0
    assert np.array_equal(ab.explored, a.explored | b.explored)


def test_fusion_rejects_mismatched_grids():
    cfg, _, _, a = _setup()
    other = OccupancyGrid(GridSpec(10, 10, 0.05, 0.0, 0.0), cfg.occupancy)
    with pytest.raises(ValueError, match="different geometry"):
        fuse_occupancy(a, other)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    x=st.floats(-4, 4),
    y=st.floats(-4, 4),
    yaw=st.floats(-math.pi, math.pi),
    frames=st.integers(1, 6),
)
def test_invariants_under_random_frames(seed, x, y, yaw, frames):
    cfg, _, proj, occ = _setup()
    rng = np.random.default_rng(seed)
    for _ in range(frames):
        depth = rng.uniform(-1.0, 8.0, size=(cfg.camera.height, cfg.camera.width)).astype(np.float32)
        depth[rng.random(depth.shape) < 0.1] = np.nan
        occ.integrate(proj.project(depth, Pose2D(x, y, yaw)))
    L = occ.logodds
    assert L.min() >= -3.0 and L.max() <= 3.5
    assert not np.any((L != 0) & ~occ.explored)  # evidence only where observed
    assert not np.any(occ.obstacle_mask() & ~occ.explored)
