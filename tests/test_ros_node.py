"""The ROS 2 node over real DDS on loopback: every message here crosses a second participant."""

from __future__ import annotations

import asyncio
import json
import math
import zlib

import numpy as np
import pytest

pytest.importorskip("rclpy", reason="the 'ros' extra (ROS 2 PyPI wheels)")

from edge.config.loader import ConfigError, load
from edge.decision.actions import Action
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import Pose2D
from edge.ros import messages as m
from edge.ros.node import RosFrameSource, check_topics, open_ros
from edge.runtime.interfaces import ActionCommand, GoalEvent, MapSnapshot, parse_goal
from tests.ros_peer import Peer, connected, isolated, wait_for


class Submitter:
    """The runtime's goal API as the node sees it: parse, keep, or raise GoalError."""

    def __init__(self):
        self.accepted = []

    def submit(self, raw, source=""):
        req = parse_goal(raw, source)
        self.accepted.append(req)
        return req


def _tag(request) -> str:
    """A topic prefix of this test's own (parametrized ids included)."""
    return f"/n{zlib.crc32(request.node.nodeid.encode()):08x}"


@pytest.fixture(scope="module")
def peer():
    p = Peer()
    yield p
    p.close()


@pytest.fixture
def robot(request):
    cfg = isolated(load("go1"), _tag(request))
    sub = Submitter()
    io = open_ros(cfg, sub, {})
    yield cfg, io, sub
    io.sink.close()
    io.close()


def _cmd(action, seq=0, period=0.5):
    return ActionCommand(action, "running", seq, 100.0 + seq, seq, "g", period, {"mode": "explore"})


def _twists(box):
    return [(t, msg.linear.x, msg.angular.z) for t, msg in list(box)]


def test_forward_is_a_timed_twist_profile_then_zero(peer, robot):
    cfg, io, _ = robot
    actions = peer.listen(cfg.ros.action_topic, "std_msgs/msg/UInt8")
    vel = peer.listen(cfg.ros.cmd_vel_topic, "geometry_msgs/msg/Twist")
    assert connected(io.sink._vel_pub) and connected(io.sink._action_pub)
    io.sink.send(_cmd(Action.FORWARD))
    act = cfg.actuation
    duration = cfg.nav.forward_m / act.linear_speed_mps  # 0.25 m at 0.6 m/s
    assert wait_for(lambda: any(lx == 0.0 for _, lx, _ in _twists(vel)), timeout=5)
    assert wait_for(lambda: len(actions) == 1)
    assert actions[0][1].data == 1  # FORWARD in the Habitat numbering
    got = _twists(vel)
    moving = [g for g in got if g[1] != 0.0]
    assert {(lx, az) for _, lx, az in moving} == {(act.linear_speed_mps, 0.0)}
    # Republished at publish_hz for the profile's duration (a tick of slack either side)...
    assert abs(len(moving) - duration * act.publish_hz) <= 2
    span = moving[-1][0] - moving[0][0]
    assert span == pytest.approx(duration, abs=2.5 / act.publish_hz + 0.05)
    # ...then zero_repeats zeros, then silence (the base controller's own timeout holds it).
    assert wait_for(lambda: len(_twists(vel)) >= len(moving) + act.zero_repeats)
    n = len(_twists(vel))
    assert wait_for(lambda: False, timeout=0.3) is False and len(_twists(vel)) == n
    assert all(lx == 0.0 and az == 0.0 for _, lx, az in _twists(vel)[len(moving) :])


def test_turns_have_the_configured_yaw_rate_and_sign(peer, robot):
    cfg, io, _ = robot
    vel = peer.listen(cfg.ros.cmd_vel_topic, "geometry_msgs/msg/Twist")
    assert connected(io.sink._vel_pub)
    io.sink.send(_cmd(Action.TURN_RIGHT))
    assert wait_for(lambda: any(az != 0.0 for _, _, az in _twists(vel)))
    w = math.radians(cfg.actuation.angular_speed_dps)
    assert {az for _, _, az in _twists(vel) if az != 0.0} == {-w}
    io.sink.send(_cmd(Action.TURN_LEFT, seq=1))
    assert wait_for(lambda: any(az > 0 for _, _, az in _twists(vel)))
    assert {az for _, _, az in _twists(vel) if az > 0} == {w}


