"""Log-odds occupancy against analytic scenes: a wall ahead, low and hanging boxes, no-return rays."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import ORIGIN, level_cfg, shoot, wall_ahead
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from edge.demo.boxworld import Box
from edge.geometry.grid import GridSpec
from edge.geometry.transforms import Pose2D
from edge.mapping.frame import FrameProjector, MapGeometry
from edge.mapping.occupancy import OccupancyGrid, fuse_occupancy

L_OCC, L_FREE = np.float32(0.7), np.float32(-0.2)


def _setup(cfg=None):
    cfg = cfg or level_cfg()
    grid = GridSpec.from_config(cfg.map)  # a 24 x 24 m window of the lattice around the origin
    return cfg, grid, FrameProjector(cfg), OccupancyGrid(MapGeometry.from_config(cfg.map), cfg.occupancy)


def _cell(grid, x, y):
    r, c = grid.world_to_cell(x, y)
    return int(r), int(c)


def test_wall_ahead_one_update():
    cfg, grid, proj, occ = _setup()
    depth, _ = shoot(cfg, [wall_ahead(2.02)])
    occ.integrate(proj.project(depth, Pose2D(0.0, 0.0, 0.0)))
    d = occ.dense(grid)
    L = d.logodds
    for x in (0.3, 1.0, 1.9):
        assert L[_cell(grid, x, 0.0)] == L_FREE, x
    assert L[_cell(grid, 2.03, 0.0)] == L_OCC
    assert L[_cell(grid, 1.0, 0.8)] == L_FREE  # 39 deg left, inside the 87 deg HFOV
    assert not d.explored[_cell(grid, 1.0, 1.0)]  # 45 deg: just outside
    behind, side, outside_fov = _cell(grid, 2.5, 0.0), _cell(grid, 0.0, 1.5), _cell(grid, 1.5, 1.6)
    for cell in (behind, side, outside_fov):
        assert L[cell] == 0.0 and not d.explored[cell]
    # The wall is the only obstacle and sits on its surface column.
    rows, cols = np.nonzero(d.obstacle_mask())
    xs, _ = grid.cell_to_world(rows, cols)
    assert np.all((xs > 2.0) & (xs < 2.1))


def test_repeated_updates_clip():
    cfg, grid, proj, occ = _setup()
    depth, _ = shoot(cfg, [wall_ahead(2.02)])
    frame = proj.project(depth, Pose2D(0.0, 0.0, 0.0))
    for _ in range(3):
        occ.integrate(frame)
    assert occ.dense(grid).logodds[_cell(grid, 1.0, 0.0)] == pytest.approx(-0.6, abs=1e-6)
    assert occ.dense(grid).logodds[_cell(grid, 2.03, 0.0)] == pytest.approx(2.1, abs=1e-6)
    for _ in range(20):
        occ.integrate(frame)
    assert occ.dense(grid).logodds[_cell(grid, 1.0, 0.0)] == pytest.approx(-3.0)
    assert occ.dense(grid).logodds[_cell(grid, 2.03, 0.0)] == pytest.approx(3.5)


def _ros_at(ros, res, x, y):
    """The published value of the cell containing world (x, y), read back through MapMetaData."""
    col = int(np.floor((x - ros.origin_x) / res + 1e-9))
    row = int(np.floor((y - ros.origin_y) / res + 1e-9))
    assert 0 <= row < ros.height and 0 <= col < ros.width
    return int(ros.data[row * ros.width + col])


def test_exports():
    cfg, grid, proj, occ = _setup()
    assert occ.to_ros_occupancy() is None  # nothing mapped yet: nothing to publish
    depth, _ = shoot(cfg, [wall_ahead(2.02)])
    frame = proj.project(depth, Pose2D(0.0, 0.0, 0.0))
    occ.integrate(frame)
    free, wall, unknown = _cell(grid, 1.0, 0.0), _cell(grid, 2.03, 0.0), _cell(grid, -1.0, 0.0)
    tri = occ.dense(grid).trinary()
    assert (tri[free], tri[wall], tri[unknown]) == (0, 1, -1)
    ros = occ.to_ros_occupancy()
    assert ros.data.dtype == np.int8 and ros.data.shape == (ros.width * ros.height,)
    assert ros.resolution == 0.05
    # The export covers exactly the explored bounding box: x from the camera to the wall's cells.
    assert 0.0 <= ros.origin_x <= 0.1 and ros.origin_x + ros.width * 0.05 == pytest.approx(2.05)
    assert ros.origin_y < -1.5 and ros.origin_y + ros.height * 0.05 > 1.5  # the 87 deg cone at 2 m
    # One hit: sigmoid(0.7) = 66.8 % (below the 1.5 publish threshold); one free: sigmoid(-0.2) = 45.0 %.
    res = 0.05
    assert (_ros_at(ros, res, 1.0, 0.0), _ros_at(ros, res, 2.03, 0.0)) == (45, 67)
    assert _ros_at(ros, res, 1.0, 1.5) == -1  # inside the box, outside the cone
    occ.integrate(frame)
    occ.integrate(frame)  # 2.1 >= 1.5: published as certain
    ros = occ.to_ros_occupancy()
    assert _ros_at(ros, res, 2.03, 0.0) == 100 and _ros_at(ros, res, 1.0, 0.0) == 35  # sigmoid(-0.6)
    assert set(np.unique(ros.data)) <= set(range(-1, 101))
    d = occ.dense(grid)
    assert np.array_equal(d.unknown_mask(), ~d.explored)
    assert not np.any(d.free_mask() & d.obstacle_mask())


def test_obstacle_band_ignores_low_and_hanging_boxes():
    cfg, grid, proj, occ = _setup()
    low = Box(2.5, -0.5, 0.0, 3.0, 0.5, 0.05)  # below the 0.10 m band bottom: floor clutter
    hanging = Box(1.5, 0.8, 1.6, 2.0, 1.2, 2.0)  # above the 1.5 m band top: passes over the robot
    depth, _ = shoot(cfg, [wall_ahead(4.02), low, hanging])
    occ.integrate(proj.project(depth, Pose2D(0.0, 0.0, 0.0)))
    assert occ.dense(grid).logodds[_cell(grid, 2.75, 0.0)] == L_FREE
    assert not occ.dense(grid).obstacle_mask()[_cell(grid, 1.75, 1.0)]
    assert occ.dense(grid).logodds[_cell(grid, 4.03, 0.0)] == L_OCC


def test_no_return_rays_are_free_to_max_range_but_never_obstacles():
    cfg, grid, proj, occ = _setup()
    depth = np.full((cfg.camera.height, cfg.camera.width), 50.0, dtype=np.float32)  # beyond max_depth
    occ.integrate(proj.project(depth, Pose2D(0.0, 0.0, 0.0)))
    assert occ.dense(grid).logodds[_cell(grid, 4.8, 0.0)] == L_FREE
    assert not occ.dense(grid).explored[_cell(grid, 5.3, 0.0)]
    assert not occ.dense(grid).obstacle_mask().any()


@pytest.mark.parametrize("bad", [0.0, np.nan, -1.0])
def test_invalid_depth_is_never_projected(bad):
    cfg, _, proj, occ = _setup()
    depth = np.full((cfg.camera.height, cfg.camera.width), bad, dtype=np.float32)
    frame = proj.project(depth, Pose2D(0.0, 0.0, 0.0))
    occ.integrate(frame)
    assert frame.n_projected == 0
    assert occ.bounds is None and not occ.store.tiles  # nothing observed: nothing stored


def test_holes_in_depth_leave_their_columns_unknown():
    cfg, grid, proj, occ = _setup()
    depth, _ = shoot(cfg, [wall_ahead(2.02)])
    depth[:, : cfg.camera.width // 2] = 0.0  # left half of the image (the robot's left) has no returns
    occ.integrate(proj.project(depth, Pose2D(0.0, 0.0, 0.0)))
    assert not occ.dense(grid).explored[_cell(grid, 1.5, 0.8)]
    assert occ.dense(grid).logodds[_cell(grid, 1.5, -0.8)] == L_FREE


def test_rotated_pose_maps_in_the_map_frame():
    cfg, grid, proj, occ = _setup()
    wall_north = Box(-6.0, 2.02, 0.0, 6.0, 2.12, 2.5)
    depth, _ = shoot(cfg, [wall_north], Pose2D(0.0, 0.0, math.pi / 2))
    occ.integrate(proj.project(depth, Pose2D(0.0, 0.0, math.pi / 2)))
    assert occ.dense(grid).logodds[_cell(grid, 0.0, 1.0)] == L_FREE
    assert occ.dense(grid).logodds[_cell(grid, 0.0, 2.03)] == L_OCC


def test_camera_offset_moves_the_view_origin():
    cfg, grid, proj, occ = _setup(level_cfg(**{"camera.x_offset_m": 0.5}))
    depth, _ = shoot(cfg, [wall_ahead(2.02)])
    frame = proj.project(depth, Pose2D(0.0, 0.0, 0.0))
    assert frame.camera_xy == (0.5, 0.0)
    occ.integrate(frame)
    assert occ.dense(grid).logodds[_cell(grid, 2.03, 0.0)] == L_OCC


def test_visited_marks_the_footprint_disk():
    _, grid, _, occ = _setup()
    occ.mark_visited(Pose2D(0.0, 0.0, 0.0), 0.32)
    visited = occ.dense(grid).visited
    n = int(visited.sum())
    assert abs(n - math.pi * 0.32**2 / 0.05**2) < 15
    assert visited[_cell(grid, 0.0, 0.0)] and visited[_cell(grid, 0.3, 0.0)]
    assert not visited[_cell(grid, 0.4, 0.0)]


def test_fusion_is_max_over_observed_cells_and_commutative():
    cfg, grid, proj, a = _setup()
    b = OccupancyGrid(MapGeometry.from_config(cfg.map), cfg.occupancy)
    depth, _ = shoot(cfg, [wall_ahead(2.02)])
    a.integrate(proj.project(depth, Pose2D(0.0, 0.0, 0.0)))
    depth_b, _ = shoot(cfg, [wall_ahead(1.02)])
    b.integrate(proj.project(depth_b, Pose2D(0.0, 0.0, 0.0)))
    ab, ba = fuse_occupancy(a, b, grid.bounds), fuse_occupancy(b, a, grid.bounds)
    assert np.array_equal(ab.logodds, ba.logodds) and np.array_equal(ab.explored, ba.explored)
    assert ab.logodds[_cell(grid, 1.03, 0.0)] == L_OCC  # b's obstacle beats a's free
    assert ab.logodds[_cell(grid, 1.5, 0.0)] == L_FREE  # only a saw it: a's evidence, not 0
    assert np.array_equal(ab.explored, a.dense(grid).explored | b.dense(grid).explored)


def test_fusion_rejects_mismatched_grids():
    cfg, _, _, a = _setup()
    geo = MapGeometry.from_config(cfg.map)
    other = OccupancyGrid(MapGeometry(GridSpec.lattice(0.1), geo.tile, geo.limit), cfg.occupancy)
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
    d = occ.window(occ.bounds) if occ.bounds else occ.dense(_setup()[1])
    L = d.logodds
    assert L.min() >= -3.0 and L.max() <= 3.5
    assert not np.any((L != 0) & ~d.explored)  # evidence only where observed
    assert not np.any(d.obstacle_mask() & ~d.explored)
    for key, tile in occ.store.tiles.items():  # no tile without an observed cell
        assert tile["explored"].any() or tile["visited"].any(), key


@pytest.mark.parametrize("fill", [0.0, np.nan, 0.05])  # no data (0), NaN, below the minimum depth
def test_a_frame_with_no_valid_depth_sees_nothing(fill):
    cfg, _, proj, occ = _setup()
    depth = np.full((cfg.camera.height, cfg.camera.width), fill, np.float32)
    f = proj.project(depth, ORIGIN)
    assert f.window == (0, 0, 0, 0) and f.visible.shape == (0, 0) and f.cone_conf.shape == (0, 0)
    assert f.visible.dtype == bool and f.cone_conf.dtype == np.float32
    assert f.n_projected == 0 and f.view is None
    occ.integrate(f)
    assert occ.bounds is None or occ.dense(GridSpec.from_config(cfg.map)).explored.sum() == 0


def test_a_wall_half_a_metre_ahead_still_clears_the_cells_before_it():
    cfg, grid, proj, occ = _setup()
    depth, _ = shoot(cfg, [wall_ahead(0.52)])  # free range below 1 m: the view is small, not empty
    f = proj.project(depth, ORIGIN)
    r0, r1, c0, c1 = f.window
    assert r1 > r0 and c1 > c0 and f.visible.any()
    occ.integrate(f)
    assert occ.dense(grid).logodds[_cell(grid, 0.3, 0.0)] == L_FREE
