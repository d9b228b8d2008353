"""Scenes larger than any window picked in advance: a 64 m corridor run through the harness with the
Go1 profile (its old fixed map was 12 x 12 m), lifelong goals on all four sides of the start, and
the same decisions whether the map started as one large tile or grew in small ones."""

from __future__ import annotations

import gzip
import json
import math

import cv2
import numpy as np
import pytest
from helpers import closed_loop, make_cfg
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from edge.decision.actions import Action
from edge.decision.agent import Agent, Observation
from edge.decision.goals import Goal
from edge.demo.box_loop import drive
from edge.demo.boxworld import Box
from edge.demo.flat_demo import GOAL_ID, flat_scene
from edge.geometry.transforms import Pose2D
from sim_harness.cli import main
from sim_harness.episodes import write_split
from sim_harness.frames import map_to_hab_xz, yaw_to_quat
from sim_harness.generator import generate_episodes
from sim_harness.scene import FORMAT

CORRIDOR_M = 64.0


def _hab(x, y):
    return [round(v, 4) for v in map_to_hab_xz(x, y)]


def corridor_doc(length: float = CORRIDOR_M, half_width: float = 1.0) -> dict:
    """A straight corridor along map x from 0 to ``length`` with a chair at the far end and a
    plant every 8 m against alternating walls (scene bundle, Habitat coordinates)."""
    x0, x1, y0, y1 = 0.0, length, -half_width, half_width
    t = 0.12
    walls = [((x0, y0), (x1, y0)), ((x0, y1), (x1, y1)), ((x0, y0), (x0, y1)), ((x1, y0), (x1, y1))]
    objects = [(1, "chair", length - 0.8, 0.0, 0.5, 0.5, 0.9)]
    for k in range(1, int(length // 8)):
        side = y1 - 0.3 if k % 2 else y0 + 0.3
        objects.append((1 + k, "plant", 8.0 * k, side, 0.4, 0.4, 1.1))
    return {
        "format": FORMAT,
        "name": "corridor",
        "floor_y": 0.0,
        "ceiling_y": 2.6,
        "rooms": [{"name": "hallway", "polygon": [_hab(x0, y0), _hab(x1, y0), _hab(x1, y1), _hab(x0, y1)]}],
        "walls": [
            {"a": _hab(*a), "b": _hab(*b), "thickness": t, "height": 2.6, "color": [225, 222, 215]}
            for a, b in walls
        ],
        "objects": [
            {
                "id": i,
                "category": cat,
                "center": [_hab(cx, cy)[0], h / 2, _hab(cx, cy)[1]],
                "size": [sy, h, sx],
                "yaw": 0.0,
                "description": f"a {cat} in the corridor",
            }
            for i, cat, cx, cy, sx, sy, h in objects
        ],
    }


@pytest.fixture(scope="module")
def corridor_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("corridor")
    doc = corridor_doc()
    (root / "scenes").mkdir()
    (root / "scenes" / "corridor.scene.json.gz").write_bytes(gzip.compress(json.dumps(doc).encode(), mtime=0))
    content = generate_episodes(doc, seed=0, n_episodes=1, radius=0.32, agent_height=0.7, camera_height=0.45)
    content["episodes"][0].update(
        start_position=[*_hab(1.0, 0.0)[:1], 0.0, _hab(1.0, 0.0)[1]],
        start_rotation=yaw_to_quat(0.0),
        tasks=[["chair", "object", 1]],
    )
    top = write_split(root / "episodes", "long", {"corridor": content})
    out = root / "out"
    # go1 with the stop verified across views, as sim_goat has it: one spurious box on the way must not
    # end a 64 m drive (what this test is about is the map and the planner at that scale)
    profile = root / "go1_verified.yaml"
    profile.write_text("extends: go1\nverify:\n  enabled: true\n")
    args = ["--episodes", str(top), "--scenes", str(root / "scenes"), "--profile", str(profile)]
    code = main(["run", *args, "--max-steps", "420", "--out", str(out)])
    assert code == 0
    return out


def test_go1_finds_the_goal_at_the_far_end_of_a_64_m_corridor(corridor_run):
    rows = (corridor_run / "subtasks.csv").read_text().splitlines()
    header, row = rows[0].split(","), rows[1].split(",")
    rec = dict(zip(header, row, strict=True))
    assert rec["outcome"] == "success", rec
    assert float(rec["start_distance_m"]) > 55.0


def test_the_episode_picture_shows_the_whole_corridor_and_its_map(corridor_run):
    pics = list((corridor_run / "episodes").glob("*.png"))
    assert len(pics) == 1
    img = cv2.imread(str(pics[0]))
    h, w = img.shape[:2]
    assert w > 10 * (h / 2 - 26)  # the scene panel and the map panel: each ~66 x 3 m, one scale
    # The map panel (lower half) holds free space (white) along the whole corridor.
    lower = img[26 + (h - 26) // 2 :]
    white_cols = np.flatnonzero((lower == 255).all(axis=2).any(axis=0))
    assert white_cols.size and (white_cols.max() - white_cols.min()) > 0.9 * w


PLUS_ARM_M = 8.0  # beyond the old +-6 m window in every direction


def plus_world() -> tuple[list[Box], dict[str, Box]]:
    """Four 1.6 m wide corridors meeting at the origin, one goal object at the end of each arm."""
    a, hw, t, H = PLUS_ARM_M, 0.8, 0.1, 2.5
    boxes = [
        # east-west corridor walls (gaps for the north-south one)
        Box(-a, hw, 0, -hw, hw + t, H),
        Box(hw, hw, 0, a, hw + t, H),
        Box(-a, -hw - t, 0, -hw, -hw, H),
        Box(hw, -hw - t, 0, a, -hw, H),
        Box(-hw - t, hw, 0, -hw, a, H),
        Box(hw, hw, 0, hw + t, a, H),
        Box(-hw - t, -a, 0, -hw, -hw, H),
        Box(hw, -a, 0, hw + t, -hw, H),
        # end caps
        Box(a, -hw, 0, a + t, hw, H),
        Box(-a - t, -hw, 0, -a, hw, H),
        Box(-hw, a, 0, hw, a + t, H),
        Box(-hw, -a - t, 0, hw, -a, H),
    ]
    goals = {
        "chair": Box(a - 0.6, -0.25, 0, a - 0.1, 0.25, 0.9, id=11, label="chair"),
        "sofa": Box(-a + 0.1, -0.4, 0, -a + 0.9, 0.4, 0.8, id=12, label="sofa"),
        "table": Box(-0.4, a - 0.7, 0, 0.4, a - 0.1, 0.75, id=13, label="table"),
        "bed": Box(-0.5, -a + 0.1, 0, 0.5, -a + 0.9, 0.6, id=14, label="bed"),
    }
    return boxes + list(goals.values()), goals


def test_lifelong_goals_on_every_side_of_the_start_beyond_the_old_window():
    cfg = make_cfg("go1", **{"nav.max_steps": 260, "nav.max_wall_s": 10_000.0})
    boxes, goals = plus_world()
    agent = Agent(cfg)
    pose, stamp = Pose2D(0.0, 0.0, 0.0), 0.0
    for name in ("chair", "sofa", "bed"):  # east, then west, then south
        target = goals[name]
        agent.start_goal(Goal("object", name), stamp)
        rec = drive(agent, cfg, boxes, pose, target.id, 261, name, t0=stamp)
        pose, stamp = rec.poses[-1], rec.stamp
        assert rec.results[-1].action == Action.STOP, name
        d = math.hypot(
            max(target.xmin - pose.x, 0, pose.x - target.xmax),
            max(target.ymin - pose.y, 0, pose.y - target.ymax),
        )
        assert d <= cfg.nav.success_distance_m, (name, d)
    r0, r1, c0, c1 = agent.mapper.bounds
    assert (r1 - r0) * 0.05 > 14 and (c1 - c0) * 0.05 > 14  # the map grew past 12 m both ways


@pytest.fixture(scope="module")
def flat_observations():
    cfg = make_cfg("go1")
    agent = Agent(cfg)
    agent.start_goal(Goal("object", "chair"), 0.0)
    rec = drive(
        agent, cfg, flat_scene(), Pose2D(-3.0, -0.5, 0.0), GOAL_ID, 70, "chair", keep_observations=True
    )
    return cfg, rec.observations, [json.dumps(r.trace) for r in rec.results]


def _replay(cfg, observations: list[Observation]) -> list[str]:
    agent = Agent(cfg)
    agent.start_goal(Goal("object", "chair"), 0.0)
    return [json.dumps(agent.step(o).trace) for o in observations]


@settings(
    max_examples=4,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(tile=st.sampled_from([8, 16, 32, 128, 1024]))
def test_same_observations_same_decisions_whether_the_map_started_large_or_grew(flat_observations, tile):
    """1024-cell tiles: the first frame allocates one 51 x 51 m grid (a large map from the start);
    8-cell tiles: the map grows 40 cm at a time. Every decision and trace is identical."""
    _, observations, traces64 = flat_observations
    cfg = make_cfg("go1", **{"map.tile_cells": tile})
    assert _replay(cfg, observations) == traces64


def test_a_goal_beyond_the_hard_limit_is_unreachable_and_the_trace_says_so():
    cfg = make_cfg("go1", **{"map.max_extent_m": 12.0})  # +-6 m
    agent = Agent(cfg)
    agent.memory.remember("sofa", 20.0, 0.0, 0.9, 0)  # seen once, far beyond the limit
    agent.start_goal(Goal("object", "sofa"), 0.0)
    results, _ = closed_loop(agent, cfg, flat_scene(), Pose2D(-3.0, -0.5, 0.0), 999, max_steps=3)
    first = results[0].trace
    assert first["memory"]["dropped"].startswith("beyond the map's hard limit")
    assert first["mode"] == "explore" and agent.memory.entries == []


def test_an_agent_beyond_the_hard_limit_heads_back_without_crashing():
    cfg = make_cfg("go1", **{"map.max_extent_m": 8.0})  # +-4 m; the flat reaches x = 5
    agent = Agent(cfg)
    agent.start_goal(Goal("object", "unicorn"), 0.0)
    results, poses = closed_loop(agent, cfg, flat_scene(), Pose2D(4.5, -0.5, 0.0), 999, max_steps=12)
    assert results[0].trace["mode"] == "map_limit" and "heading back" in results[0].trace["map_limit"]
    assert any(abs(p.x) < 4.0 for p in poses)  # it came back inside
    assert all(r.action is not None for r in results)