def test_hold_zeroes_the_twist_at_once(peer, robot):
    cfg, io, _ = robot
    vel = peer.listen(cfg.ros.cmd_vel_topic, "geometry_msgs/msg/Twist")
    assert connected(io.sink._vel_pub)
    cfg_slow = cfg.actuation.linear_speed_mps
    io.sink.send(_cmd(Action.FORWARD))
    assert wait_for(lambda: len(_twists(vel)) >= 2)
    io.sink.hold("pose stale")
    t_hold = __import__("time").monotonic()
    assert wait_for(lambda: _twists(vel)[-1][1] == 0.0, timeout=2)
    wait_for(lambda: False, timeout=0.3)
    after = [g for g in _twists(vel) if g[0] > t_hold + 0.05]
    assert after == [] or all(lx == 0.0 for _, lx, _ in after)
    assert any(lx == cfg_slow for _, lx, _ in _twists(vel))
    assert io.sink.held == "pose stale"


def test_close_sends_stop_and_zero_twist_before_returning(peer, robot):
    cfg, io, _ = robot
    actions = peer.listen(cfg.ros.action_topic, "std_msgs/msg/UInt8")
    vel = peer.listen(cfg.ros.cmd_vel_topic, "geometry_msgs/msg/Twist")
    assert connected(io.sink._vel_pub) and connected(io.sink._action_pub)
    io.sink.send(_cmd(Action.FORWARD))
    io.sink.close()  # acknowledged by the reliable readers when it returns
    assert wait_for(lambda: [a.data for _, a in actions] == [1, 0], timeout=2)
    assert _twists(vel)[-1][1:] == (0.0, 0.0)
    io.sink.send(_cmd(Action.FORWARD, seq=1))  # nothing moves after close
    wait_for(lambda: False, timeout=0.2)
    assert [a.data for _, a in actions] == [1, 0]


async def _first(aiter, timeout=10.0):
    return await asyncio.wait_for(aiter.__anext__(), timeout)


def _publish_until(pub, msg, done, timeout=10.0):
    """Best-effort readers may miss a message sent right after discovery: resend until seen."""

    async def go():
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while loop.time() < deadline and not done():
            pub.publish(msg)
            await asyncio.sleep(0.05)

    return go()


def _receive_one(source, iterate, pubs, timeout=10.0):
    """Start ``source`` and publish ``pubs`` ((publisher, message), ...) every 50 ms until its
    iterator yields; return that first item. Best-effort readers may miss what is sent right
    after discovery, hence the repeats."""
    got = []

    async def run():
        await source.start()
        it = iterate().__aiter__()

        async def send():
            while not got:
                for pub, msg in pubs:
                    pub.publish(msg)
                await asyncio.sleep(0.05)

        sender = asyncio.ensure_future(send())
        try:
            got.append(await _first(it, timeout))
        finally:
            got.append(None)
            await sender
            await source.stop()

    asyncio.run(run())
    return got[0]


@pytest.mark.parametrize("kind", ["pose", "odom", None])
def test_pose_topic_gives_planar_pose_samples(peer, request, kind):
    cfg = isolated(load("go1"), _tag(request))
    io = open_ros(cfg, None, {"pose_type": kind})
    k = peer.kit
    stamp_ns = 1_765_620_000_250_000_000
    if kind == "odom":
        msg = m.odometry_msg(k, Pose2D(1.5, -2.0, 0.75), stamp_ns, "map", "base_link")
        pub = peer.publisher(cfg.ros.pose_topic, "nav_msgs/msg/Odometry")
    else:
        msg = m.pose_stamped_msg(k, Pose2D(1.5, -2.0, 0.75), stamp_ns, "map")
        pub = peer.publisher(cfg.ros.pose_topic, "geometry_msgs/msg/PoseStamped")
    try:
        s = _receive_one(io.pose_source, io.pose_source.poses, [(pub, msg)])
    finally:
        io.close()
    assert (s.pose.x, s.pose.y) == (1.5, -2.0)
    assert s.pose.yaw == pytest.approx(0.75, abs=1e-12)
    assert s.stamp == pytest.approx(1_765_620_000.25, abs=1e-6)
    assert io.pose_source.msgtype == (
        "nav_msgs/msg/Odometry" if kind == "odom" else "geometry_msgs/msg/PoseStamped"
    )


