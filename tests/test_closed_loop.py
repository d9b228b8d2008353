"""Closed-loop behaviour in small built scenes: what the robot does, not how the code does it."""

from __future__ import annotations

import math

from helpers import make_cfg, shoot

from edge.decision.actions import Action
from edge.decision.agent import Agent, Observation
from edge.decision.goals import Goal
from edge.demo.box_loop import drive
from edge.demo.boxworld import Box, move, room_walls
from edge.geometry.transforms import Pose2D
from sim_harness.team import Team

# Two rooms joined by two doorways; the one straight ahead holds a glass pane the depth camera
# cannot see. The chair is in the far room, out of sight from the start behind a wall stub.
CHAIR = Box(4.6, -2.6, 0.0, 5.2, -2.0, 0.9, id=5, label="chair")
ROOMS = [
    *room_walls(-1.5, -3.0, 6.0, 3.0),
    Box(2.0, -3.0, 0.0, 2.1, -0.6, 2.5),  # dividing wall, doorway y in [-0.6, 0.6] (glass) ...
    Box(2.0, 0.6, 0.0, 2.1, 1.6, 2.5),  # ... and an open one, y in [1.6, 3.0]
    Box(3.0, -3.0, 0.0, 3.1, -0.8, 2.5),  # wall stub hiding the chair
    CHAIR,
]
GLASS = Box(2.0, -0.6, 0.0, 2.1, 0.6, 2.0)


def _footprint_distance(box: Box, pose: Pose2D) -> float:
    dx = max(box.xmin - pose.x, 0.0, pose.x - box.xmax)
    dy = max(box.ymin - pose.y, 0.0, pose.y - box.ymax)
    return math.hypot(dx, dy)


def test_invisible_obstacle_is_left_behind_and_the_goal_reached():
    # The Stretch (GOAT) embodiment, with its depth image at the resolution the mapper projects anyway.
    cfg = make_cfg(
        "sim_goat",
        **{
            "camera.width": 90,
            "camera.height": 160,
            "camera.depth_downsample": 1,
            "perception.min_mask_area_px": 10,
        },
    )
    agent = Agent(cfg)
    agent.start_goal(Goal("object", "chair"), 0.0)
    rec = drive(agent, cfg, ROOMS, Pose2D(0.0, 0.0, 0.0), CHAIR.id, 220, invisible=[GLASS])
    blocked = _blocked_forwards(rec)
    assert blocked, "the agent never touched the glass: the scene does not test it"
    assert all(x < 2.0 for x, _, _ in blocked)  # every bump was at the glass, from the near room
    assert len(set(blocked)) == len(blocked), "a blocked motion was repeated from the same pose"
    # The pane is felt out in a few bumps and then avoided (the marks are kept: forgetting them at
    # each re-evaluation takes this run to 8 bumps).
    assert len(blocked) <= 4
    last = rec.results[-1]
    assert last.action == Action.STOP and last.trace["stop_gate"]["reason"] == "ok"
    assert rec.poses[-1].x > 2.1  # through the open doorway
    assert _footprint_distance(CHAIR, rec.poses[-1]) <= cfg.nav.stop_distance_m + 0.1


def _blocked_forwards(rec) -> list[tuple[float, float, float]]:
    return [
        (p.x, p.y, p.yaw)
        for p, q, r in zip(rec.poses, rec.poses[1:], rec.results, strict=False)
        if r.action == Action.FORWARD and p == q
    ]


def test_a_blocked_forward_is_never_repeated_from_the_same_pose():
    """The Go1 (0.32 m radius) and a 0.9 m side doorway: exploring, it bumps the glass and the door
    frame with its frontier target less than a step away. The collision mark then lies beyond the
    target, so the plan would not change: the agent must give that target up, not push again."""
    cfg = make_cfg(
        "go1",
        **{
            "camera.width": 106,
            "camera.height": 60,
            "camera.depth_downsample": 1,
            "perception.min_mask_area_px": 6,
        },
    )
    rooms = [b for b in ROOMS if b.ymin != 0.6] + [
        Box(2.0, 0.6, 0.0, 2.1, 2.0, 2.5),
        Box(2.0, 2.9, 0.0, 2.1, 3.0, 2.5),
    ]
    agent = Agent(cfg)
    agent.start_goal(Goal("object", "chair"), 0.0)
    rec = drive(agent, cfg, rooms, Pose2D(0.0, 0.0, 0.0), CHAIR.id, 120, invisible=[GLASS])
    blocked = _blocked_forwards(rec)
    assert blocked, "the scene no longer makes the agent bump into anything"
    assert len(set(blocked)) == len(blocked), f"blocked FORWARD repeated: {blocked}"


# An open hall with six pillars; the two agents start back to back in its middle. (Frontiers closer
# than separation_px (5 m) to each other are all penalised alike, so the scene must be wide enough
# for frontiers that far apart, with more than two of them: min-max normalisation gives the worst 0.)
PILLARS = [Box(x, y, 0.0, x + 0.3, y + 0.3, 2.5) for x in (-4.0, 0.0, 4.0) for y in (-4.0, 4.0)]


def _team_in_hall(penalty: float, steps: int = 20):
    cfg = make_cfg("go1", **{"allocator.separation_penalty": penalty})
    team = Team(cfg, 2)
    team.start_goal(Goal("object", "unicorn"), 0.0, 100)
    poses = [Pose2D(0.0, 0.0, 0.0), Pose2D(0.0, 0.0, math.pi)]
    for t in range(steps):
        obs = [Observation(shoot(cfg, PILLARS, p)[0], p, 0.5 * t) for p in poses]
        results = team.step(obs)
        poses = [
            move(PILLARS, p, int(r.action), cfg.nav.forward_m, math.radians(cfg.nav.turn_deg), 0.32)
            for p, r in zip(poses, results, strict=True)
        ]
    return cfg, poses, [r.target for r in results]


def test_team_spreads_over_distinct_frontiers():
    cfg, poses, cells = _team_in_hall(0.6)
    assert math.dist(cells[0], cells[1]) >= cfg.allocator.separation_px  # targets 5 m or more apart
    assert math.hypot(poses[0].x - poses[1].x, poses[0].y - poses[1].y) > 3.0  # and they drive there


def test_without_the_separation_penalty_the_team_bunches():
    """The ablation that makes the test above mean something: the same scene, no penalty."""
    cfg, poses, cells = _team_in_hall(1.0)
    assert math.dist(cells[0], cells[1]) < cfg.allocator.separation_px  # both chase the same frontier
    assert math.hypot(poses[0].x - poses[1].x, poses[0].y - poses[1].y) < 1.0
