"""The safety rules, as pure logic on an injected clock: hold (zero velocity) when frames or poses
stop arriving for longer than the staleness limit or the e-stop is engaged; resume when both flow
again and the e-stop is released.

Freshness is judged by *arrival* time on the runtime clock, and only a sample with a newer stamp
counts (a driver that repeats its last frame is not fresh data).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SafetyState:
    hold: bool
    reason: str = ""
    causes: tuple[str, ...] = ()  # "estop", "frame", "pose": what the hold is for


class SafetyMonitor:
    def __init__(self, staleness_s: float):
        self.staleness_s = staleness_s
        self._frame_at: float | None = None
        self._frame_stamp: float | None = None
        self._pose_at: float | None = None
        self._pose_stamp: float | None = None
        self._estop: str | None = None

    def frame(self, now: float, stamp: float) -> bool:
        """Record a frame arrival; False when its stamp is not newer (not fresh)."""
        if self._frame_stamp is not None and stamp <= self._frame_stamp:
            return False
        self._frame_at, self._frame_stamp = now, stamp
        return True

    def pose(self, now: float, stamp: float) -> bool:
        if self._pose_stamp is not None and stamp <= self._pose_stamp:
            return False
        self._pose_at, self._pose_stamp = now, stamp
        return True

    def estop(self, engaged: bool, reason: str = "") -> None:
        self._estop = (reason or "engaged") if engaged else None

    @property
    def estop_engaged(self) -> bool:
        return self._estop is not None

    def evaluate(self, now: float) -> SafetyState:
        why, causes = [], []
        if self._estop is not None:
            why.append(f"e-stop ({self._estop})")
            causes.append("estop")
        for what, at in (("frame", self._frame_at), ("pose", self._pose_at)):
            if at is None:
                why.append(f"no {what} yet")
            elif now - at > self.staleness_s:
                why.append(f"no fresh {what} for {now - at:.2f} s")
            else:
                continue
            causes.append(what)
        return SafetyState(bool(why), "; ".join(why), tuple(causes))
