"""Shuttling between two spots: the pure detector by hand and by property, and what the agent does
about it (a frontier target is blacklisted at once; goal candidates are held off for a while, then
driven to again)."""

from __future__ import annotations

import itertools
import math

from helpers import level_cfg, shoot
from hypothesis import given
from hypothesis import strategies as st

from edge.decision.actions import Action
from edge.decision.agent import Agent, Observation
from edge.decision.goals import Goal
from edge.decision.oscillation import loop_erased, retrace_path, shuttle_trips
from edge.demo.boxworld import Box
from edge.geometry.transforms import Pose2D
from edge.mapping.goal_projector import GoalDetection

A, B, C = (0.0, 0.0), (0.25, 0.0), (0.5, 0.1)


def test_trips_are_the_moves_between_two_spots():
    assert shuttle_trips([A, A, B, B, A, A, B], 0.1) == 3
    assert shuttle_trips([A, B], 0.1) == 1
    assert shuttle_trips([A, A, A], 0.1) == 0  # turning in place: one spot
    assert shuttle_trips([], 0.1) == 0
    assert shuttle_trips([A, B, C], 0.1) == 0  # going somewhere: three spots
    assert shuttle_trips([A, B, A, B, A, C], 0.1) == 0  # a third spot anywhere ends it
    # Odometry jitter within the tolerance of a spot's first position is the same spot.
    assert shuttle_trips([A, (0.03, 0.02), B, (0.27, -0.04), A], 0.1) == 2
    # Beyond the tolerance it is another spot.
    assert shuttle_trips([A, (0.11, 0.0), B], 0.1) == 0
    assert shuttle_trips([A, (0.1, 0.0)], 0.1) == 0  # closer than 2 tol: one spot jittering
    # Two tight spots 0.15 m apart (2 tol is 0.2) are one spot: a shuffle, not a shuttle.
    assert shuttle_trips([A, (0.15, 0.0)] * 6, 0.1) == 0
    assert shuttle_trips([A, (0.2, 0.0)] * 6, 0.1) == 11
    # A partial step, then turning in place with 5 mm of jitter: no trips to count.
    turn = [(0.10 + 0.005 * (-1) ** i, 0.005 * (i % 3 - 1)) for i in range(22)]
    assert shuttle_trips([A, A, *turn], 0.1) == 0


@given(
    cloud=st.lists(st.tuples(st.floats(-0.07, 0.07), st.floats(-0.07, 0.07)), min_size=2, max_size=40),
    dx=st.floats(-50, 50),
)
def test_jitter_within_the_tolerance_never_counts_as_a_shuttle(cloud, dx):
    """A cloud narrower than 2 tol (here at most 0.198 m across with tol 0.1) is one spot: the
    order of its points, however they flap between halves, makes no trips."""
    assert shuttle_trips([(dx + x, y) for x, y in cloud], 0.1) == 0


@given(
    labels=st.lists(st.integers(0, 1), min_size=2, max_size=40),
    dx=st.floats(-50, 50),
    dy=st.floats(-50, 50),
)
def test_trips_count_label_changes_and_do_not_depend_on_where(labels, dx, dy):
    spots = [(dx, dy), (dx + 0.25, dy)]
    path = [spots[k] for k in labels]
    changes = sum(a != b for a, b in itertools.pairwise(labels))
    want = changes if len(set(labels)) == 2 else 0
    assert shuttle_trips(path, 0.1) == want
    # With both spots in it, a third, inserted anywhere, means the agent is going somewhere.
    for i in range(len(path) + 1 if want else 0):
        assert shuttle_trips([*path[:i], (dx + 1.0, dy + 1.0), *path[i:]], 0.1) == 0


def test_loop_erasure_by_hand():
    D = (0.0, 0.5)
    assert loop_erased([], 0.1) == []
    assert loop_erased([A, B, C], 0.1) == [A, B, C]
    assert loop_erased([A, B, A, B, A], 0.1) == [A]  # a shuttle erases to where it began
    assert loop_erased([A, B, C, (0.27, 0.03), D], 0.1) == [A, B, D]  # back near B: C is cut out
    # Backing out: the trail ends at the way in (B), the path to it is what is left.
    assert retrace_path([A, B, C, D, C, D, C], [C, D], 0.1, 1) == [B]
    assert retrace_path([A, B, C, D, C, D], [C, D], 0.1, 2) == [C, B, A]  # at D: through C
    assert retrace_path([C, D, C, D], [C, D], 0.1, 2) == []  # never left the two spots
    assert retrace_path([A, B, C, D], [C, D], 0.1, 5) == [C, B, A]  # as far as the trail goes


