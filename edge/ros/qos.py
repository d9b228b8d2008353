"""The QoS the node reads and writes with, and reading one topic through two readers of
different QoS so that every publisher matches one of them, each message taken once."""

from __future__ import annotations

import collections
import threading


def qos(reliable: bool = True, latched: bool = False, depth: int = 10):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


class Deliveries:
    """One topic read through two subscriptions of different QoS (a reader of each kind, so every
    publisher matches one and the reliable ones keep their delivery guarantee): each message is
    taken once, by publisher, source time and sequence number. ``latest_only``: a message older
    than one already taken from the same publisher is dropped too (a state topic: the newest wins)."""

    def __init__(self, latest_only: bool):
        self.latest_only = latest_only
        self._seen: collections.deque = collections.deque(maxlen=256)
        self._newest: dict[bytes, int] = {}
        self._lock = threading.Lock()

    def first(self, info) -> bool:
        gid, stamp = info.get("publisher_gid") or {}, info.get("source_timestamp")
        seq = info.get("publication_sequence_number")
        if not stamp or seq is None:  # a middleware that does not say: every delivery counts
            return True
        writer = bytes(gid.get("data", b""))
        key = (writer, stamp, seq)
        with self._lock:
            if key in self._seen or (self.latest_only and seq <= self._newest.get(writer, -1)):
                return False
            self._seen.append(key)
            self._newest[writer] = max(seq, self._newest.get(writer, -1))
            return True


def subscribe_twice(ros, msgtype: str, topic: str, callback, depth: int = 10, latched=None) -> None:
    """``callback(msg, info)`` from a reliable and a best-effort reader (``latched``: from a
    reliable transient-local and a reliable volatile reader instead)."""
    kinds = [qos(True, True, depth), qos(True, False, depth)] if latched else [qos(True), qos(False)]
    for profile in kinds:
        ros.node.create_subscription(ros.kit.cls(msgtype), topic, callback, profile)
