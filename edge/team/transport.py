"""How team messages travel: a ``Transport`` sends bytes on one of four channels and hands back what
arrived. ``RosTransport`` (edge/ros/team_transport.py) is the real one; ``MemoryBus`` connects links in
one process for tests, with a fault injector that drops a share of the messages of chosen channels.
"""

from __future__ import annotations

import random
import threading
from collections import deque
from typing import Protocol

CHANNELS = ("map", "claims", "goals", "heartbeat")


class Transport(Protocol):
    def send(self, channel: str, data: bytes) -> None: ...

    def poll(self) -> list[tuple[str, bytes]]:
        """Every (channel, bytes) received since the last poll, oldest first (thread-safe)."""
        ...

    def close(self) -> None: ...


class Inbox:
    """A bounded thread-safe queue of received messages (the oldest are dropped when full)."""

    def __init__(self, maxlen: int = 4096):
        self._q: deque[tuple[str, bytes]] = deque(maxlen=maxlen)
        self._lock = threading.Lock()
        self.overflowed = 0

    def put(self, channel: str, data: bytes) -> None:
        with self._lock:
            if len(self._q) == self._q.maxlen:
                self.overflowed += 1
            self._q.append((channel, data))

    def drain(self) -> list[tuple[str, bytes]]:
        with self._lock:
            out = list(self._q)
            self._q.clear()
        return out


class FaultInjector:
    """Drops each message of ``channels`` with probability ``drop`` (seeded, so tests repeat)."""

    def __init__(self, drop: float = 0.0, channels: tuple[str, ...] = ("map",), seed: int = 0):
        if not 0.0 <= drop <= 1.0:
            raise ValueError(f"drop share must be in [0, 1], got {drop}")
        self.drop, self.channels = drop, channels
        self._rng = random.Random(seed)
        self.dropped = 0

    def passes(self, channel: str) -> bool:
        if channel in self.channels and self._rng.random() < self.drop:
            self.dropped += 1
            return False
        return True


class MemoryBus:
    """Every endpoint receives what every other endpoint sends (as on a shared DDS topic)."""

    def __init__(self, faults: FaultInjector | None = None):
        self.faults = faults or FaultInjector()
        self._ends: list[MemoryEndpoint] = []
        self.sent_bytes: dict[str, int] = {c: 0 for c in CHANNELS}

    def endpoint(self) -> MemoryEndpoint:
        end = MemoryEndpoint(self)
        self._ends.append(end)
        return end

    def _deliver(self, sender: MemoryEndpoint, channel: str, data: bytes) -> None:
        self.sent_bytes[channel] += len(data)
        for end in self._ends:
            if end is not sender and end.open and self.faults.passes(channel):
                end.inbox.put(channel, data)


class MemoryEndpoint:
    def __init__(self, bus: MemoryBus):
        self.bus = bus
        self.inbox = Inbox()
        self.open = True

    def send(self, channel: str, data: bytes) -> None:
        if channel not in CHANNELS:
            raise ValueError(f"unknown channel {channel!r}")
        if self.open:
            self.bus._deliver(self, channel, bytes(data))

    def inject(self, channel: str, data: bytes) -> None:
        """A message from outside the team (tests of untrusted input)."""
        self.inbox.put(channel, data)

    def poll(self) -> list[tuple[str, bytes]]:
        return self.inbox.drain()

    def close(self) -> None:
        self.open = False