def test_bad_poses_are_dropped_and_counted(peer, robot):
    cfg, io, _ = robot
    pub = peer.publisher(cfg.ros.pose_topic, "geometry_msgs/msg/PoseStamped")
    msg = m.pose_stamped_msg(peer.kit, Pose2D(0, 0, 0), 1, "map")
    msg.pose.orientation.w = 2.0  # not a unit quaternion

    async def run():
        await io.pose_source.start()
        await _publish_until(pub, msg, lambda: io.pose_source.rejected > 0)
        await io.pose_source.stop()

    asyncio.run(run())
    assert io.pose_source.rejected > 0


def test_estop_states_follow_the_topic(peer, robot):
    cfg, io, _ = robot
    pub = peer.publisher(cfg.ros.estop_topic, "std_msgs/msg/Bool")
    states = []

    async def run():
        it = io.estop.states().__aiter__()
        states.append(await _first(it))  # released until told otherwise
        assert connected(pub)
        pub.publish(m.bool_msg(peer.kit, True))
        states.append(await _first(it))
        pub.publish(m.bool_msg(peer.kit, True))  # a repeat is passed on too: the heartbeat
        states.append(await _first(it))
        pub.publish(m.bool_msg(peer.kit, False))
        states.append(await _first(it))
        await io.estop.stop()

    asyncio.run(run())
    assert [(s.engaged, s.heard) for s in states] == [
        (False, False),
        (True, True),
        (True, True),
        (False, True),
    ]
    assert states[1].reason.endswith("engaged") and states[0].reason.endswith("no message yet")


def test_goals_arrive_by_topic_image_and_parameter_service(peer, robot):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    cfg, _, sub = robot
    text = peer.publisher(cfg.ros.goal_topic, "std_msgs/msg/String")
    assert connected(text)
    text.publish(m.string_msg(peer.kit, "chair"))
    text.publish(m.string_msg(peer.kit, '{"description": "the red sofa by the window", "name": "sofa"}'))
    assert wait_for(lambda: len(sub.accepted) == 2)
    assert [(g.kind, g.name) for g in sub.accepted] == [("object", "chair"), ("description", "sofa")]

    img = peer.publisher(cfg.ros.goal_image_topic, "sensor_msgs/msg/Image")
    assert connected(img)
    photo = np.random.default_rng(0).integers(0, 256, (32, 40, 3), dtype=np.uint8)
    img.publish(m.image_msg(peer.kit, photo[..., ::-1].copy(), 5, "mug", "bgr8"))
    assert wait_for(lambda: len(sub.accepted) == 3)
    g = sub.accepted[2]
    assert (g.kind, g.name) == ("image", "mug")
    np.testing.assert_array_equal(g.image, photo)

    client = peer.node.create_client(SetParameters, f"/{cfg.ros.node_name}/set_parameters")
    assert client.wait_for_service(timeout_sec=10)

    def set_goal(value: str):
        req = SetParameters.Request()
        req.parameters = [
            Parameter(
                name="goal", value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
            )
        ]
        fut = client.call_async(req)
        assert wait_for(fut.done)
        return fut.result().results[0]

    ok = set_goal("object: mug")
    assert ok.successful is True
    bad = set_goal('{"object": "mug", "colour": "red"}')
    assert bad.successful is False
    assert bad.reason.startswith("unknown goal key(s) colour; allowed: description, id, image")
    assert len(sub.accepted) == 4


