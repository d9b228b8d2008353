"""Shuttling: the agent moving back and forth between two spots while it wants to get somewhere.

It happens where the map and the robot disagree about a gap: a plan through a passage the
forward guard refuses (the escape heading leads back to where the plan starts again), or a
short-term goal that a FORWARD overshoots from either side. Re-planning on the same map repeats
the same two moves, so the stuck detector's patient first recovery (rotate and keep the target)
only spends the budget; a shuttle is answered at once by giving up the target.
"""

from __future__ import annotations

import math
from collections.abc import Sequence


def shuttle_trips(positions: Sequence[tuple[float, float]], tol_m: float) -> int:
    """How many times ``positions`` (oldest first) moved between exactly two spots; 0 when they
    visit one spot or more than two. Positions within ``tol_m`` of a spot's first position are
    that spot (turning in place keeps the position; odometry noise moves it a little)."""
    spots: list[tuple[float, float]] = []
    trips, last = 0, None
    for x, y in positions:
        k = next((i for i, (sx, sy) in enumerate(spots) if math.hypot(x - sx, y - sy) <= tol_m), None)
        if k is None:
            if len(spots) == 2:
                return 0
            spots.append((x, y))
            k = len(spots) - 1
        if last is not None and k != last:
            trips += 1
        last = k
    return trips if len(spots) == 2 else 0
