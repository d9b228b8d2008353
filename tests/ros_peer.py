"""A second ROS 2 participant for the node tests: its own context, node and executor thread, so
every message crosses real DDS (Fast DDS over loopback/shared memory), never an in-process shortcut.

Importing this module pins discovery to this machine and picks a domain of the test run's own.
Topic names get a per-run prefix as well, so concurrent test runs on one machine cannot cross.
"""

from __future__ import annotations

import dataclasses
import os
import threading
import time
from collections.abc import Callable

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["ROS_LOCALHOST_ONLY"] = "1"
os.environ.setdefault("ROS_DOMAIN_ID", str(20 + os.getpid() % 70))
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")

import rclpy
from rclpy.executors import SingleThreadedExecutor

from edge.config.schema import EdgeConfig
from edge.ros.kit import RclpyKit
from edge.ros.node import TOPIC_KEYS, qos

PREFIX = f"/t{os.getpid()}"


def isolated(cfg: EdgeConfig, tag: str = "") -> EdgeConfig:
    """``cfg`` with every ROS topic under this run's prefix (and ``tag``) and a unique node name."""
    ros = cfg.ros
    topics = {k: f"{PREFIX}{tag}{getattr(ros, k)}" for k in TOPIC_KEYS}
    name = f"anygoal_edge_{os.getpid()}{tag.replace('/', '_')}"
    return dataclasses.replace(cfg, ros=dataclasses.replace(ros, node_name=name, **topics))


class Peer:
    def __init__(self, name: str = "peer"):
        self.kit = RclpyKit()
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(f"{name}_{os.getpid()}", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)
        self._thread.start()
        self.received: dict[str, list] = {}
        self._lock = threading.Lock()
        self._pubs: dict[str, object] = {}

    def listen(self, topic: str, msgtype: str, latched: bool = False, reliable: bool = True) -> list:
        """Messages on ``topic`` as (monotonic arrival time, message), appended as they come."""
        box: list = []
        self.received[topic] = box

        def cb(msg):
            with self._lock:
                box.append((time.monotonic(), msg))

        self.node.create_subscription(
            self.kit.cls(msgtype), topic, cb, qos(reliable=reliable, latched=latched)
        )
        return box

    def publisher(self, topic: str, msgtype: str, latched: bool = False, reliable: bool = True):
        pub = self.node.create_publisher(
            self.kit.cls(msgtype), topic, qos(reliable=reliable, latched=latched)
        )
        self._pubs[topic] = pub
        return pub

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=2)
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
        self._thread.join(timeout=2)


def wait_for(cond: Callable[[], bool], timeout: float = 10.0, period: float = 0.01) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(period)
    return bool(cond())


def connected(pub, timeout: float = 10.0) -> bool:
    """DDS discovery finished: the publisher sees at least one matching subscription."""
    return wait_for(lambda: pub.get_subscription_count() > 0, timeout)
