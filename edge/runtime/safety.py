"""The safety rules, as pure logic on an injected clock: hold (zero velocity) when frames or poses
stop arriving for longer than the staleness limit or the e-stop is engaged; resume when both flow
again and the e-stop is released.

Freshness is judged by *arrival* time on the runtime clock, and only a sample with a newer stamp
counts (a driver that repeats its last frame is not fresh data).

With an e-stop heartbeat (``ros.estop_heartbeat_s`` > 0, for e-stop sources that publish
periodically, as radio and joystick bridges do) a silent e-stop holds the robot as if engaged:
a dead bridge must not leave the robot deaf to its e-stop.

Thread-safe: the runtime records arrivals on its loop, and the actuation path (the ROS sink's own
timer, in the executor thread) evaluates it between decisions, so a hold never waits for the loop.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass

from edge.runtime.interfaces import SafetyEvent

log = logging.getLogger("edge.runtime")


@dataclass(frozen=True)
class SafetyState:
    hold: bool
    reason: str = ""
    causes: tuple[str, ...] = ()  # "estop", "frame", "pose": what the hold is for


class SafetyMonitor:
    def __init__(self, staleness_s: float, estop_heartbeat_s: float = 0.0):
        self.staleness_s = staleness_s
        self.estop_heartbeat_s = estop_heartbeat_s
        self._lock = threading.Lock()
        self._estop_heard_at: float | None = None
        self._frame_at: float | None = None
        self._frame_stamp: float | None = None
        self._pose_at: float | None = None
        self._pose_stamp: float | None = None
        self._estop: str | None = None

    def frame(self, now: float, stamp: float) -> bool:
        """Record a frame arrival; False when its stamp is not newer (not fresh)."""
        with self._lock:
            if self._frame_stamp is not None and stamp <= self._frame_stamp:
                return False
            self._frame_at, self._frame_stamp = now, stamp
            return True

    def pose(self, now: float, stamp: float) -> bool:
        with self._lock:
            if self._pose_stamp is not None and stamp <= self._pose_stamp:
                return False
            self._pose_at, self._pose_stamp = now, stamp
            return True

    def estop(self, engaged: bool, reason: str = "") -> None:
        with self._lock:
            self._estop = (reason or "engaged") if engaged else None

    def estop_heard(self, now: float) -> None:
        """An e-stop message arrived (engaged or not): the heartbeat is alive."""
        with self._lock:
            self._estop_heard_at = now

    @property
    def estop_engaged(self) -> bool:
        return self._estop is not None

    def evaluate(self, now: float) -> SafetyState:
        with self._lock:
            return self._evaluate(now)

    def _evaluate(self, now: float) -> SafetyState:
        why, causes = [], []
        if self._estop is not None:
            why.append(f"e-stop ({self._estop})")
            causes.append("estop")
        beat, heard = self.estop_heartbeat_s, self._estop_heard_at
        if beat > 0 and (heard is None or now - heard > beat):
            silent = "no e-stop message " + ("yet" if heard is None else f"for {now - heard:.2f} s")
            why.append(f"{silent} (ros.estop_heartbeat_s {beat:g})")
            causes.append("estop_heartbeat")
        for what, at in (("frame", self._frame_at), ("pose", self._pose_at)):
            if at is None:
                why.append(f"no {what} yet")
            elif now - at > self.staleness_s:
                why.append(f"no fresh {what} for {now - at:.2f} s")
            else:
                continue
            causes.append(what)
        return SafetyState(bool(why), "; ".join(why), tuple(causes))


class Holds:
    """Whether the runtime holds the robot, why, and how often. Each evaluation may begin a hold,
    change its causes or end it; the sink hears a zero-velocity hold at each beginning and change,
    and each change is reported (``emit(SafetyEvent)``: recorded, so a replay can follow it)."""

    def __init__(self, sink, emit: Callable[[SafetyEvent], None], clock):
        self.sink, self.emit, self.clock = sink, emit, clock
        self.holding = False
        self.reason = ""
        self.causes: tuple[str, ...] = ()
        self.count = 0

    def apply(self, state: SafetyState) -> bool:
        """Act on one evaluation; True while held."""
        was = self.holding, self.causes
        if state.hold:
            if not self.holding:
                self.count += 1
                log.warning("holding (zero velocity): %s", state.reason)
            if not self.holding or state.causes != self.causes:
                self.sink.hold(state.reason)
            self.holding, self.reason, self.causes = True, state.reason, state.causes
        elif self.holding:
            log.info("resuming: fresh frames and poses again (was: %s)", self.reason)
            self.holding = False
        if (self.holding, self.causes) != was:  # a hold began, changed its causes or ended
            kind = "hold" if self.holding else "resume"
            self.emit(SafetyEvent(kind, state.reason, state.causes, stamp=self.clock.now()))
        return self.holding
