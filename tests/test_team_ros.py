"""Two robots' team links over real ROS 2 DDS (two rclpy contexts, each its own DDS participant) in
this test run's own domain and topic prefix: map deltas, claims, goal events and heartbeats."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

pytest.importorskip("rclpy", reason="the 'ros' extra (ROS 2 PyPI wheels)")

from helpers import level_cfg, shoot
from ros_peer import PREFIX  # importing it pins discovery to this machine and picks this run's domain
from test_tiles import ROOM

from edge.geometry.transforms import Pose2D
from edge.mapping.mapper import Mapper
from edge.ros.team_transport import RosTransport
from edge.team.link import TeamLink


def _cfg(robot: str):
    cfg = level_cfg()
    t = cfg.team
    topics = {
        k: f"{PREFIX}/team_test{getattr(t, k)}"
        for k in ("map_topic", "claims_topic", "goals_topic", "heartbeat_topic")
    }
    return dataclasses.replace(cfg, team=dataclasses.replace(t, enabled=True, robot_id=robot, **topics))


def _until(cond, timeout=15.0, step=None):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if step is not None:
            step()
        if cond():
            return True
        time.sleep(0.05)
    return False


def test_two_robots_exchange_deltas_claims_and_stops_over_dds():
    a = TeamLink(_cfg("robot0"), RosTransport(_cfg("robot0"), name=f"team_a{PREFIX[2:]}"))
    b = TeamLink(_cfg("robot1"), RosTransport(_cfg("robot1"), name=f"team_b{PREFIX[2:]}"))
    try:
        # Discovery: heartbeat until each has heard the other.
        def beat():
            a.heartbeat(-1, 0, force=True)
            b.heartbeat(-1, 0, force=True)
            a.poll()
            b.poll()

        assert _until(lambda: a.alive() == ["robot1"] and b.alive() == ["robot0"], step=beat)
        cfg = _cfg("robot0")
        m = Mapper(cfg)
        t = 0.0
        for p in (Pose2D(0.0, 0.0, 0.0), Pose2D(2.0, 1.0, 1.0), Pose2D(5.0, -2.0, -0.5)):
            depth, _ = shoot(cfg, ROOM, p)
            m.update(depth, p, 0.6)
            assert a.publish_map(m, t) > 0
            t += 0.5
        a.publish_claim(0, "ep/0", (33, -7), 0.75)
        a.publish_goal_event("stop", 0, "ep/0", (5.0, -2.0))
        rect = m.bounds

        def converged():
            if "robot0" not in b.peers:
                return False
            w, own = b.peers["robot0"].map.window(rect), m.window(rect)
            return np.array_equal(w.explored, own.explored) and b.peer_targets(0) == [(33, -7)]

        assert _until(converged, step=b.poll), (b.drops, b.received)
        w, own = b.peers["robot0"].map.window(rect), m.window(rect)
        assert np.abs(w.logodds - own.logodds).max() <= 0.0128
        assert np.allclose(w.var, own.var, rtol=2**-11)
        assert _until(lambda: any(e.event == "stop" for e in b.events), step=b.poll)
        assert b.drops == {}
    finally:
        a.close()
        b.close()
