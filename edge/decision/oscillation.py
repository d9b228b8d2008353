"""Shuttling: the agent moving back and forth between two spots while it wants to get somewhere.

It happens where the map and the robot disagree about a gap: a plan through a passage the
forward guard refuses (the escape heading leads back to where the plan starts again), or a
short-term goal that a FORWARD overshoots from either side. Re-planning on the same map repeats
the same two moves, so the stuck detector's patient first recovery (rotate and keep the target)
only spends the budget; a shuttle is answered at once by giving up the target.

Giving up is not enough where every target lies through the same gap (a pocket the agent drove
into): each new target shuttles there again and the agent stays for the rest of the budget. So
the agent also backs out along the way it came (``retrace_path``): each move of that is the
reverse of one it made, which the body has already cleared.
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


def step_to(path: list[tuple[float, float]], p: tuple[float, float], tol_m: float) -> None:
    """Extend a loop-erased ``path`` (oldest first, in place) by the spot ``p``: a spot within
    ``tol_m`` of one already on it cuts the path back to that one, else it is appended."""
    for i, q in enumerate(path):
        if math.dist(p, q) <= tol_m:
            del path[i + 1 :]
            return
    path.append(p)


def loop_erased(trail: Sequence[tuple[float, float]], tol_m: float) -> list[tuple[float, float]]:
    """The spots of ``trail`` (oldest first) with every loop cut out (``step_to`` spot by spot).
    What is left leads from the first spot to the last without visiting any spot twice."""
    path: list[tuple[float, float]] = []
    for p in trail:
        step_to(path, p, tol_m)
    return path


def retrace_path(
    trail: Sequence[tuple[float, float]], spots: Sequence[tuple[float, float]], tol_m: float, beyond: int
) -> list[tuple[float, float]]:
    """The spots to drive back through (nearest first) to leave the shuttle's ``spots``: the
    loop-erased ``trail`` backwards from the agent's spot (its last), through the shuttle's other
    spot where the way out passes it, to ``beyond`` spots clear of both; [] when the trail never
    left them (nothing to back out along)."""
    path = loop_erased(trail, tol_m)[:-1][::-1]
    out: list[tuple[float, float]] = []
    clear = 0
    for p in path:
        out.append(p)
        if all(math.dist(p, s) > tol_m for s in spots):
            clear += 1
            if clear == beyond:
                break
    return out if clear else []
