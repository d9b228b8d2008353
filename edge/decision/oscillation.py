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
    visit one spot or more than two.

    The spots are the two positions farthest apart, and every position must lie within ``tol_m``
    of the nearer one. They must also be at least ``2 * tol_m`` apart: a cloud that small is one
    spot jittering (a legged robot's trunk sway and odometry noise while it turns in place), and
    labelling its halves would count flapping labels as trips."""
    pts = list(positions)
    if len(pts) < 2:
        return 0
    # The farthest pair, from two sweeps (exact for two tight clusters, which is all that counts).
    b = max(pts, key=lambda p: math.dist(p, pts[0]))
    a = max(pts, key=lambda p: math.dist(p, b))
    if math.dist(a, b) < 2.0 * tol_m:
        return 0
    trips, last = 0, None
    for p in pts:
        da, db = math.dist(p, a), math.dist(p, b)
        if min(da, db) > tol_m:
            return 0  # a third spot: going somewhere
        k = 0 if da <= db else 1
        if last is not None and k != last:
            trips += 1
        last = k
    return trips