@given(
    steps=st.lists(st.tuples(st.integers(-3, 3), st.integers(-3, 3)), min_size=1, max_size=40),
)
def test_a_loop_erased_trail_is_a_simple_path_from_the_first_spot_to_the_last(steps):
    """Spots on a 0.25 m lattice, tolerance 0.1: the path starts at the first spot and ends at the
    last, visits no spot twice, and every spot on it is one of the trail's."""
    trail = [(0.25 * x, 0.25 * y) for x, y in steps]
    path = loop_erased(trail, 0.1)
    assert path[0] == trail[0] and path[-1] == trail[-1]
    assert all(a != b for a, b in itertools.combinations(path, 2)) and set(path) <= set(trail)
    # Each step of the path is one the trail took (it only cuts loops out).
    moves = set(itertools.pairwise(trail))
    assert all(m in moves for m in itertools.pairwise(path))


def _drive(agent, cfg, poses, detect=None, boxes=()):
    """Feed the agent the given poses whatever it asks for (a livelock, imposed from outside);
    ``interrupted`` keeps it from calling an unmoved FORWARD a collision."""
    out = []
    for t, pose in enumerate(poses):
        depth, ids = shoot(cfg, list(boxes), pose)
        dets = detect(ids) if detect else []
        res = agent.step(Observation(depth, pose, 0.5 * t, goal_detections=dets))
        agent.interrupted()
        out.append(res)
    return out


HERE, THERE = Pose2D(0.0, 0.0, 0.0), Pose2D(0.25, 0.0, 0.0)


