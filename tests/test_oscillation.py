"""Shuttling between two spots: the pure detector by hand and by property, and what the agent does
about it (a frontier target is blacklisted at once; goal candidates are held off for a while, then
driven to again)."""

from __future__ import annotations

import itertools

from helpers import level_cfg, shoot
from hypothesis import given
from hypothesis import strategies as st

from edge.decision.agent import Agent, Observation
from edge.decision.goals import Goal
from edge.decision.oscillation import shuttle_trips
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
