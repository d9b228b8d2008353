"""The stuck and shuttle detectors and the recovery rotation (``edge/decision/recovery.py``) on
hand-made poses and a hand-built goal state, without an Agent or a map."""

from __future__ import annotations

import math

from helpers import make_cfg

from edge.decision.actions import Action
from edge.decision.goals import Goal, GoalSession
from edge.decision.recovery import Recovery
from edge.decision.state import GoalState, Target, bool_store
from edge.geometry.transforms import Pose2D
from edge.mapping.frame import MapGeometry

HERE = Pose2D(0.0, 0.0, 0.0)


def _setup(**nav):
    """go1's nav (FORWARD 0.25 m, 30 degree turns, a full turn to recover) with ``nav`` overrides;
    a goal state whose target is a frontier at (5, 5); the replans counted."""
    cfg = make_cfg("go1", **{f"nav.{k}": v for k, v in nav.items()})
    session = GoalSession(Goal("object", "chair"), 0.0, 500, None)
    st = GoalState(session, seen=bool_store(MapGeometry.from_config(cfg.map)))
    st.target = Target((5, 5), "frontier")
    replans = []
    forgotten = []

    class Memory:
        def forget(self, entry):
            forgotten.append(entry)

    return Recovery(cfg.nav, Memory(), lambda: replans.append(1)), st, replans, forgotten


def test_stuck_rotates_a_full_turn_then_replans_and_gives_the_same_target_up_the_second_time():
    rec, st, replans, _ = _setup(stuck_window_steps=4, shuttle_window_steps=0)
    for _ in range(3):  # the window is not full yet
        assert rec.check(st, Action.FORWARD, HERE, {}) == Action.FORWARD
    trace: dict = {}
    assert rec.check(st, Action.FORWARD, HERE, trace) == Action.TURN_LEFT
    assert trace["recovery"] == {
        "reason": "no progress (0.00 m) in 4 steps while moving",
        "turns": 12,  # 360 / 30
        "dropped_target": None,  # the first time the target is kept
        "count": 1,
        "turns_left": 11,
    }
    assert trace["mode"] == "recovery" and rec.turning and st.target.cell == (5, 5)
    for k in range(11):
        t: dict = {}
        assert rec.turn(st, t) == Action.TURN_LEFT and t["recovery"] == {"turns_left": 10 - k}
    assert not rec.turning and st.force_eval == "stuck recovery" and replans == [1]
    st.force_eval = None
    for _ in range(3):
        rec.check(st, Action.FORWARD, HERE, {})
    again: dict = {}
    rec.check(st, Action.FORWARD, HERE, again)  # stuck on (5, 5) again: given up
    assert again["recovery"]["dropped_target"] == [5, 5] and again["recovery"]["count"] == 2
    assert st.target is None and st.blacklist == [(5, 5)] and st.force_eval == "target given up"
    assert replans == [1, 1] and rec.stuck_on is None


def test_progress_over_the_window_is_no_recovery_and_stop_or_no_motion_wanted_is_not_counted():
    rec, st, _, _ = _setup(stuck_window_steps=4, shuttle_window_steps=0)
    slow = [Pose2D(0.1 * i, 0.0, 0.0) for i in range(4)]  # 0.3 m over the window: < 0.5 m
    acts = [rec.check(st, Action.FORWARD, p, {}) for p in slow]
    assert acts == [Action.FORWARD] * 3 + [Action.TURN_LEFT]
    rec2, st2, _, _ = _setup(stuck_window_steps=4, shuttle_window_steps=0)
    walk = [Pose2D(0.2 * i, 0.0, 0.0) for i in range(10)]  # 0.6 m over every 4 poses
    assert all(rec2.check(st2, Action.FORWARD, p, {}) == Action.FORWARD for p in walk)
    for _ in range(3):
        rec2.check(st2, Action.FORWARD, HERE, {})
    assert rec2.check(st2, Action.STOP, HERE, {}) == Action.STOP and len(rec2.progress) == 0
    for _ in range(10):
        assert rec2.check(st2, Action.TURN_LEFT, HERE, {"nothing_to_explore": True}) == Action.TURN_LEFT
    assert len(rec2.progress) == 0 and not rec2.turning


