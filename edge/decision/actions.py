"""The discrete action space shared by the robot and the simulator, and the local policy."""

from __future__ import annotations

import enum
import math


class Action(enum.IntEnum):
    """Habitat / GOAT-Bench numbering for the four actions we use."""

    STOP = 0
    FORWARD = 1
    TURN_LEFT = 2
    TURN_RIGHT = 3


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def action_towards(yaw: float, bearing: float, turn_rad: float) -> Action:
    """Turn until the target bearing is within half a turn of the heading, then go forward."""
    err = wrap_angle(bearing - yaw)
    if err > turn_rad / 2.0:
        return Action.TURN_LEFT
    if err < -turn_rad / 2.0:
        return Action.TURN_RIGHT
    return Action.FORWARD
