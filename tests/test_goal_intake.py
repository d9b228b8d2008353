"""Every goal is heard or refused out loud (issue 22, point 4): goals that arrive before the runtime
runs are queued in order, a full queue and malformed image messages are 'rejected' events with the
reason, a latched publisher's goal reaches a node that starts after it (once), and goal text is
bounded and never logged with control or bidi characters."""

from __future__ import annotations

import logging
import time
import zlib

import numpy as np
import pytest

from edge.config.loader import apply_overrides, load
from edge.runtime.app import _Submitter
from edge.runtime.clock import ManualClock
from edge.runtime.goals import GoalManager
from edge.runtime.interfaces import GoalError, RuntimeEvents, parse_goal, printable
from edge.runtime.perception import NullPerception
from edge.runtime.pipeline import Runtime


class Events(RuntimeEvents):
    def __init__(self):
        self.goals = []

    def on_goal(self, event):
        self.goals.append(event)


class NoFrames:
    name = "none"

    async def start(self):
        pass

    async def frames(self):
        return
        yield

    async def stop(self):
        pass


class Sink:
    def send(self, command):
        pass

    def hold(self, reason):
        pass

    def close(self):
        pass


def _runtime(cfg, events):
    return Runtime(cfg, NoFrames(), Sink(), NullPerception(), events=[events], clock=ManualClock(0.0))


def _kinds(events):
    return [(e.kind, e.request.name if e.request else e.reason) for e in events.goals]


def test_goals_before_the_runtime_exists_are_queued_in_order_and_overflow_is_rejected():
    cfg = apply_overrides(load("go1"), {"runtime": {"goal_queue": 2}})
    sub = _Submitter(cfg)
    for name in ("chair", "sofa", "bed", "sink"):
        assert sub.submit(name, "ros:/goal").name == name  # checked and queued, nothing refused
    with pytest.raises(GoalError, match="unknown goal key"):
        sub.submit('{"object": "mug", "colour": "red"}', "ros:/goal")  # refused at once
    sub.reject("image goal message: image 0x0 rgb8: bad", "ros:/goal_image")
    events = Events()
    rt = _runtime(cfg, events)
    sub.attach(rt)
    # chair starts, sofa and bed wait (goal_queue 2), sink finds the queue full: rejected, with why.
    assert _kinds(events) == [
        ("accepted", "chair"),
        ("started", "chair"),
        ("accepted", "sofa"),
        ("accepted", "bed"),
        ("rejected", "goal queue is full (2 waiting)"),
        (
            "rejected",
            "unknown goal key(s) colour; allowed: description, id, image, max_steps, max_wall_s, "
            "name, object, preempt",
        ),
        ("rejected", "image goal message: image 0x0 rgb8: bad"),
    ]
    with pytest.raises(GoalError, match="goal queue is full"):
        sub.submit("lamp")  # attached: the runtime's own queue answers at once


def test_a_goal_name_over_the_limit_is_rejected_without_echoing_it():
    huge = "x" * (1 << 20)
    with pytest.raises(GoalError) as err:
        parse_goal({"object": huge}, "ros:/goal", max_text_chars=500)
    assert err.value.reason == "goal 'object' is 1048576 characters, over goals.max_text_chars (500)"
    with pytest.raises(GoalError, match="over the limit for a goal") as err:
        parse_goal(huge, "ros:/goal")  # raw text: refused before it is parsed
    assert len(str(err.value)) < 200
    long = "a red chair " * 50  # 600 characters
    with pytest.raises(
        GoalError, match=r"'description' is 600 characters, over goals.max_text_chars \(500\)"
    ):
        parse_goal({"description": long})
    assert parse_goal({"description": long}, max_text_chars=1000).text == long.strip()