def test_a_shuttle_gives_a_goal_target_up_at_once_and_holds_the_goal():
    rec, st, replans, _ = _setup(shuttle_window_steps=6)
    st.target = Target((5, 5), "goal")
    st.session.steps = 10
    spots = [Pose2D(0.25 * (i % 2), 0.0, 0.0) for i in range(6)]  # 0.25 m apart, back and forth
    for p in spots[:5]:
        assert rec.check(st, Action.FORWARD, p, {}) == Action.FORWARD
    trace: dict = {}
    assert rec.check(st, Action.FORWARD, spots[5], trace) == Action.TURN_LEFT
    assert trace["shuttle"] == {
        "trips": 5,
        "window_steps": 6,
        "target_kind": "goal",
        "dropped_target": [5, 5],
        "count": 1,
        "retrace_spots": 0,  # the trail never left the two spots: nothing to back out along
    }
    assert trace["mode"] == "shuttle" and st.target is None and replans == [1] and not rec.retracing
    assert st.goal_hold_until == 10 + 1 + 50  # after this turn, nav.goal_hold_steps
    assert len(rec.positions) == 0 and len(rec.progress) == 0


def test_giving_up_a_memory_forgets_it_and_nothing_to_give_up_changes_nothing():
    rec, st, replans, forgotten = _setup()
    entry = object()
    st.target, st.memory_target = Target((1, 2), "memory"), entry
    assert rec.give_up(st) == [1, 2]
    assert forgotten == [entry] and st.memory_target is None and st.blacklist == []
    assert rec.give_up(st) is None and replans == [1]


def test_no_rotation_configured_replans_at_once():
    rec, st, replans, _ = _setup(stuck_window_steps=2, shuttle_window_steps=0, recovery_turn_deg=0.0)
    rec.check(st, Action.FORWARD, HERE, {})
    trace: dict = {}
    assert rec.check(st, Action.TURN_RIGHT, HERE, trace) == Action.TURN_RIGHT
    assert trace["recovery"]["turns"] == 0 and "turns_left" not in trace["recovery"]
    assert st.force_eval == "stuck recovery" and replans == [1] and not rec.turning


def test_a_new_goal_clears_the_detectors():
    rec, st, _, _ = _setup(stuck_window_steps=2, shuttle_window_steps=0)
    rec.check(st, Action.FORWARD, HERE, {})
    rec.check(st, Action.FORWARD, HERE, {})
    assert rec.turning and rec.stuck_on == (5, 5)
    rec.start_goal()
    assert not rec.turning and rec.stuck_on is None and len(rec.progress) == 0
    assert rec.recoveries == 1  # counted over the agent's life


# A pocket: the agent came up the line x = 0 (y = 0 ... 0.75), stepped to P = (0, 1.0) and then
# shuttled between P and Q = (0.25, 1.0) (a gap out of the pocket its forward guard refuses).
WAY_IN = [Pose2D(0.0, 0.25 * i, math.pi / 2) for i in range(4)]
P, Q = Pose2D(0.0, 1.0, 0.0), Pose2D(0.25, 1.0, math.pi)


def _shuttled_in_the_pocket(**nav):
    rec, st, _, _ = _setup(shuttle_window_steps=6, **nav)
    for p in WAY_IN:
        assert rec.check(st, Action.FORWARD, p, {}) == Action.FORWARD
    back_and_forth = [P, Q] * 3
    for p in back_and_forth[:-1]:
        assert rec.check(st, Action.FORWARD, p, {}) == Action.FORWARD
    trace: dict = {}
    assert rec.check(st, Action.FORWARD, back_and_forth[-1], trace) == Action.TURN_LEFT
    return rec, st, trace


