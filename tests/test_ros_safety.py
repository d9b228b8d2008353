"""The safety behaviours end to end through real ROS 2 messages: the runtime's pipeline with the
node's sink, pose source and e-stop, and a second DDS participant playing the motion-capture
bridge, the operator and the robot's base controller.

Clock: the runtime runs on the wall clock (as on the robot); the 0.5 s staleness limit is judged
on arrival times, and the assertions leave a margin of several safety ticks.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
import threading
import time
import zlib

import numpy as np
import pytest

pytest.importorskip("rclpy", reason="the 'ros' extra (ROS 2 PyPI wheels)")

from edge.config.loader import apply_overrides, load
from edge.decision.actions import Action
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
        self.last = 0.0  # when the last frame was handed over

    async def start(self):
        pass

    async def frames(self):
        seq = 0
        while True:
            await asyncio.sleep(1 / 15)
            if not self.paused:
                self.last = time.monotonic()
                yield CameraFrame(None, self.depth, time.time(), self.intr, seq)
                seq += 1

    async def stop(self):
        pass


class Mocap(threading.Thread):
    """The Vicon bridge: PoseStamped at 50 Hz while ``on``; ``last`` is when the last one went out."""

    def __init__(self, peer, topic):
        super().__init__(daemon=True)
        self.pub = peer.publisher(topic, "geometry_msgs/msg/PoseStamped", reliable=False)
        self.kit, self.on, self.done = peer.kit, True, False
        self.last = 0.0

    def run(self):
        while not self.done:
            if self.on:
                self.pub.publish(m.pose_stamped_msg(self.kit, Pose2D(0.0, 0.0, 0.0), time.time_ns(), "map"))
                self.last = time.monotonic()
            time.sleep(0.02)


@pytest.fixture
def system(request):
    """The runtime and its peer, running; the peer sends the goal ``chair`` unless the test
    parametrizes the fixture (indirect) with another goal, or None for no goal."""
    param = getattr(request, "param", "chair")
    param = param if isinstance(param, dict) else {"goal": param}
    first_goal = param.get("goal", "chair")
    cfg = load("go1")
    over = {"runtime": {"checkpoints": False}, "perception": {"backend": "none"}}
    for section, values in param.get("overrides", {}).items():
        over[section] = {**over.get(section, {}), **values}
    cfg = apply_overrides(cfg, over)
    cfg = isolated(cfg, f"/s{zlib.crc32(request.node.nodeid.encode()):08x}")
    peer = Peer("safety_peer")
    vel = peer.listen(cfg.ros.cmd_vel_topic, "geometry_msgs/msg/Twist")
    actions = peer.listen(cfg.ros.action_topic, "std_msgs/msg/UInt8")
    estop = peer.publisher(cfg.ros.estop_topic, "std_msgs/msg/Bool")
    goal = peer.publisher(cfg.ros.goal_topic, "std_msgs/msg/String")
    goal_events = peer.listen(cfg.ros.goal_events_topic, "std_msgs/msg/String", latched=True)
    traces = peer.listen(cfg.ros.trace_topic, "std_msgs/msg/String")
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
    assert connected(io.events[0]._trace_pub) and connected(io.sink._action_pub)
    if first_goal is not None:
        goal.publish(m.string_msg(peer.kit, first_goal))
    fields = ["cfg", "rt", "io", "peer", "vel", "actions", "estop", "mocap", "camera", "goal", "goal_events"]
    s = dataclasses.make_dataclass("S", [*fields, "traces"])
    yield s(cfg, rt, io, peer, vel, actions, estop, mocap, camera, goal, goal_events, traces)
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
        assert wait_for(lambda: s.rt.holds.holding and _last_is_zero(s.vel), timeout=3)
        t_held = time.monotonic()
        assert t_held - t_stop < 0.5 + 0.5
        assert "no fresh" in s.rt.holds.reason
        time.sleep(1.0)
        assert _moving(s.vel, since=t_held + 0.05) == []
        resume()
        t_resume = time.monotonic()
        assert wait_for(lambda t=t_resume: len(_moving(s.vel, since=t)) > 0, timeout=10), "did not resume"
        assert not s.rt.holds.holding


def test_estop_holds_the_robot_until_released(system):
    s = system
    assert wait_for(lambda: len(_moving(s.vel)) > 0, timeout=15)
    s.estop.publish(m.bool_msg(s.peer.kit, True))
    assert wait_for(lambda: s.rt.holds.holding and _last_is_zero(s.vel), timeout=3)
    assert "e-stop" in s.rt.holds.reason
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


def _json(box):
    return [json.loads(msg.data) for _, msg in list(box)]


@pytest.mark.parametrize("system", [None], indirect=True, ids=["no-first-goal"])
def test_per_goal_caps_end_each_goal_through_ros_and_the_next_starts(system):
    """A step cap (3 actions) and then a wall-time cap (1.5 s), both from the goal messages: each
    goal's discrete actions end at its cap, its last decision is a budget-exhausted hold (no STOP:
    the robot did not claim success), goal_events says so, the next goal starts, and with no goal
    left the twist stays at zero."""
    s = system
    s.goal.publish(m.string_msg(s.peer.kit, json.dumps({"object": "chair", "id": "g1", "max_steps": 3})))
    s.goal.publish(m.string_msg(s.peer.kit, json.dumps({"object": "sofa", "id": "g2", "max_wall_s": 1.5})))

    def finished():
        return [(e["goal"]["id"], e["reason"]) for e in _json(s.goal_events) if e["kind"] == "finished"]

    assert wait_for(lambda: len(finished()) == 2, timeout=20), _json(s.goal_events)
    assert finished() == [("g1", "budget_exhausted:step_budget"), ("g2", "budget_exhausted:wall_clock")]
    kinds = [(e["kind"], e["goal"]["id"]) for e in _json(s.goal_events)]
    assert kinds.index(("started", "g2")) > kinds.index(("finished", "g1"))
    assert [e["goal"]["max_steps"] for e in _json(s.goal_events) if e["kind"] == "started"] == [3, None]

    # The decision traces (one per command, with its goal): g1 has exactly 3 actions, then the hold.
    assert wait_for(lambda: sum(t["action"] is None for t in _json(s.traces)) == 2, timeout=5)
    traces = _json(s.traces)
    g1 = [t for t in traces if t["goal_id"] == "g1"]
    g2 = [t for t in traces if t["goal_id"] == "g2"]
    assert [t["action"] is not None for t in g1] == [True, True, True, False]
    assert g1[-1]["status"] == "budget_exhausted:step_budget"
    assert g2[-1]["action"] is None and g2[-1]["status"] == "budget_exhausted:wall_clock"
    assert all(t["action"] not in (None, "STOP") for t in g2[:-1]) and len(g2) >= 2
    # The wall cap never ends a goal early (frame stamps, wall clock); at 2 Hz 1.5 s allows <= 4 actions.
    assert (g2[-1]["stamp_ns"] - g2[0]["stamp_ns"]) / 1e9 >= 1.5
    assert len(g2) - 1 <= 1.5 * s.cfg.map.update_hz + 1

    # On /cmd/discrete_action: exactly the capped goals' actions, nothing more (no STOP at a cap).
    moves = [Action[t["action"]].value for t in g1[:-1] + g2[:-1]]
    assert wait_for(lambda: len(s.actions) >= len(moves), timeout=3)
    time.sleep(1.0)  # no goal is left: nothing else may be sent
    assert [msg.data for _, msg in list(s.actions)] == moves
    assert _last_is_zero(s.vel) and s.io.sink.held == "budget_exhausted:wall_clock"
    t = time.monotonic()
    time.sleep(0.5)
    assert _moving(s.vel, since=t) == []
    assert not s.rt.holds.holding  # a cap is not a safety hold: the runtime just has no goal


# --- issue 22: an e-stop from any publisher QoS, its heartbeat, holds on a timer of their own ---------


@pytest.mark.parametrize("reliable", [False, True], ids=["best_effort", "reliable"])
def test_estop_from_a_best_effort_or_a_reliable_publisher_engages_and_releases(system, reliable, caplog):
    s = system
    caplog.set_level(logging.INFO, logger="edge.ros")
    pub = s.peer.publisher(s.cfg.ros.estop_topic, "std_msgs/msg/Bool", reliable=reliable)
    assert connected(pub), "the e-stop subscription did not match the publisher's QoS"
    assert wait_for(lambda: len(_moving(s.vel)) > 0, timeout=15)
    for _ in range(3):  # engaged: held, whatever the publisher's reliability
        pub.publish(m.bool_msg(s.peer.kit, True))
        time.sleep(0.05)
    assert wait_for(lambda: s.rt.holds.holding and _last_is_zero(s.vel), timeout=3)
    assert "e-stop (" in s.rt.holds.reason
    t_held = time.monotonic()
    time.sleep(0.8)
    assert _moving(s.vel, since=t_held + 0.05) == []
    pub.publish(m.bool_msg(s.peer.kit, False))
    t_rel = time.monotonic()
    assert wait_for(lambda: len(_moving(s.vel, since=t_rel)) > 0, timeout=10), "did not resume"
    rel = "reliable" if reliable else "best_effort"
    assert wait_for(lambda: any(f"({rel}, volatile)" in p for p in s.io.estop.publishers or ()), timeout=3)
    assert any("publisher(s) matched" in r.getMessage() for r in caplog.records)


@pytest.mark.parametrize(
    "system", [{"overrides": {"ros": {"estop_heartbeat_s": 0.5}}}], indirect=True, ids=["heartbeat"]
)
def test_a_silent_estop_publisher_holds_within_the_heartbeat(system):
    s = system
    pub = s.peer.publisher(s.cfg.ros.estop_topic, "std_msgs/msg/Bool", reliable=False)
    assert connected(pub)
    time.sleep(1.0)
    assert s.rt.holds.holding and "no e-stop message yet" in s.rt.holds.reason  # before the first message
    assert _moving(s.vel) == []
    beating = {"on": True, "last": 0.0}

    def beat():
        while beating["on"]:
            pub.publish(m.bool_msg(s.peer.kit, False))
            beating["last"] = time.monotonic()
            time.sleep(0.1)

    thread = threading.Thread(target=beat, daemon=True)
    thread.start()
    assert wait_for(lambda: len(_moving(s.vel)) > 0, timeout=15), "a live heartbeat must let it move"
    beating["on"] = False  # the bridge dies mid-motion
    thread.join(1)
    silent_at = beating["last"]
    assert wait_for(lambda: s.rt.holds.holding, timeout=3)
    # Held within the heartbeat and one safety tick (0.1 s) of the last e-stop message: every twist
    # after that is zero. (Not "after the first zero twist": the motion itself sends zero twists
    # between actions, and a move may follow one before the hold; that flaked once on CI.)
    deadline = silent_at + 0.5 + 0.1
    time.sleep(max(0.0, deadline + 1.0 - time.monotonic()))  # a second of holding to look at
    vel = list(s.vel)
    late = _moving(vel, since=deadline)
    assert late == [], f"moved {late[0] - silent_at:.3f} s after the last e-stop message"
    zeros = [t for t, msg in vel if silent_at < t <= deadline and msg.linear.x == msg.angular.z == 0.0]
    assert zeros, "the hold's zero twist must go out within the heartbeat and one tick"
    assert "no e-stop message for" in s.rt.holds.reason and "estop_heartbeat_s 0.5" in s.rt.holds.reason


@pytest.mark.parametrize(
    "system",
    [{"overrides": {"actuation": {"linear_speed_mps": 0.2, "angular_speed_dps": 24.0}}}],
    indirect=True,
    ids=["moving"],
)
def test_staleness_zeroes_the_twist_on_its_own_timer_at_any_phase_of_the_decision_cycle(system):
    """20 cuts (poses and frames in turn) at random phases after a decision: the twist is zero
    within runtime.staleness_s + 50 ms of the last datum. Each action lasts 1.25 s here (longer
    than the period and the staleness limit), so only a hold can have stopped the robot."""
    s = system
    rng = np.random.default_rng(22)
    assert wait_for(lambda: len(_moving(s.vel)) > 0, timeout=15), "the robot never moved"
    latencies, cut_moving = [], 0
    for trial in range(20):
        n = len(s.traces)
        assert wait_for(lambda n=n: len(s.traces) > n, timeout=10), "no decision"
        time.sleep(rng.uniform(0.0, 1.0 / s.cfg.map.update_hz))
        src = s.mocap if trial % 2 == 0 else s.camera
        if src is s.mocap:
            s.mocap.on = False
        else:
            s.camera.paused = True
        time.sleep(0.03)
        last = src.last
        assert wait_for(lambda: s.rt.holds.holding, timeout=3)
        time.sleep(0.15)
        after = [(t, msg) for t, msg in list(s.vel) if t > last]
        moving = [t for t, msg in after if msg.linear.x != 0.0 or msg.angular.z != 0.0]
        if moving:
            cut_moving += 1
            stop = next(t for t, msg in after if t > moving[-1])  # the first zero after the motion
            latencies.append(stop - last)
        if src is s.mocap:
            s.mocap.on = True
        else:
            s.camera.paused = False
        assert wait_for(lambda: not s.rt.holds.holding, timeout=5)
    assert cut_moving >= 10, f"only {cut_moving} of 20 cuts came while the robot moved"
    assert max(latencies) <= s.cfg.runtime.staleness_s + 0.05, sorted(latencies)
    assert s.io.sink.guard_halts >= 1
