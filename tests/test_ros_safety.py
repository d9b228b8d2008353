"""The safety behaviours end to end through real ROS 2 messages: the runtime's pipeline with the
node's sink, pose source and e-stop, and a second DDS participant playing the motion-capture
bridge, the operator and the robot's base controller.

Clock: the runtime runs on the wall clock (as on the robot); the 0.5 s staleness limit is judged
on arrival times, and the assertions leave a margin of several safety ticks.
"""

from __future__ import annotations

import asyncio
import dataclasses
import threading
import time
import zlib

import numpy as np
import pytest

pytest.importorskip("rclpy", reason="the 'ros' extra (ROS 2 PyPI wheels)")

from edge.config.loader import apply_overrides, load
from edge.geometry.transforms import Pose2D
from edge.mapping.frame import intrinsics_from_config
from edge.ros import messages as m
from edge.ros.node import open_ros
from edge.runtime.interfaces import CameraFrame
from edge.runtime.perception import NullPerception
from edge.runtime.pipeline import Runtime
from tests.ros_peer import Peer, connected, isolated, wait_for


class Camera:
    """Frames of a wall 2 m ahead at 15 fps, stamped with ROS (Unix) time; ``paused`` stops them."""

    name = "test-camera"

    def __init__(self, cfg):
        self.intr = intrinsics_from_config(cfg)
        self.depth = np.full((self.intr.height, self.intr.width), 2.0, np.float32)
        self.paused = False

    async def start(self):
        pass

    async def frames(self):
        seq = 0
        while True:
            await asyncio.sleep(1 / 15)
            if not self.paused:
                yield CameraFrame(None, self.depth, time.time(), self.intr, seq)
                seq += 1

    async def stop(self):
        pass


class Mocap(threading.Thread):
    """The Vicon bridge: PoseStamped at 50 Hz while ``on``."""

    def __init__(self, peer, topic):
        super().__init__(daemon=True)
        self.pub = peer.publisher(topic, "geometry_msgs/msg/PoseStamped", reliable=False)
        self.kit, self.on, self.done = peer.kit, True, False

    def run(self):
        while not self.done:
            if self.on:
                self.pub.publish(m.pose_stamped_msg(self.kit, Pose2D(0.0, 0.0, 0.0), time.time_ns(), "map"))
            time.sleep(0.02)


@pytest.fixture
def system(request):
    cfg = load("go1")
    cfg = apply_overrides(cfg, {"runtime": {"checkpoints": False}, "perception": {"backend": "none"}})
    cfg = isolated(cfg, f"/s{zlib.crc32(request.node.nodeid.encode()):08x}")
    peer = Peer("safety_peer")
    vel = peer.listen(cfg.ros.cmd_vel_topic, "geometry_msgs/msg/Twist")
    actions = peer.listen(cfg.ros.action_topic, "std_msgs/msg/UInt8")
    estop = peer.publisher(cfg.ros.estop_topic, "std_msgs/msg/Bool")
    goal = peer.publisher(cfg.ros.goal_topic, "std_msgs/msg/String")
    mocap = Mocap(peer, cfg.ros.pose_topic)
    camera = Camera(cfg)
    holder = {}

    class Submit:
        def submit(self, raw, source=""):
            return holder["rt"].submit(raw, source)

    io = open_ros(cfg, Submit(), {"pose_type": "pose"})
    rt = Runtime(
        cfg, camera, io.sink, NullPerception(), pose_source=io.pose_source, estop=io.estop, events=io.events
    )
    holder["rt"] = rt
    result = {}
    thread = threading.Thread(target=lambda: result.setdefault("summary", asyncio.run(rt.run())), daemon=True)
    mocap.start()
    thread.start()
    assert connected(goal) and connected(io.sink._vel_pub) and connected(estop)
    goal.publish(m.string_msg(peer.kit, "chair"))
    s = dataclasses.make_dataclass(
        "S", ["cfg", "rt", "io", "peer", "vel", "actions", "estop", "mocap", "camera"]
    )
    yield s(cfg, rt, io, peer, vel, actions, estop, mocap, camera)
    if thread.is_alive():
        rt.request_stop("test over")
    thread.join(10)
    mocap.done = True
    mocap.join(2)
    io.close()
    peer.close()


def _moving(vel, since=0.0):
    return [t for t, msg in list(vel) if t > since and (msg.linear.x != 0.0 or msg.angular.z != 0.0)]


def _last_is_zero(vel):
    return bool(vel) and vel[-1][1].linear.x == 0.0 and vel[-1][1].angular.z == 0.0


def test_stale_pose_or_frame_zeroes_the_twist_and_holds_then_resumes(system):
    s = system
    assert wait_for(lambda: len(_moving(s.vel)) > 0, timeout=15), "the robot never moved"
    for stop, resume in (
        (lambda: setattr(s.mocap, "on", False), lambda: setattr(s.mocap, "on", True)),
        (lambda: setattr(s.camera, "paused", True), lambda: setattr(s.camera, "paused", False)),
    ):
        stop()
        t_stop = time.monotonic()
        # Zero velocity within the 0.5 s limit (plus safety ticks and delivery), then nothing moves.
        assert wait_for(lambda: s.rt._holding and _last_is_zero(s.vel), timeout=3)
        t_held = time.monotonic()
        assert t_held - t_stop < 0.5 + 0.5
        assert "no fresh" in s.rt._hold_reason
        time.sleep(1.0)
        assert _moving(s.vel, since=t_held + 0.05) == []
        resume()
        t_resume = time.monotonic()
        assert wait_for(lambda t=t_resume: len(_moving(s.vel, since=t)) > 0, timeout=10), "did not resume"
        assert not s.rt._holding


def test_estop_holds_the_robot_until_released(system):
    s = system
    assert wait_for(lambda: len(_moving(s.vel)) > 0, timeout=15)
    s.estop.publish(m.bool_msg(s.peer.kit, True))
    assert wait_for(lambda: s.rt._holding and _last_is_zero(s.vel), timeout=3)
    assert "e-stop" in s.rt._hold_reason
    t_held = time.monotonic()
    time.sleep(1.0)  # fresh frames and poses keep coming: still held
    assert _moving(s.vel, since=t_held + 0.05) == []
    s.estop.publish(m.bool_msg(s.peer.kit, False))
    t_rel = time.monotonic()
    assert wait_for(lambda: len(_moving(s.vel, since=t_rel)) > 0, timeout=10)


def test_shutdown_sends_stop_and_zero_twist_last(system):
    s = system
    assert wait_for(lambda: len(_moving(s.vel)) > 0, timeout=15)
    n_actions = len(s.actions)
    s.rt.request_stop("SIGTERM")
    assert wait_for(lambda: len(s.actions) > n_actions and s.actions[-1][1].data == 0, timeout=5)
    assert wait_for(lambda: _last_is_zero(s.vel), timeout=2)
    t = time.monotonic()
    time.sleep(0.5)
    assert _moving(s.vel, since=t) == []
    assert s.io.sink.closed
