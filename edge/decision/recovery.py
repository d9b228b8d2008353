"""Progress: the stuck detector, the shuttle detector and the recovery rotation.

Stuck: no progress (``nav.stuck_min_progress_m``) over ``nav.stuck_window_steps`` steps while
motion is wanted: rotate in place (``nav.recovery_turn_deg``) to re-map, then re-plan. The first
recovery keeps the target (a tight spot: re-map and re-plan); stuck again on the same one, it is
given up for this goal. Shuttle: moving back and forth between two spots (``oscillation``) over
``nav.shuttle_window_steps`` gives the target up at once, and then backs out along the way the
agent came (``nav.shuttle_retrace_spots`` spots clear of the shuttle, ``oscillation.retrace_path``)
before anything is planned again: where every target lies through the gap it shuttled at, giving
targets up alone leaves it there for the rest of the budget. Giving a target up: a frontier is
blacklisted, a memory forgotten, and goal candidates are not driven to for ``nav.goal_hold_steps``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING

from edge.decision.actions import Action, action_towards
from edge.decision.memory import ObjectMemory
from edge.decision.oscillation import retrace_path, shuttle_trips, step_to
from edge.decision.state import GoalState
from edge.geometry.transforms import Pose2D

TRAIL_SPOTS = 64  # spots of the way back kept (about 16 m at 0.25 m a FORWARD)

if TYPE_CHECKING:  # the config only as a type: at run time, geometry, mapping and decision alone
    from edge.config.schema import NavConfig


class Recovery:
    """``replan`` drops the planner's cached distance field (called whenever a target is given up
    or a rotation ends); ``memory``: the object memory a given-up memory target is forgotten in."""

    def __init__(self, nav: NavConfig, memory: ObjectMemory | None, replan: Callable[[], None]):
        self.nav = nav
        self.memory = memory
        self.replan = replan
        # Stuck detector: poses while motion was wanted; turns left in a recovery rotation.
        self.progress: deque[tuple[float, float]] = deque(maxlen=nav.stuck_window_steps)
        # Shuttle detector (``oscillation``): the same poses, over a shorter window.
        self.positions: deque[tuple[float, float]] = deque(maxlen=max(1, nav.shuttle_window_steps))
        self.turns_left = 0
        self.recoveries = 0
        self.stuck_on: tuple[int, int] | None = None  # the target of the last recovery
        # The way the agent came, oldest first and loop-erased (``_record``), across goals (the
        # building does not change with the goal), and the spots still to back out through after
        # a shuttle, nearest first.
        self.spot_m = 0.4 * nav.forward_m  # as the shuttle detector's spots
        self.trail: list[tuple[float, float]] = []
        self.retrace: list[tuple[float, float]] = []
        self.retrace_left = 0  # steps the backing out may still take

    def start_goal(self) -> None:
        self.progress.clear()
        self.positions.clear()
        self.turns_left = 0
        self.stuck_on = None
        self.retrace, self.retrace_left = [], 0

    @property
    def turning(self) -> bool:
        """A recovery rotation is under way: its next turn is this step's action (``turn``)."""
        return self.turns_left > 0

    def turn(self, st: GoalState, trace) -> Action:
        """One turn of the recovery rotation; the last one re-plans from scratch."""
        self.turns_left -= 1
        trace.setdefault("recovery", {})["turns_left"] = self.turns_left
        trace["mode"] = "recovery"
        if self.turns_left == 0:
            st.force_eval = "stuck recovery"
            self.replan()
        return Action.TURN_LEFT

    @property
    def retracing(self) -> bool:
        """Backing out after a shuttle: ``back_out`` gives this step's action."""
        return bool(self.retrace)

    def back_out(self, pose: Pose2D, blocked: bool, turn_rad: float, trace) -> Action | None:
        """One step back along the way the agent came: turn to the next spot, or FORWARD to it.
        No forward guard: each move is the reverse of one the body made (a blocked FORWARD, or
        the step allowance spent, ends the backing out). None: done, plan afresh this step."""
        while self.retrace and math.dist((pose.x, pose.y), self.retrace[0]) <= self.spot_m:
            self.retrace.pop(0)
        self.retrace_left -= 1
        if blocked or self.retrace_left < 0 or not self.retrace:
            why = "blocked" if blocked else "spent" if self.retrace and self.retrace_left < 0 else "out"
            trace["retrace"] = {"ended": why}
            self.retrace, self.retrace_left = [], 0
            self.positions.clear()
            self.progress.clear()
            return None
        x, y = self.retrace[0]
        trace["mode"] = "retrace"
        trace["retrace"] = {"to": [round(x, 3), round(y, 3)], "spots_left": len(self.retrace)}
        return action_towards(pose.yaw, math.atan2(y - pose.y, x - pose.x), turn_rad)

    def check(self, st: GoalState, action: Action, pose: Pose2D, trace) -> Action:
        """The stuck detector: motion wanted but no progress over the window -> recovery."""
        nav = self.nav
        if action == Action.STOP:
            self.progress.clear()
            return action
        if trace.get("nothing_to_explore"):
            return action  # no motion wanted this step (but an alternation with one is no progress)
        self.progress.append((pose.x, pose.y))
        self.positions.append((pose.x, pose.y))
        self._record((pose.x, pose.y))
        if self._shuttled(st, trace):
            return Action.TURN_LEFT  # the target is given up: look around, decide afresh next step
        if len(self.progress) < self.progress.maxlen:
            return action
        moved = max(math.hypot(x - pose.x, y - pose.y) for x, y in self.progress)
        if moved >= nav.stuck_min_progress_m:
            return action
        self.progress.clear()
        self.positions.clear()
        self.recoveries += 1
        dropped = None
        # The first recovery keeps the target (a tight spot: re-map and re-plan); stuck again on
        # the same one, it is given up for this goal (a goal candidate: for a while).
        if st.target is not None and self.stuck_on == st.target.cell:
            dropped = self.give_up(st)
        self.stuck_on = None if st.target is None else st.target.cell
        self.turns_left = round(nav.recovery_turn_deg / nav.turn_deg)
        trace["recovery"] = {
            "reason": f"no progress ({moved:.2f} m) in {nav.stuck_window_steps} steps while moving",
            "turns": self.turns_left,
            "dropped_target": dropped,
            "count": self.recoveries,
        }
        if self.turns_left == 0:
            st.force_eval = "stuck recovery"
            self.replan()
            return action
        return self.turn(st, trace)

    def _record(self, here: tuple[float, float]) -> None:
        """Add the agent's spot to the trail, loop-erased as it goes (``oscillation.step_to``), so a
        shuttle (or a tour) never pushes the way in out of it; the oldest spots beyond
        ``TRAIL_SPOTS`` go."""
        step_to(self.trail, here, self.spot_m)
        del self.trail[:-TRAIL_SPOTS]

    def _shuttled(self, st: GoalState, trace) -> bool:
        """Moving back and forth between two spots: give the target up now (see ``oscillation``)."""
        nav = self.nav
        if nav.shuttle_window_steps == 0 or len(self.positions) < self.positions.maxlen:
            return False
        # A spot is 0.4 of a FORWARD across: turning in place keeps the position up to odometry
        # jitter, and two spots a shuttle moves between are at least 0.8 of a FORWARD apart (a
        # blocked FORWARD that moved less is the stuck detector's case).
        trips = shuttle_trips(self.positions, self.spot_m)
        if trips < nav.shuttle_min_trips:
            return False
        if nav.shuttle_retrace_spots:
            self.retrace = retrace_path(self.trail, self.positions, self.spot_m, nav.shuttle_retrace_spots)
            # a turn of up to 180 degrees and a FORWARD per spot, with room for one FORWARD each
            # that falls short
            self.retrace_left = len(self.retrace) * (round(180.0 / nav.turn_deg) + 2)
        self.positions.clear()
        self.progress.clear()
        self.recoveries += 1
        kind = None if st.target is None else st.target.kind
        trace["shuttle"] = {
            "trips": trips,
            "window_steps": nav.shuttle_window_steps,
            "target_kind": kind,
            "dropped_target": self.give_up(st),
            "count": self.recoveries,
            "retrace_spots": len(self.retrace),
        }
        trace["mode"] = "shuttle"
        return True

    def give_up(self, st: GoalState) -> list[int] | None:
        """Drop the current target for this goal: a frontier is blacklisted, a memory forgotten, and
        goal candidates are not driven to for ``nav.goal_hold_steps`` (explore meanwhile: the
        map around them, or the way there, changes). The hold covers every candidate, not just
        this one: the others are mostly cells of the same detection cluster. ``stuck_on`` is
        kept, so a candidate given up once and stuck on again after the hold is given up at
        once. Returns the cell given up."""
        target = st.target
        if target is None:
            return None
        if target.kind in ("frontier", "revisit"):
            st.blacklist.append(target.cell)
        elif target.kind == "memory":
            if st.memory_target is not None:
                self.memory.forget(st.memory_target)
                st.memory_target = None
        elif target.kind == "goal":
            st.goal_hold_until = st.session.steps + 1 + self.nav.goal_hold_steps  # after this turn
        st.target = None
        st.force_eval = "target given up"
        self.replan()
        return list(target.cell)