def test_map_targets_traces_and_status_are_published(peer, robot):
    cfg, io, _ = robot
    events = io.events[0]
    occ = np.full((4, 6), -1, np.int8)
    occ[1, 2:5] = [0, 55, 100]
    snap = MapSnapshot(
        stamp=12.5,
        occupancy=occ,
        resolution_m=0.05,
        origin_xy=(-6.0, -6.0),
        frontiers=((1.0, 2.0), (3.0, -1.0)),
        target=(1.0, 2.0),
        target_kind="frontier",
        goal_candidates=((0.5, 0.5),),
    )
    events.on_map(snap)
    events.on_action(_cmd(Action.TURN_LEFT, seq=7))
    events.on_goal(GoalEvent("rejected", None, "empty goal", 12.0, ""))
    events.on_status({"state": "holding", "level": "warn", "drops": {"frames": 3}})
    # Late joiners still get the latched map, targets and goal events (transient local).
    grid = peer.listen(cfg.ros.map_topic, "nav_msgs/msg/OccupancyGrid", latched=True)
    targets = peer.listen(cfg.ros.targets_topic, "visualization_msgs/msg/MarkerArray", latched=True)
    goals = peer.listen(cfg.ros.goal_events_topic, "std_msgs/msg/String", latched=True)
    assert wait_for(lambda: grid and targets and goals)
    g = m.occupancy_from_msg(grid[0][1])
    np.testing.assert_array_equal(g.data, occ)
    assert (g.origin, g.width, g.height) == ((-6.0, -6.0), 6, 4)
    assert g.resolution == pytest.approx(0.05)  # MapMetaData.resolution is float32
    assert grid[0][1].header.frame_id == "map" and grid[0][1].header.stamp.sec == 12
    ns = {(mk.ns, mk.id): mk for mk in targets[0][1].markers}
    assert targets[0][1].markers[0].action == m.DELETEALL
    assert [(p.x, p.y) for p in ns[("frontiers", 0)].points] == [(1.0, 2.0), (3.0, -1.0)]
    assert (ns[("target", 0)].pose.position.x, ns[("target", 1)].text) == (1.0, "frontier")
    assert [(p.x, p.y) for p in ns[("goal_candidates", 0)].points] == [(0.5, 0.5)]
    assert json.loads(goals[0][1].data)["reason"] == "empty goal"
    trace = peer.listen(cfg.ros.trace_topic, "std_msgs/msg/String")
    diag = peer.listen(cfg.ros.status_topic, "diagnostic_msgs/msg/DiagnosticArray")
    assert connected(events._trace_pub) and connected(events._status_pub)
    events.on_action(_cmd(Action.TURN_LEFT, seq=8))
    events._last_status = -math.inf
    events.on_status({"state": "holding", "level": "warn", "drops": {"frames": 3}})
    assert wait_for(lambda: trace and diag)
    rec = json.loads(trace[0][1].data)
    assert (rec["seq"], rec["action"], rec["trace"]) == (8, "TURN_LEFT", {"mode": "explore"})
    st = diag[0][1].status[0]
    assert st.level == bytes([m.WARN]) and st.message == "holding"
    assert {kv.key: kv.value for kv in st.values}["drops"] == '{"frames": 3}'


def test_camera_topics_make_aligned_frames(peer, request):
    cfg = isolated(load("go1"), _tag(request))
    io = open_ros(cfg, None, {"camera": "ros"})
    src: RosFrameSource = io.frame_source
    k = peer.kit
    intr = Intrinsics(8, 6, 5.0, 5.0, 3.5, 2.5)
    depth_mm = np.arange(48, dtype=np.uint16).reshape(6, 8) * 100
    rgb = np.zeros((6, 8, 3), np.uint8)
    ns = 1_765_620_001_000_000_000
    pubs = [
        (
            peer.publisher(cfg.ros.camera_info_topic, "sensor_msgs/msg/CameraInfo", reliable=False),
            m.camera_info_msg(k, intr, ns, "cam"),
        ),
        (
            peer.publisher(cfg.ros.color_topic, "sensor_msgs/msg/Image", reliable=False),
            m.image_msg(k, rgb, ns, "cam", "rgb8"),
        ),
        (
            peer.publisher(cfg.ros.depth_topic, "sensor_msgs/msg/Image", reliable=False),
            m.image_msg(k, depth_mm, ns, "cam", "16UC1"),
        ),
    ]
    try:
        f = _receive_one(src, src.frames, pubs)
    finally:
        io.close()
    assert f.intrinsics == intr and f.stamp == pytest.approx(1_765_620_001.0)
    np.testing.assert_allclose(f.depth, depth_mm * np.float32(0.001))


def test_invalid_topic_names_are_config_errors():
    cfg = load("go1")
    bad = __import__("dataclasses").replace(
        cfg, ros=__import__("dataclasses").replace(cfg.ros, goal_topic="/any goal")
    )
    with pytest.raises(ConfigError, match=r"ros\.goal_topic = '/any goal': not a valid ROS 2 topic name"):
        check_topics(bad)
