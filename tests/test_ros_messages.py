"""Message conversions and the twist profile (no DDS): exact values, bad input, and the same bytes
from both message kits (what the node publishes is what the recorder writes)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from edge.config.loader import load
from edge.decision.actions import Action
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import Pose2D
from edge.ros import messages as m
from edge.ros.actuation import TwistExecutor, twist_profile
from edge.runtime.interfaces import MapSnapshot

rosbags = pytest.importorskip("rosbags", reason="the 'ros' extra")
from edge.ros.kit import RclpyKit, RosbagsKit  # noqa: E402

RB = RosbagsKit()


def _rclpy_kit():
    pytest.importorskip("rclpy", reason="the 'ros' extra (ROS 2 wheels)")
    return RclpyKit()


def _same_cdr(build):
    """``build(kit)`` gives the same message from both kits: rclpy's typesupport reads the recorder's
    CDR as the message the node publishes, and rosbags reads the node's CDR back to the same bytes
    (the two differ only in alignment padding, which Fast CDR leaves uninitialised)."""
    from rclpy.serialization import deserialize_message, serialize_message

    kit = _rclpy_kit()
    live = build(kit)
    msgtype = build(RB).__msgtype__
    recorded = RB.serialize(build(RB))

    def normalised(cdr: bytes) -> bytes:  # rosbags writes zero padding
        return RB.serialize(RB.deserialize(cdr, msgtype))

    assert normalised(serialize_message(live)) == recorded
    assert normalised(serialize_message(deserialize_message(recorded, type(live)))) == recorded


def test_both_kits_serialise_every_published_type_identically():
    occ = np.array([[-1, 0, 55], [100, 99, -1]], np.int8)
    snap = MapSnapshot(3.5, occ, 0.05, (-6.0, -6.0), ((1.0, 2.0),), (1.0, 2.0), "frontier", ((0.5, 0.5),))
    intr = Intrinsics(424, 240, 212.4, 212.5, 211.8, 119.6)
    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    builders = [
        lambda k: m.occupancy_grid_msg(k, (occ, (-6.0, -6.0), 0.05, 3, 2), 1_500_000_000, "map"),
        lambda k: m.targets_marker_array(k, snap, 7, "map"),
        lambda k: m.twist_msg(k, 0.6, -1.25),
        lambda k: m.action_msg(k, Action.TURN_RIGHT),
        lambda k: m.pose_stamped_msg(k, Pose2D(1.0, -2.0, 0.3), 5, "map"),
        lambda k: m.odometry_msg(k, Pose2D(1.0, -2.0, 0.3), 5, "map", "base_link"),
        lambda k: m.image_msg(k, rgb, 9, "cam", "rgb8"),
        lambda k: m.image_msg(k, np.ones((2, 3), np.float32), 9, "cam", "32FC1"),
        lambda k: m.camera_info_msg(k, intr, 9, "cam"),
        lambda k: m.diagnostics_msg(k, 11, "anygoal_edge: runtime", m.WARN, "holding", {"a": 1, "b": "x"}),
        lambda k: m.json_msg(k, {"b": 1, "a": [1.5, None]}),
        lambda k: k.new("geometry_msgs/msg/Pose2D", x=1.0, y=2.0, theta=0.5),
    ]
    for build in builders:
        _same_cdr(build)


def test_occupancy_export_tuple_converts_with_origin_and_layout():
    data = np.array([[-1, 0, 100], [7, -1, 50]], np.int8)  # row = y, column = x
    msg = m.occupancy_grid_msg(RB, (data, (-2.5, 1.0), 0.1, 3, 2), 2_000_000_001, "map")
    assert (msg.info.width, msg.info.height, msg.info.resolution) == (3, 2, 0.1)
    assert (msg.info.origin.position.x, msg.info.origin.position.y) == (-2.5, 1.0)
    assert msg.info.origin.orientation.w == 1.0
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (2, 1)
    assert msg.data.tolist() == [-1, 0, 100, 7, -1, 50]
    back = m.occupancy_from_msg(msg)
    np.testing.assert_array_equal(back.data, data)
    flat = m.occupancy_grid_msg(RB, (data.ravel(), (0, 0), 0.1, 3, 2), 0, "map")  # flat data works too
    assert flat.data.tolist() == msg.data.tolist()


@pytest.mark.parametrize(
    ("export", "error"),
    [
        ((np.zeros((2, 3), np.int8), (0, 0), 0.05, 3, 3), "has 6 cells .* width x height is 3 x 3 = 9"),
        (
            (np.zeros((3, 2), np.int8), (0, 0), 0.05, 3, 2),
            r"shape \(3, 2\) is not \(height, width\) = \(2, 3\)",
        ),
        ((np.zeros(6, np.int16), (0, 0), 0.05, 3, 2), "data must be int8, got int16"),
        ((np.array([0, -2, 0, 0, 0, 0], np.int8), (0, 0), 0.05, 3, 2), "cell 1 is -2: allowed -1 or 0..100"),
        ((np.zeros(6, np.int8), (0, 0), 0.0, 3, 2), "resolution 0.0 must be a positive number"),
        ((np.zeros(6, np.int8), (0, 0), 0.05), r"must be \(int8 data, \(origin_x, origin_y\), resolution"),
    ],
)
def test_bad_occupancy_exports_are_named(export, error):
    with pytest.raises(m.MessageError, match=error):
        m.occupancy_grid_msg(RB, export, 0, "map")


def test_the_mapper_grid_exports_as_ros_occupancy():
    """The explored bounding box, origin at its corner cell: lattice rows 10-11, column 20."""
    from edge.mapping.mapper import Mapper

    cfg = load("go1")
    mapper = Mapper(cfg)
    assert mapper.to_ros_occupancy() is None  # nothing mapped yet
    occ = mapper.occupancy
    rect = (10, 12, 20, 21)
    w = occ.store.read(rect)
    w["explored"][...] = True
    w["logodds"][0, 0] = 3.0  # above the publish threshold 1.5: certain obstacle; (11, 20) stays 0: 50 %
    occ.store.write(rect, w)
    occ.recompute_bounds()
    msg = m.occupancy_grid_msg(RB, m.grid_export(mapper.to_ros_occupancy()), 0, "map")
    assert (msg.info.width, msg.info.height) == (1, 2)
    assert list(msg.data) == [100, 50]
    res = cfg.map.resolution_m
    assert (msg.info.origin.position.x, msg.info.origin.position.y) == pytest.approx((20 * res, 10 * res))


@given(st.floats(-math.pi + 1e-9, math.pi - 1e-9))
@settings(max_examples=200, deadline=None)
def test_yaw_survives_a_pose_message_within_rounding(yaw):
    pose, ns = m.pose2d_from_msg(m.pose_stamped_msg(RB, Pose2D(0.5, -1.5, yaw), 42, "map"))
    assert ns == 42 and (pose.x, pose.y) == (0.5, -1.5)
    assert abs(math.remainder(pose.yaw - yaw, 2 * math.pi)) < 1e-12


def test_yaw_is_read_about_z_of_a_tilted_mocap_quaternion():
    msg = m.pose_stamped_msg(RB, Pose2D(0, 0, 0), 0, "map")
    # 90 deg about z, then 10 deg pitch: yaw stays 90 deg.
    cy, sy, cp, sp = (
        math.cos(math.pi / 4),
        math.sin(math.pi / 4),
        math.cos(math.radians(5)),
        math.sin(math.radians(5)),
    )
    q = msg.pose.orientation
    q.w, q.x, q.y, q.z = cy * cp, -sy * sp, cy * sp, sy * cp
    assert m.pose2d_from_msg(msg)[0].yaw == pytest.approx(math.pi / 2, abs=1e-12)
    q.w = 5.0
    with pytest.raises(m.MessageError, match="not a unit quaternion"):
        m.pose2d_from_msg(msg)
    q.w = float("nan")
    with pytest.raises(m.MessageError, match="non-finite"):
        m.pose2d_from_msg(msg)


def test_images_round_trip_and_honour_step_and_endianness():
    rgb = np.random.default_rng(1).integers(0, 256, (4, 5, 3), dtype=np.uint8)
    back, _ = m.image_from_msg(m.image_msg(RB, rgb[..., ::-1].copy(), 0, "c", "bgr8"))
    np.testing.assert_array_equal(back, rgb)  # BGR comes back as RGB
    mm = np.array([[0, 1000, 65535]], np.uint16)
    np.testing.assert_allclose(
        m.depth_from_msg(m.image_msg(RB, mm, 0, "c", "16UC1")), [[0.0, 1.0, 65.535]], rtol=1e-6
    )
    f = np.array([[1.5, np.nan, np.inf]], np.float32)
    np.testing.assert_array_equal(m.depth_from_msg(m.image_msg(RB, f, 0, "c", "32FC1")), [[1.5, 0.0, 0.0]])
    # A driver that pads rows (step > width * bytes) and sends big-endian 16-bit depth.
    msg = m.image_msg(RB, mm, 0, "c", "16UC1")
    padded = np.zeros((1, 10), np.uint8)
    padded[0, :6] = mm.astype(">u2").view(np.uint8).ravel()
    msg.data, msg.step, msg.is_bigendian = padded.ravel(), 10, 1
    np.testing.assert_allclose(m.depth_from_msg(msg), [[0.0, 1.0, 65.535]], rtol=1e-6)
    msg.step = 4  # too short for 3 pixels of 2 bytes
    with pytest.raises(m.MessageError, match="step 4"):
        m.image_from_msg(msg)
    with pytest.raises(m.MessageError, match="encoding 'yuv422' is not supported"):
        msg.encoding = "yuv422"
        m.image_from_msg(msg)
    with pytest.raises(m.MessageError, match="needs a uint8 array with 3 channel"):
        m.image_msg(RB, mm, 0, "c", "rgb8")


def test_camera_info_carries_the_intrinsics_exactly():
    intr = Intrinsics(424, 240, 212.4, 212.5, 211.8, 119.6)
    assert m.intrinsics_from_camera_info(m.camera_info_msg(RB, intr, 0, "cam")) == intr


def test_discrete_action_numbering_is_habitats():
    assert [
        m.action_msg(RB, a).data for a in (Action.STOP, Action.FORWARD, Action.TURN_LEFT, Action.TURN_RIGHT)
    ] == [0, 1, 2, 3]
    assert m.action_from_msg(RB.new("std_msgs/msg/UInt8", data=2)) == Action.TURN_LEFT
    with pytest.raises(m.MessageError, match="discrete action 7 is not one of 0 STOP, 1 FORWARD"):
        m.action_from_msg(RB.new("std_msgs/msg/UInt8", data=7))


@given(
    st.floats(0.05, 2.0),
    st.floats(5.0, 180.0),
    st.floats(0.01, 1.0),
    st.floats(1.0, 90.0),
)
@settings(max_examples=100, deadline=None)
def test_twist_profiles_cover_exactly_one_action(v, w_dps, forward_m, turn_deg):
    import dataclasses

    cfg = load("go1")
    nav = dataclasses.replace(cfg.nav, forward_m=forward_m, turn_deg=turn_deg)
    act = dataclasses.replace(cfg.actuation, linear_speed_mps=v, angular_speed_dps=w_dps)
    fwd = twist_profile(Action.FORWARD, nav, act)
    assert fwd.angular_z == 0.0 and fwd.distance_m == pytest.approx(forward_m, rel=1e-12)
    left, right = twist_profile(Action.TURN_LEFT, nav, act), twist_profile(Action.TURN_RIGHT, nav, act)
    assert left.angle_rad == pytest.approx(math.radians(turn_deg), rel=1e-12)
    assert right.angle_rad == pytest.approx(-math.radians(turn_deg), rel=1e-12)
    assert left.linear_x == right.linear_x == 0.0
    assert twist_profile(Action.STOP, nav, act).duration_s == 0.0


def test_executor_plays_then_zeroes_then_falls_silent():
    cfg = load("go1")
    ex = TwistExecutor(cfg.nav, cfg.actuation)
    seg = ex.start(Action.FORWARD, now=10.0)
    assert seg.duration_s == pytest.approx(0.25 / 0.6)
    assert ex.poll(10.0) == (0.6, 0.0) and ex.poll(10.4) == (0.6, 0.0)
    assert [ex.poll(10.5) for _ in range(4)] == [(0.0, 0.0)] * 3 + [None]
    ex.start(Action.TURN_LEFT, now=11.0)
    ex.halt()
    assert ex.poll(11.01) == (0.0, 0.0) and not ex.busy(11.01)
