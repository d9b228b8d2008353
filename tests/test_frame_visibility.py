"""The visible fan of a frame against a per-cell reference, at poses away from the origin and facing
every way: a lattice cell is visible when its centre lies in an azimuth bin of the camera and within
that bin's free range plus half a cell. A wall D ahead gives every bin the free range D / cos(a)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import level_cfg, shoot, wall_ahead

from edge.geometry.transforms import Pose2D
from edge.mapping.frame import FrameProjector, MapGeometry, cone_confidence, intrinsics_from_config

D = 2.02
RES = 0.05


def _reference(proj: FrameProjector, cam_x: float, cam_y: float, yaw: float, wall: float, tol: float):
    """(visible cells as a set of lattice (row, col), cone confidence per cell, cells on a boundary)."""
    span = wall / math.cos(proj.half_fov) + 3 * RES
    rows = np.arange(math.floor((cam_y - span) / RES), math.ceil((cam_y + span) / RES))
    cols = np.arange(math.floor((cam_x - span) / RES), math.ceil((cam_x + span) / RES))
    r, c = np.meshgrid(rows, cols, indexing="ij")
    dx, dy = (c + 0.5) * RES - cam_x, (r + 0.5) * RES - cam_y
    u = math.cos(yaw) * dx + math.sin(yaw) * dy
    v = -math.sin(yaw) * dx + math.cos(yaw) * dy
    ahead = u > 1e-3 * np.abs(v)
    t = np.where(ahead, v / np.where(ahead, u, 1.0), 0.0)
    pos = (t - proj.t_lo) / proj.bin_width
    k = np.floor(pos).astype(int)
    in_fan = ahead & (k >= 0) & (k < proj.n_bins)
    centre = np.arctan(proj.t_lo + (np.clip(k, 0, proj.n_bins - 1) + 0.5) * proj.bin_width)
    limit = wall / np.cos(centre) + 0.5 * RES
    rho = np.hypot(dx, dy)
    visible = in_fan & (rho <= limit)
    # Cells within float32 rounding of a bin edge or of the range limit may go either way.
    edge = ahead & ((np.abs(pos - np.round(pos)) < 1e-3) | (np.abs(rho - limit) < tol))
    conf = np.where(visible, cone_confidence(centre, proj.half_fov), 0.0)
    cells = {(int(a), int(b)) for a, b in zip(r[visible], c[visible], strict=True)}
    boundary = {(int(a), int(b)) for a, b in zip(r[edge], c[edge], strict=True)}
    confs = {
        (int(a), int(b)): float(x) for a, b, x in zip(r[visible], c[visible], conf[visible], strict=True)
    }
    return cells, confs, boundary


@pytest.mark.parametrize(
    "pose",
    [
        Pose2D(0.0, 0.0, 0.0),
        Pose2D(3.37, -2.11, 1.2),  # facing +y, mostly: the fan lies wholly above the camera
        Pose2D(-1.33, 4.41, math.pi),  # facing -x: the fan lies wholly left of the camera
        Pose2D(0.71, -0.93, -2.3),
        Pose2D(-2.6, -3.9, math.pi / 2),
    ],
)
@pytest.mark.parametrize("pitched", [False, True])
def test_visible_cells_match_the_per_cell_reference(pose, pitched):
    # Pitched 15 deg down and mounted 0.25 m ahead, bins are no longer image columns: the per-bin
    # reductions gather pixels, and a bin's free range is its nearest pixel's, within ~1 cm of D/cos.
    over = {"camera.pitch_deg": 15.0, "camera.x_offset_m": 0.25} if pitched else {}
    cfg = level_cfg(**over)
    proj = FrameProjector(cfg)
    assert (proj.column_bins is None) == pitched
    depth, _ = shoot(cfg, [wall_ahead(D)])  # the camera frame's view; the pose only places it
    f = proj.project(depth, pose)
    cam_x, cam_y = f.camera_xy
    off = 0.25 if pitched else 0.0
    assert (cam_x, cam_y) == pytest.approx(
        (pose.x + off * math.cos(pose.yaw), pose.y + off * math.sin(pose.yaw))
    )
    r0, r1, c0, c1 = f.window
    got_r, got_c = np.nonzero(f.visible)
    got = {(int(a) + r0, int(b) + c0) for a, b in zip(got_r, got_c, strict=True)}
    want, confs, boundary = _reference(proj, cam_x, cam_y, pose.yaw, D - off, 0.02 if pitched else 1e-3)
    assert len(want) > 1200  # the fan: about 2 m deep and 87 deg wide at 5 cm cells
    assert (got - want) <= boundary and (want - got) <= boundary, (len(got - want), len(want - got))
    # The window is the fan's bounding box with a small margin: per-frame work follows the view.
    rows, cols = [a for a, _ in got], [b for _, b in got]
    assert min(rows) - 3 <= r0 <= min(rows) and max(rows) < r1 <= max(rows) + 4
    assert min(cols) - 3 <= c0 <= min(cols) and max(cols) < c1 <= max(cols) + 4
    # Cells right in front of the camera are in the fan whichever way it faces.
    near = (
        math.floor((cam_y + 0.3 * math.sin(pose.yaw)) / RES),
        math.floor((cam_x + 0.3 * math.cos(pose.yaw)) / RES),
    )
    assert near in got
    # The cone confidence of each visible cell is its bin's, and zero outside the fan.
    for cell in sorted(want & got - boundary)[::50]:
        assert f.cone_conf[cell[0] - r0, cell[1] - c0] == pytest.approx(confs[cell], abs=1e-6)
    assert not f.cone_conf[~f.visible].any()


@pytest.mark.parametrize("depth_m, seen", [(0.5, True), (0.49, False)])
def test_depth_exactly_at_the_minimum_counts(depth_m, seen):
    cfg = level_cfg(**{"camera.min_depth_m": 0.5})  # 0.5 is exact in float32
    proj = FrameProjector(cfg)
    f = proj.project(
        np.full((cfg.camera.height, cfg.camera.width), depth_m, np.float32), Pose2D(1.0, 2.0, 0.3)
    )
    assert bool(f.used.any()) is seen and bool(f.visible.any()) is seen


@pytest.mark.parametrize(
    "pose", [Pose2D(3.37, -2.11, 1.2), Pose2D(-1.33, 4.41, math.pi), Pose2D(0.71, -0.93, -2.3)]
)
def test_obstacle_cells_hold_the_wall_face(pose):
    """Every obstacle cell contains a point of the wall's face (the line D ahead of the camera), so
    its centre is within half a cell diagonal of that line, at any fractional robot position."""
    cfg = level_cfg()
    f = FrameProjector(cfg).project(shoot(cfg, [wall_ahead(D)])[0], pose)
    rows, cols = f.obstacle_cells
    assert rows.size > 100
    dx, dy = (cols + 0.5) * RES - pose.x, (rows + 0.5) * RES - pose.y
    ahead = math.cos(pose.yaw) * dx + math.sin(pose.yaw) * dy
    assert np.abs(ahead - D).max() <= RES * math.sqrt(0.5) + 1e-4


def test_mapping_range_caps_the_free_range_and_obstacles():
    """occupancy.vision_range_cells * resolution below the depth limit: a wall beyond it is not an
    obstacle, and the view stops at the range."""
    cfg = level_cfg(**{"occupancy.vision_range_cells": 30})  # 1.5 m at 5 cm, depth limit 5 m
    proj = FrameProjector(cfg)
    assert proj.max_range == pytest.approx(1.5)
    f = proj.project(shoot(cfg, [wall_ahead(D)])[0], Pose2D(0.0, 0.0, 0.0))
    assert f.obstacle_cells[0].size == 0
    r0, _, c0, _ = f.window
    rows, cols = np.nonzero(f.visible)
    reach = np.hypot((cols + c0 + 0.5) * RES, (rows + r0 + 0.5) * RES)
    assert 1.45 < reach.max() <= 1.5 + 0.5 * RES + 1e-6


def test_map_limit_is_half_the_extent_each_way_and_its_edges():
    geo = MapGeometry.from_config(level_cfg(**{"map.max_extent_m": 30.0}).map)
    assert geo.limit == (-300, 300, -300, 300)  # 30 m / 2 / 0.05 m
    rows = np.array([-301, -300, 0, 299, 300, 0, 0, 0, 0])
    cols = np.array([0, 0, 0, 0, 0, -301, -300, 299, 300])
    np.testing.assert_array_equal(
        geo.inside(rows, cols), [False, True, True, True, False, False, True, True, False]
    )


def test_explicit_intrinsics_fill_in_from_the_hfov():
    cfg = level_cfg()
    w, h = cfg.camera.width, cfg.camera.height
    base = intrinsics_from_config(cfg)
    assert (base.cx, base.cy) == ((w - 1) / 2.0, (h - 1) / 2.0)
    only_fx = intrinsics_from_config(level_cfg(**{"camera.fx": 300.0}))
    assert (only_fx.fx, only_fx.fy, only_fx.cx, only_fx.cy) == (300.0, 300.0, base.cx, base.cy)
    full = intrinsics_from_config(
        level_cfg(**{"camera.fx": 300.0, "camera.fy": 310.0, "camera.cx": 200.0, "camera.cy": 110.0})
    )
    assert (full.fx, full.fy, full.cx, full.cy) == (300.0, 310.0, 200.0, 110.0)