def test_control_and_bidi_characters_never_reach_the_log(caplog):
    assert printable("ch\x1b[2Jair\u202egnp.exe\u2066x\x00") == "ch[2Jairgnp.exex"
    events = Events()
    cfg = load("go1")
    gm = GoalManager(cfg, events.on_goal, ManualClock(0.0))
    caplog.set_level(logging.INFO, logger="edge.runtime")
    req = gm.submit("evil\u202e\x07chair", "ros:/goal")
    assert req.name == "evil\u202e\x07chair"  # the goal itself is what was sent
    with pytest.raises(GoalError):
        gm.submit('{"object": "a\u202eb", "colour": 1}', "ros:/goal")
    text = "\n".join(r.getMessage() for r in caplog.records)
    assert "goal accepted: object: evilchair" in text
    assert not any(c in text for c in "\u202e\x07")
    assert "\u202e" not in events.goals[-1].raw and events.goals[-1].kind == "rejected"


# --- through real DDS -------------------------------------------------------------------------------


@pytest.fixture
def ros_parts(request):
    pytest.importorskip("rclpy", reason="the 'ros' extra (ROS 2 PyPI wheels)")
    from tests.ros_peer import Peer, isolated

    cfg = isolated(load("go1"), f"/g{zlib.crc32(request.node.nodeid.encode()):08x}")
    peer = Peer("goal_peer")
    opened = []
    yield cfg, peer, opened
    for io in opened:
        io.sink.close()
        io.close()
    peer.close()


def test_a_latched_goal_reaches_a_node_started_after_it_once_and_bad_images_are_rejected(ros_parts):
    from edge.ros import messages as m
    from edge.ros.node import open_ros
    from tests.ros_peer import connected, wait_for

    cfg, peer, opened = ros_parts
    latched = peer.publisher(cfg.ros.goal_topic, "std_msgs/msg/String", latched=True)
    latched.publish(m.string_msg(peer.kit, "chair"))  # before the robot's node exists
    sub = _Submitter(cfg)
    io = open_ros(cfg, sub, {})
    opened.append(io)
    volatile = peer.publisher(cfg.ros.goal_topic, "std_msgs/msg/String")
    img = peer.publisher(cfg.ros.goal_image_topic, "sensor_msgs/msg/Image")
    assert connected(volatile) and connected(img)
    node = io.sink.ros.node  # both ends matched (a volatile reader misses what came before it matched)
    assert wait_for(lambda: node.count_publishers(cfg.ros.goal_image_topic) == 1, timeout=10)
    assert wait_for(lambda: node.count_publishers(cfg.ros.goal_topic) == 2, timeout=10)
    assert wait_for(lambda: len(sub._early) >= 1, timeout=10)
    latched.publish(m.string_msg(peer.kit, "sofa"))  # live, matched by both readers: taken once
    volatile.publish(m.string_msg(peer.kit, "bed"))
    good = np.zeros((32, 32, 3), np.uint8)
    bad_encoding = m.image_msg(peer.kit, good, 1, "mug", "rgb8")
    bad_encoding.encoding = "yuv422"
    short = m.image_msg(peer.kit, good, 2, "mug", "rgb8")
    short.data = bytes(short.data)[:100]
    empty = m.image_msg(peer.kit, good, 3, "mug", "rgb8")
    empty.height = empty.width = 0
    for msg in (bad_encoding, short, empty):  # spaced: the image reader keeps only 2 unread messages
        img.publish(msg)
        time.sleep(0.2)
    assert wait_for(lambda: len(sub._early) == 6, timeout=10), [
        (k, getattr(w, "name", w)) for k, w, _ in sub._early
    ]
    events = Events()
    sub.attach(_runtime(cfg, events))
    got = _kinds(events)
    assert [g for g in got if g[0] == "accepted"] == [
        ("accepted", "chair"),
        ("accepted", "sofa"),
        ("accepted", "bed"),
    ]
    reasons = [why for kind, why in got if kind == "rejected"]
    assert len(reasons) == 3 and all(r.startswith("image goal message: ") for r in reasons)
    assert "'yuv422' is not supported" in reasons[0]
    assert "data bytes do not fit" in reasons[1] and "image 0x0" in reasons[2]