def _shuttle_poses(n, period=4):
    return [HERE if (t // period) % 2 == 0 else THERE for t in range(n)]


def test_a_shuttle_on_the_way_to_a_frontier_blacklists_it_at_once():
    cfg = level_cfg(**{"nav.stuck_window_steps": 200})  # only the shuttle detector can fire
    agent = Agent(cfg)
    agent.start_goal(Goal("object", "unicorn"), 0.0)
    res = _drive(agent, cfg, _shuttle_poses(40))
    fired = [i for i, r in enumerate(res) if "shuttle" in r.trace]
    assert fired, "the shuttle detector never fired"
    k = fired[0]
    assert k == cfg.nav.shuttle_window_steps - 1  # as soon as the window is full: 5 trips in 24 steps
    sh = res[k].trace["shuttle"]
    assert sh["trips"] == 5 and sh["target_kind"] == "frontier" and sh["window_steps"] == 24
    before = res[k - 1].target
    assert sh["dropped_target"] == list(before)
    assert res[k].target is None and res[k].trace["mode"] == "shuttle"
    nxt = res[k + 1].trace
    assert nxt["eval"]["due"] == "target given up"
    assert tuple(before) in agent.state.blacklist and res[k + 1].target != before


def test_after_a_shuttle_the_agent_backs_out_the_way_it_came_before_planning_again():
    cfg = level_cfg(**{"nav.stuck_window_steps": 200})
    agent = Agent(cfg)
    agent.start_goal(Goal("object", "unicorn"), 0.0)
    way_in = [Pose2D(-1.0 + 0.25 * (t // 2), 0.0, 0.0) for t in range(8)]  # (-1, 0) .. (-0.25, 0)
    res = _drive(agent, cfg, way_in + _shuttle_poses(24))
    k = next(i for i, r in enumerate(res) if "shuttle" in r.trace)
    # It fired at THERE: the way in passes HERE, then four spots clear of both (nav's default).
    assert k == len(res) - 1 and cfg.nav.shuttle_retrace_spots == 4
    assert res[k].trace["shuttle"]["retrace_spots"] == 5
    # Facing +x at THERE, HERE lies behind: turn round (the scripted pose does not turn), then
    # at HERE facing -x, FORWARD to (-0.25, 0) with no forward guard asked; no evaluation between.
    nxt = _drive(agent, cfg, [THERE] * 6 + [Pose2D(0.0, 0.0, math.pi)])
    assert [r.trace["mode"] for r in nxt] == ["retrace"] * 7 and "eval" not in nxt[0].trace
    assert nxt[0].trace["retrace"] == {"to": [0.0, 0.0], "spots_left": 5}
    assert nxt[0].action in (Action.TURN_LEFT, Action.TURN_RIGHT)
    assert nxt[6].trace["retrace"] == {"to": [-0.25, 0.0], "spots_left": 4}
    assert nxt[6].action == Action.FORWARD


def test_turning_in_place_and_going_somewhere_are_not_shuttles():
    cfg = level_cfg(**{"nav.stuck_window_steps": 200})
    agent = Agent(cfg)
    agent.start_goal(Goal("object", "unicorn"), 0.0)
    line = [Pose2D(0.25 * (t // 4), 0.0, 0.0) for t in range(40)]  # a step forward every 4 steps
    assert not any("shuttle" in r.trace for r in _drive(agent, cfg, line))
    agent.start_goal(Goal("object", "unicorn"), 20.0)
    spin = [Pose2D(0.0, 0.0, 0.5 * t) for t in range(40)]
    assert not any("shuttle" in r.trace for r in _drive(agent, cfg, spin))


def test_the_detector_can_be_switched_off():
    cfg = level_cfg(**{"nav.stuck_window_steps": 200, "nav.shuttle_window_steps": 0})
    agent = Agent(cfg)
    agent.start_goal(Goal("object", "unicorn"), 0.0)
    assert not any("shuttle" in r.trace for r in _drive(agent, cfg, _shuttle_poses(60)))


CHAIR = Box(1.6, -0.3, 0.0, 2.2, 0.3, 0.9, id=7, label="chair")


def test_a_shuttle_towards_a_goal_candidate_holds_it_off_then_tries_again():
    hold = 10
    cfg = level_cfg(**{"nav.stuck_window_steps": 200, "nav.goal_hold_steps": hold})
    agent = Agent(cfg)
    agent.start_goal(Goal("object", "chair"), 0.0)

    def chair(ids):
        return [GoalDetection(ids == CHAIR.id, 0.9, "chair")]

    res = _drive(agent, cfg, _shuttle_poses(24 + hold + 4), chair, [CHAIR])
    assert res[0].trace["mode"] == "goal"  # 1.6 m in front of a chair it detects: it drives there
    k = next(i for i, r in enumerate(res) if "shuttle" in r.trace)
    assert res[k].trace["shuttle"]["target_kind"] == "goal"
    held = res[k + 1 : k + 1 + hold]
    # Neither the candidate nor the object memory's record of the same chair: it explores.
    assert all("goal_held" in r.trace and r.trace["mode"] == "explore" for r in held)
    assert agent.state.goal_hold_until == k + 1 + hold
    after = res[k + 1 + hold :]
    assert after and all("goal_held" not in r.trace for r in after)
    assert after[0].trace["mode"] == "goal"  # the hold is over: the candidate is driven to again


def test_stuck_twice_on_the_way_to_a_goal_candidate_holds_it_off_and_a_new_goal_forgets_the_hold():
    """Wheels that slip in front of a detected chair: the first recovery keeps the goal, the second
    holds it off for ``goal_hold_steps``; the next goal starts without a hold."""
    cfg = level_cfg(
        **{"nav.stuck_window_steps": 12, "nav.shuttle_window_steps": 0, "nav.goal_hold_steps": 30}
    )
    agent = Agent(cfg)
    agent.start_goal(Goal("object", "chair"), 0.0)
    res = _drive(
        agent,
        cfg,
        [Pose2D(-0.5, 0.0, 0.0)] * 60,
        lambda ids: [GoalDetection(ids == CHAIR.id, 0.9, "chair")],
        [CHAIR],
    )
    started = [i for i, r in enumerate(res) if "reason" in r.trace.get("recovery", {})]
    assert len(started) >= 2
    first, second = (res[i].trace["recovery"] for i in started[:2])
    assert first["dropped_target"] is None  # a tight spot: re-map and re-plan, keep the goal
    assert second["dropped_target"] is not None  # the same goal cell again: held off
    assert agent.state.goal_hold_until == started[1] + 1 + 30
    after = res[started[1] + 13]  # after the 12 recovery turns
    assert "goal_held" in after.trace and after.trace["mode"] == "explore"
    agent.start_goal(Goal("object", "sofa"), 40.0)
    assert agent.state.goal_hold_until is None
