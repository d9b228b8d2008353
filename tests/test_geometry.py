"""Intrinsics, frame transforms (REP-103), the grid helper and invalid depth, against hand-worked values."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import make_cfg
from hypothesis import given
from hypothesis import strategies as st

from edge.geometry.grid import GridSpec
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import (
    CameraMount,
    Pose2D,
    base_to_world,
    camera_to_base,
    depth_masks,
    depth_to_camera_points,
)
from edge.mapping.frame import intrinsics_from_config


def test_intrinsics_from_hfov_goat_sensor():
    intr = Intrinsics.from_hfov(360, 640, 42.0)
    assert intr.fx == pytest.approx(180.0 / math.tan(math.radians(21.0)))
    assert intr.fx == pytest.approx(468.916, abs=1e-3)
    assert intr.fy == intr.fx
    assert (intr.cx, intr.cy) == (179.5, 319.5)
    assert intr.hfov_deg == pytest.approx(42.0)
    # Portrait: the vertical FOV is wider, 2 atan(320 / fx).
    assert intr.vfov_deg == pytest.approx(2 * math.degrees(math.atan(320 / intr.fx)))


def test_intrinsics_from_realsense_fields():
    intr = Intrinsics.from_realsense(424, 240, fx=212.3, fy=212.1, ppx=213.4, ppy=119.2)
    assert (intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy) == (
        424,
        240,
        212.3,
        212.1,
        213.4,
        119.2,
    )


def test_explicit_intrinsics_in_config_win_over_hfov():
    cfg = make_cfg("go1", **{"camera.fx": 300.0, "camera.cx": 200.0})
    intr = intrinsics_from_config(cfg)
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == (300.0, 300.0, 200.0, 119.5)


def test_downsampled_intrinsics_keep_rays():
    full = Intrinsics.from_realsense(424, 240, 212.0, 212.0, 211.5, 119.5)
    half = full.downsampled(2)
    assert (half.width, half.height) == (212, 120)
    # Pixel k of the strided image is pixel 2k of the original: same ray.
    for k in (0, 37, 211):
        assert (k - half.cx) / half.fx == pytest.approx((2 * k - full.cx) / full.fx)


@pytest.mark.parametrize("hfov", [0.0, 180.0, -5.0])
def test_bad_hfov_rejected(hfov):
    with pytest.raises(ValueError, match="hfov_deg must be in"):
        Intrinsics.from_hfov(100, 100, hfov)


def test_bad_focal_length_rejected():
    with pytest.raises(ValueError, match="focal lengths must be positive"):
        Intrinsics(10, 10, 0.0, 1.0, 5.0, 5.0)


def test_depth_to_camera_points_hand_values():
    intr = Intrinsics(5, 3, fx=2.0, fy=4.0, cx=2.0, cy=1.0)
    depth = np.full((3, 5), 2.0)
    pts = depth_to_camera_points(depth, intr)
    # Pixel (u=4, v=2): x = (4 - 2) / 2 * 2 = 2, y = (2 - 1) / 4 * 2 = 0.5, z = 2.
    np.testing.assert_allclose(pts[2, 4], [2.0, 0.5, 2.0])
    np.testing.assert_allclose(pts[1, 2], [0.0, 0.0, 2.0])


def test_depth_shape_mismatch_is_named():
    with pytest.raises(ValueError, match=r"depth shape \(2, 2\) does not match intrinsics 3x5"):
        depth_to_camera_points(np.zeros((2, 2)), Intrinsics(5, 3, 2.0, 2.0, 2.0, 1.0))


def test_optical_to_base_level_camera():
    mount = CameraMount(height_m=1.31, pitch_deg=0.0, x_offset_m=0.2)
    pts = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # forward, right, down
    out = camera_to_base(pts, mount)
    np.testing.assert_allclose(out[0], [1.2, 0.0, 1.31], atol=1e-12)  # optical z -> base x
    np.testing.assert_allclose(out[1], [0.2, -1.0, 1.31], atol=1e-12)  # optical x (right) -> base -y
    np.testing.assert_allclose(out[2], [0.2, 0.0, 0.31], atol=1e-12)  # optical y (down) -> base -z


def test_positive_pitch_looks_down():
    mount = CameraMount(height_m=1.0, pitch_deg=30.0)
    out = camera_to_base(np.array([[0.0, 0.0, 2.0]]), mount)
    np.testing.assert_allclose(
        out[0], [2 * math.cos(math.radians(30)), 0.0, 1.0 - 2 * math.sin(math.radians(30))]
    )


def test_base_to_world_yaw_quarter_turn():
    pose = Pose2D(1.0, 2.0, math.pi / 2)
    out = base_to_world(np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.0]]), pose)
    np.testing.assert_allclose(out, [[1.0, 3.0, 0.5], [0.0, 2.0, 0.0]], atol=1e-12)


def test_depth_masks_classify_every_invalid_kind():
    d = np.array([0.0, np.nan, -1.0, 0.05, 0.1, 2.0, 5.0, 5.01, np.inf, -np.inf])
    hit, beyond = depth_masks(d, 0.1, 5.0)
    assert hit.tolist() == [False, False, False, False, True, True, True, False, False, False]
    assert beyond.tolist() == [False, False, False, False, False, False, False, True, True, False]


def test_grid_cells_hand_values():
    g = GridSpec(240, 240, 0.05, -6.0, -6.0)
    row, col = g.world_to_cell(
        np.array([-6.0, -5.951, -5.949, 0.0, 5.99]), np.array([-6.0, -6.0, -5.99, 0.0, 5.99])
    )
    assert col.tolist() == [0, 0, 1, 120, 239]
    assert row.tolist() == [0, 0, 0, 120, 239]
    x, y = g.cell_to_world(0, 0)
    assert (float(x), float(y)) == pytest.approx((-5.975, -5.975))
    assert g.in_bounds(np.array([-1, 0, 239, 240]), np.array([0, 0, 0, 0])).tolist() == [
        False,
        True,
        True,
        False,
    ]
    assert g.cells_from_metres(0.32) == 6


@given(
    st.floats(-5.99, 5.99, allow_nan=False),
    st.floats(-5.99, 5.99, allow_nan=False),
)
def test_world_cell_round_trip_within_half_a_cell(x, y):
    g = GridSpec(240, 240, 0.05, -6.0, -6.0)
    row, col = g.world_to_cell(x, y)
    assert g.in_bounds(row, col)
    cx, cy = g.cell_to_world(row, col)
    assert abs(cx - x) <= 0.025 + 1e-9 and abs(cy - y) <= 0.025 + 1e-9


@given(st.integers(0, 479), st.integers(0, 479))
def test_cell_world_cell_is_identity(row, col):
    g = GridSpec(480, 480, 0.05, -12.0, -12.0)
    x, y = g.cell_to_world(row, col)
    assert tuple(int(v) for v in g.world_to_cell(x, y)) == (row, col)
