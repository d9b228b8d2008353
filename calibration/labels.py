"""What counts as right, in one place: the simulated VLM answers by these rules and the
calibration tool labels logged decisions by them, so a gate measured here is judged against the
truth it was simulated from.

- A frontier *leads towards the goal* when the remaining distance from it to the goal is shorter
  than from where the robot stood when it decided (geodesic in simulation; on the robot, over the
  map towards the goal the run confirmed, or straight-line to an operator-given position).
- The is-worth gate judges the view, so the frontier it judged is the marked frontier nearest the
  robot's heading (``edge.vlm.markers.facing``).
- A detection *landed on the goal* when its projected position lies within ``on_goal_m`` of it.
"""

from __future__ import annotations

import math

ON_GOAL_M = 0.5  # simulation: distance to the goal object's footprint
ON_GOAL_POINT_M = 1.0  # robot: distance to a goal position (a point, the object has extent)


def leads_towards(d_frontier: float, d_robot: float) -> bool:
    """Reaching the frontier leaves less way to go than from here (unreachable counts as infinite)."""
    if not math.isfinite(d_frontier):
        return False
    return not math.isfinite(d_robot) or d_frontier < d_robot


def best_index(distances: list[float]) -> int | None:
    """The frontier with the shortest remaining distance to the goal (ties: the lower index)."""
    finite = [(d, i) for i, d in enumerate(distances) if math.isfinite(d)]
    return min(finite)[1] if finite else None


def landed_on_goal(d_goal_m: float | None, tolerance_m: float = ON_GOAL_M) -> bool:
    return d_goal_m is not None and math.isfinite(d_goal_m) and d_goal_m <= tolerance_m


def asked_on_goal(truth: dict, tolerance_m: float = ON_GOAL_M) -> bool:
    """A stop confirmation's truth: its candidate landed on a goal instance, and where the log says
    (``in_sight``: the simulated judge's truth), that instance was in plain sight; older logs and
    robot logs: distance alone."""
    return landed_on_goal(truth.get("d_goal_m"), tolerance_m) and truth.get("in_sight", True)
