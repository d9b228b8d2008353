"""``edge run`` as the robot runs it, in a process of its own: a librealsense recording played through
the SDK as the camera, poses and a goal from a second DDS participant, the actions read off the wire;
then SIGTERM ends it with a STOP and a zero twist."""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path

import pytest
import yaml

pytest.importorskip("rclpy", reason="the 'ros' extra (ROS 2 PyPI wheels)")
if importlib.util.find_spec("pyrealsense2") is None:  # not imported here: the recording is made elsewhere
    pytest.skip("the 'realsense' extra", allow_module_level=True)

from edge.config.loader import load, to_dict
from edge.geometry.transforms import Pose2D
from edge.ros import messages as m
from tests.ros_peer import Peer, isolated, wait_for

FPS = 15
SECONDS = 4


_RECORD = """
import sys, time
import numpy as np
import pyrealsense2 as rs
from tests.realsense_recording import StreamSpec, record
W, H, FPS, N = 424, 240, int(sys.argv[2]), int(sys.argv[3])
depth = np.full((H, W), 2500, np.uint16)
depth[:, 180:240] = 0  # a doorway: no return
rgb = np.full((H, W, 3), 90, np.uint8)
t0 = time.time() * 1000.0
spec = StreamSpec(W, H, 212.0, 212.0, 211.5, 119.5)
record(sys.argv[1], [depth] * N, [rgb] * N, spec, spec, fps=FPS, t0_ms=t0,
       domain=rs.timestamp_domain.global_time, pace_s=1 / FPS)
print(t0 / 1000.0)
"""


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A wall 2.5 m ahead with a doorway, SECONDS at 15 fps in real time (real-time playback paces
    itself by when frames were recorded), stamped in Unix time as a live D455 (global time) is.
    Recorded in a process of its own: librealsense finishes the file only when that process's
    recorder is gone, and a test process keeps SDK objects alive longer than it seems."""
    path = tmp_path_factory.mktemp("run") / "hall.db3"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parent.parent))
    out = subprocess.run(
        [sys.executable, "-c", _RECORD, str(path), str(FPS), str(FPS * SECONDS)],
        env=env, capture_output=True, text=True, timeout=120, check=True,
    )  # fmt: skip
    return path, float(out.stdout.split()[-1])


def test_edge_run_on_a_recording_over_ros_then_sigterm(tmp_path, recording):
    path, t0 = recording
    cfg = isolated(load("go1"), f"/r{zlib.crc32(str(tmp_path).encode()):08x}")
    over = to_dict(cfg)
    over["perception"]["backend"] = "none"
    over["runtime"]["checkpoints"] = False
    over["runtime"]["startup_timeout_s"] = 30.0
    over["runtime"]["pose_buffer_s"] = 120.0  # the poses cover the recording's past stamps
    (tmp_path / "robot.yaml").write_text(yaml.safe_dump(over))
    peer = Peer("edge_run_peer")
    actions = peer.listen(cfg.ros.action_topic, "std_msgs/msg/UInt8")
    vel = peer.listen(cfg.ros.cmd_vel_topic, "geometry_msgs/msg/Twist")
    grid = peer.listen(cfg.ros.map_topic, "nav_msgs/msg/OccupancyGrid", latched=True)
    goal = peer.publisher(cfg.ros.goal_topic, "std_msgs/msg/String")
    pose_pub = peer.publisher(cfg.ros.pose_topic, "geometry_msgs/msg/PoseStamped", reliable=False)
    stop = threading.Event()

    def mocap():
        """The Vicon bridge, on the recording's clock: once the node listens, the span of the
        recorded frames (a pose every 20 ms of stamp, sent in a quick sweep), then onwards at 50 Hz
        in real time, so that every frame has a pose and poses stay fresh."""
        wait_for(lambda: pose_pub.get_subscription_count() > 0 or stop.is_set(), timeout=60)
        t = t0 - 1.0
        while not stop.is_set():
            pose_pub.publish(m.pose_stamped_msg(peer.kit, Pose2D(0.0, 0.0, 0.0), round(t * 1e9), "map"))
            t += 0.02
            time.sleep(0.002 if t < t0 + SECONDS + 1 else 0.02)

    threading.Thread(target=mocap, daemon=True).start()
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parent.parent))
    log = (tmp_path / "edge_run.log").open("w")  # a file, not a pipe nobody reads while it runs
    proc = subprocess.Popen(
        [sys.executable, "-m", "edge", "run", "--source", "playback", "--recording", str(path),
         "--profile", str(tmp_path / "robot.yaml"), "--no-checkpoint", "--log-level", "INFO"],
        env=env, stdout=log, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        assert wait_for(lambda: goal.get_subscription_count() > 0, timeout=30), "the node never came up"

        # The node subscribes before the runtime runs and refuses a goal until it does (it says so
        # in the log): send the goal every second until the robot moves. Sent again once taken, the same
        # goal only restarts.
        deadline = time.monotonic() + 40

        def moved_yet() -> bool:
            return any(a.data != 0 for _, a in list(actions))

        moved = False
        while not moved and time.monotonic() < deadline:
            goal.publish(m.string_msg(peer.kit, "chair"))
            moved = wait_for(moved_yet, timeout=1.0)

        if not moved:
            proc.send_signal(signal.SIGTERM)
            proc.wait(30)
            pytest.fail(f"no discrete action from edge run:\n{(tmp_path / 'edge_run.log').read_text()}")
        assert wait_for(lambda: any(msg.linear.x or msg.angular.z for _, msg in list(vel)), timeout=5)
        assert wait_for(lambda: bool(grid), timeout=10)
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)
    finally:
        stop.set()
        if proc.poll() is None:
            proc.kill()
        peer.close()
        log.close()
    out = (tmp_path / "edge_run.log").read_text()
    assert proc.returncode == 0, out
    assert "stopping: SIGTERM" in out
    assert "Traceback" not in out
    assert actions[-1][1].data == 0  # STOP last
    last = vel[-1][1]
    assert (last.linear.x, last.angular.z) == (0.0, 0.0)
    g = m.occupancy_from_msg(grid[-1][1])
    # The explored bounding box (the map has no fixed window): the wall and the floor were mapped.
    assert 0 < g.width * g.height < 240 * 240 and (g.data >= 0).sum() > 100