def test_after_a_shuttle_the_agent_backs_out_the_way_it_came_through_the_other_spot():
    rec, _, trace = _shuttled_in_the_pocket(shuttle_retrace_spots=2)
    # At Q: back through P (the way in passes it), then two spots clear of both: (0, 0.75), (0, 0.5).
    assert trace["shuttle"]["retrace_spots"] == 3 and rec.retracing
    assert rec.retrace == [(0.0, 1.0), (0.0, 0.75), (0.0, 0.5)]
    assert rec.retrace_left == 3 * (6 + 2)  # a half turn and a FORWARD per spot, and one spare FORWARD
    turn = math.radians(30.0)
    # Facing away from P (yaw pi at Q, P is at bearing pi): FORWARD, no forward guard asked.
    t: dict = {}
    assert rec.back_out(Q, False, turn, t) == Action.FORWARD
    assert t == {"mode": "retrace", "retrace": {"to": [0.0, 1.0], "spots_left": 3}}
    # At P facing west: (0, 0.75) is to the south, 90 degrees to the left of west.
    assert rec.back_out(Pose2D(0.0, 1.0, math.pi), False, turn, {}) == Action.TURN_LEFT
    assert rec.retrace == [(0.0, 0.75), (0.0, 0.5)]  # P was reached and dropped
    # Within the spot's tolerance (0.4 of a FORWARD, 0.1 m) counts as there.
    assert rec.back_out(Pose2D(0.05, 0.7, -math.pi / 2), False, turn, {}) == Action.FORWARD
    assert rec.retrace == [(0.0, 0.5)]
    done: dict = {}
    assert rec.back_out(Pose2D(0.0, 0.52, -math.pi / 2), False, turn, done) is None
    assert done == {"retrace": {"ended": "out"}} and not rec.retracing


def test_backing_out_ends_when_a_forward_is_blocked_or_its_steps_are_spent():
    rec, _, _ = _shuttled_in_the_pocket(shuttle_retrace_spots=2)
    t: dict = {}
    assert rec.back_out(Q, True, math.radians(30.0), t) is None
    assert t == {"retrace": {"ended": "blocked"}} and not rec.retracing
    rec, _, _ = _shuttled_in_the_pocket(shuttle_retrace_spots=1)
    assert rec.retrace == [(0.0, 1.0), (0.0, 0.75)] and rec.retrace_left == 16
    # Never getting anywhere (the turns do not turn it): 16 steps, then it gives up.
    acts = [rec.back_out(Q, False, math.radians(30.0), tr := {}) for _ in range(17)]
    assert acts[:16] == [Action.FORWARD] * 16 and acts[16] is None and tr == {"retrace": {"ended": "spent"}}


def test_the_trail_spans_goals_and_backing_out_can_be_switched_off():
    rec, st, trace = _shuttled_in_the_pocket(shuttle_retrace_spots=0)
    assert trace["shuttle"]["retrace_spots"] == 0 and not rec.retracing
    # loop-erased as it is recorded: the shuttle adds its two spots once, however long it goes on
    way_in = [(0.0, 0.0), (0.0, 0.25), (0.0, 0.5), (0.0, 0.75)]
    assert list(rec.trail) == [*way_in, (0.0, 1.0), (0.25, 1.0)]
    rec.start_goal()  # the building did not change with the goal: the trail stays
    assert len(rec.trail) == 6 and not rec.retracing
    for _ in range(100):  # a long shuttle does not push the way in out of the trail (64 spots)
        rec.check(st, Action.FORWARD, P, {})
        rec.check(st, Action.FORWARD, Q, {})
    assert list(rec.trail)[:4] == way_in
    # back at the start: the trail is cut back to it
    rec.check(st, Action.FORWARD, WAY_IN[0], {})
    assert list(rec.trail) == [(0.0, 0.0)]
