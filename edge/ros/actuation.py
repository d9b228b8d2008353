"""A discrete action as a timed twist profile, and the executor that plays it (pure, clock-injected).

FORWARD is ``linear_speed_mps`` for ``forward_m / linear_speed_mps`` seconds, a turn is
``±angular_speed_dps`` for ``turn_deg / angular_speed_dps`` seconds (positive z = left, REP-103),
STOP is zero. A constant rate makes the commanded distance exactly the action's length, which is
what the map and the planner assume an action does. Base controllers (``unitree_ros``) drop a
command that is not repeated, so the executor is polled at ``publish_hz`` and returns the twist
to send now; when the action ends, or is halted, it returns zero ``zero_repeats`` times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from edge.config.schema import ActuationConfig, NavConfig
from edge.decision.actions import Action


@dataclass(frozen=True)
class TwistSegment:
    linear_x: float  # m/s
    angular_z: float  # rad/s, positive turns left
    duration_s: float

    @property
    def distance_m(self) -> float:
        return self.linear_x * self.duration_s

    @property
    def angle_rad(self) -> float:
        return self.angular_z * self.duration_s


ZERO = TwistSegment(0.0, 0.0, 0.0)


def twist_profile(action: Action, nav: NavConfig, act: ActuationConfig) -> TwistSegment:
    if action == Action.FORWARD:
        return TwistSegment(act.linear_speed_mps, 0.0, nav.forward_m / act.linear_speed_mps)
    if action in (Action.TURN_LEFT, Action.TURN_RIGHT):
        w = math.radians(act.angular_speed_dps)
        sign = 1.0 if action == Action.TURN_LEFT else -1.0
        return TwistSegment(0.0, sign * w, nav.turn_deg / act.angular_speed_dps)
    return ZERO


class TwistExecutor:
    """Plays one segment at a time; a new action replaces the one running."""

    def __init__(self, nav: NavConfig, act: ActuationConfig):
        self.nav, self.act = nav, act
        self._segment = ZERO
        self._t0 = 0.0
        self._zeros_left = 0
        self.action: Action | None = None

    def start(self, action: Action, now: float) -> TwistSegment:
        self._segment = twist_profile(action, self.nav, self.act)
        self._t0 = now
        self.action = action
        self._zeros_left = self.act.zero_repeats
        return self._segment

    def halt(self) -> None:
        """Stop at once (e-stop, stale input, shutdown): the next polls return zero."""
        self._segment = ZERO
        self.action = None
        self._zeros_left = self.act.zero_repeats

    def busy(self, now: float) -> bool:
        return now - self._t0 < self._segment.duration_s

    def ends_at(self) -> float:
        return self._t0 + self._segment.duration_s

    def poll(self, now: float) -> tuple[float, float] | None:
        """(linear_x, angular_z) to publish now, or None when nothing needs sending."""
        if self.busy(now):
            return self._segment.linear_x, self._segment.angular_z
        if self._zeros_left > 0:
            self._zeros_left -= 1
            return 0.0, 0.0
        return None
