"""The per-agent step in closed loop on box worlds: finding goals, DistGate, budgets, lifelong goals,
object memory, determinism, N = 1 parity, collision marking, judge hand-off and the baseline."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from helpers import closed_loop, level_cfg, make_cfg, shoot

from edge.config.schema import StopGateConfig
from edge.decision.actions import Action, action_towards
from edge.decision.agent import Agent, Observation
from edge.decision.goals import Goal, GoalSession
from edge.decision.judge import JudgeAnswer
from edge.decision.shared_map import SharedMap
from edge.decision.stop_gate import check_stop
from edge.demo.boxworld import Box, room_walls
from edge.demo.flat_demo import GOAL_ID, flat_scene
from edge.geometry.grid import GridSpec
from edge.geometry.transforms import Pose2D

START = Pose2D(-3.0, -0.5, 0.0)
CHAIR = Goal("object", "chair")


def _chair_distance(pose):
    chair = next(b for b in flat_scene() if b.id == GOAL_ID)
    dx = max(chair.xmin - pose.x, 0.0, pose.x - chair.xmax)
    dy = max(chair.ymin - pose.y, 0.0, pose.y - chair.ymax)
    return math.hypot(dx, dy)


@pytest.mark.parametrize("profile", ["go1", "sim_goat"])
def test_finds_the_chair_and_stops_within_the_stop_distance(profile):
    cfg = make_cfg(profile)
    agent = Agent(cfg)
    agent.start_goal(CHAIR, 0.0)
    results, poses = closed_loop(agent, cfg, flat_scene(), START, GOAL_ID, max_steps=150)
    last = results[-1]
    assert last.action == Action.STOP and last.status == "stopped"
    assert last.trace["stop_gate"] == {"allowed": True, "reason": "ok"}
    assert _chair_distance(poses[-1]) <= cfg.nav.stop_distance_m + 0.1
    assert last.trace["proj_dist"] <= cfg.nav.stop_distance_m + 0.05


def test_same_inputs_same_trace_twice():
    cfg = make_cfg("go1")
    traces = []
    for _ in range(2):
        agent = Agent(cfg)
        agent.start_goal(CHAIR, 0.0)
        results, _ = closed_loop(agent, cfg, flat_scene(), START, GOAL_ID, max_steps=60)
        traces.append(json.dumps([r.trace for r in results]))
    assert traces[0] == traces[1]


def test_one_agent_through_the_shared_map_is_the_single_agent():
    cfg = make_cfg("go1")
    a, b = Agent(cfg), Agent(cfg)
    a.start_goal(CHAIR, 0.0)
    b.start_goal(CHAIR, 0.0)
    pose = START
    from edge.demo.boxworld import move

    for t in range(30):
        depth, _ = shoot(cfg, flat_scene(), pose)
        obs = Observation(depth, pose, 0.5 * t, goal_detections=None)
        ra = a.step(obs)
        b.observe(obs)
        rb = b.decide(obs, SharedMap.from_mappers([b.mapper]), [])
        assert ra.action == rb.action and json.dumps(ra.trace) == json.dumps(rb.trace)
        pose = move(flat_scene(), pose, int(ra.action), 0.25, math.radians(30), cfg.nav.robot_radius_m)


def test_distgate_rules():
    patched, unpatched = StopGateConfig(), StopGateConfig(require_projection=False)
    assert check_stop(None, patched).reason == "no_projection" and not check_stop(None, patched).allowed
    assert check_stop(None, unpatched).allowed
    assert not check_stop(3.01, patched).allowed and check_stop(3.01, patched).reason == "too_far"
    assert check_stop(3.0, patched).allowed and check_stop(0.4, unpatched).allowed


def _closed_room():
    return room_walls(-1.5, -1.5, 1.5, 1.5)


def test_nothing_left_to_explore_stop_is_rejected_without_depth_evidence():
    cfg = level_cfg(**{"decision.revisit": False})
    agent = Agent(cfg)
    agent.start_goal(Goal("object", "unicorn"), 0.0)
    results, _ = closed_loop(agent, cfg, _closed_room(), Pose2D(0.0, 0.0, 0.0), 999, max_steps=40)
    rejected = [r for r in results if r.trace.get("nothing_to_explore")]
    assert rejected, "the agent should run out of frontiers in a closed room"
    assert all(r.action == Action.TURN_LEFT for r in rejected)
    assert all(r.trace["stop_gate"]["reason"] == "no_projection" for r in rejected)


def test_unpatched_gate_lets_the_blind_stop_through():
    cfg = level_cfg(**{"stop_gate.require_projection": False, "decision.revisit": False})
    agent = Agent(cfg)
    agent.start_goal(Goal("object", "unicorn"), 0.0)
    results, _ = closed_loop(agent, cfg, _closed_room(), Pose2D(0.0, 0.0, 0.0), 999, max_steps=40)
    assert results[-1].action == Action.STOP
    assert results[-1].trace["stop_gate"]["reason"] == "no_projection_allowed"


def test_with_nothing_unknown_left_the_agent_tours_what_this_goal_has_not_seen():
    cfg = level_cfg()
    agent = Agent(cfg)
    agent.start_goal(Goal("object", "unicorn"), 0.0)
    results, poses = closed_loop(agent, cfg, _closed_room(), Pose2D(0.0, 0.0, 0.0), 999, max_steps=60)
    kinds = [r.trace["eval"]["kind"] for r in results if "eval" in r.trace]
    assert kinds[0] == "frontier" and "revisit" in kinds
    assert not any(r.trace.get("nothing_to_explore") for r in results)
    assert all(r.action != Action.STOP for r in results)
    assert len({(round(p.x, 2), round(p.y, 2)) for p in poses}) > 3  # it keeps moving, not spinning


def test_step_budget_ends_the_goal_without_a_stop():
    cfg = make_cfg("go1")
    agent = Agent(cfg)
    agent.start_goal(CHAIR, 0.0, max_steps=3)
    results, _ = closed_loop(agent, cfg, flat_scene(), START, GOAL_ID, max_steps=10)
    assert [r.action is None for r in results] == [False, False, False, True]
    assert results[-1].status == "budget_exhausted:step_budget"


def test_wall_clock_budget_uses_observation_stamps():
    session = GoalSession(CHAIR, start_stamp=100.0, max_steps=300, max_wall_s=600.0)
    assert session.exhausted(699.9) is None
    assert session.exhausted(700.0) == "wall_clock"


def test_goal_switch_keeps_maps_and_resets_goal_state():
    cfg = make_cfg("go1")
    agent = Agent(cfg)
    agent.start_goal(CHAIR, 0.0)
    closed_loop(agent, cfg, flat_scene(), START, GOAL_ID, max_steps=150)
    _, before = agent.mapper.export_state()
    assert agent.mapper.goals.candidate_cells()[0].size
    agent.start_goal(Goal("object", "sofa"), 75.0)
    _, after = agent.mapper.export_state()
    for name in before:
        if not name.startswith("goals."):
            assert np.array_equal(before[name], after[name]), name
    assert after["goals.keys"].shape[0] == 0 and not agent.mapper.goals.candidate_cells()[0].size
    assert agent.state.target is None and agent.state.session.steps == 0


def test_object_memory_drives_straight_to_a_seen_object():
    cfg = make_cfg("go1")
    scene = flat_scene()
    sofa = next(b for b in scene if b.label == "sofa")
    agent = Agent(cfg)
    agent.start_goal(CHAIR, 0.0)
    closed_loop(agent, cfg, scene, START, GOAL_ID, max_steps=150, others=[(sofa.id, "sofa")])
    assert any(e.label == "sofa" for e in agent.memory.entries)
    agent.start_goal(Goal("object", "sofa"), 100.0)
    pose = Pose2D(1.0, -1.0, math.pi)  # facing away from the sofa
    results, _ = closed_loop(agent, cfg, scene, pose, sofa.id, max_steps=80, t0=100.0)
    modes = [r.trace.get("mode") for r in results]
    assert modes[0] == "memory"
    assert "goal" in modes and "explore" not in modes[: modes.index("goal")]
    assert results[-1].action == Action.STOP


def test_memory_off_reproduces_the_paper_exploration():
    cfg = make_cfg("go1", **{"memory.enabled": False})
    agent = Agent(cfg)
    assert agent.memory is None
    agent.start_goal(Goal("object", "sofa"), 0.0)
    results, _ = closed_loop(agent, cfg, flat_scene(), START, 6, max_steps=5)
    assert results[0].trace["mode"] == "explore"


def test_collision_marks_an_obstacle_ahead():
    cfg = level_cfg()
    agent = Agent(cfg)
    agent.start_goal(CHAIR, 0.0)
    blank = np.zeros((cfg.camera.height, cfg.camera.width), np.float32)  # depth saw nothing (glass)
    pose = Pose2D(0.0, 0.0, 0.0)
    agent._last_action = Action.FORWARD
    agent._last_pose = pose  # a FORWARD that did not move
    agent.observe(Observation(blank, pose, 0.0))
    crop = SharedMap.from_mappers([agent.mapper]).crop(GridSpec.from_config(cfg.map).bounds)
    r, c = (int(v) for v in crop.grid.world_to_cell(0.32 + 0.05, 0.0))
    planning = agent.motion.obstacles(crop)
    assert planning[r, c] and not crop.obstacle[r, c]  # the agent's own mark
    behind = tuple(int(v) for v in crop.grid.world_to_cell(-0.5, 0.0))
    assert not planning[behind]
    agent.motion.forget_marks_near(crop.grid.to_lattice(r, c), 1.0)
    assert not agent.motion.obstacles(crop)[r, c]


class ScriptedJudge:
    """A judge that prefers the last frontier, optionally answering a stale decision id."""

    def __init__(self, stale=False, gate=0.9):
        self.stale, self.gate, self.requests = stale, gate, []

    def judge(self, request):
        self.requests.append(request)
        n = len(request.frontiers)
        p = tuple(1.0 if i == n - 1 else 0.0 for i in range(n))
        return JudgeAnswer(request.decision_id - (1 if self.stale else 0), p, self.gate)


def _first_eval(cfg, judge=None):
    agent = Agent(cfg, judge=judge)
    agent.start_goal(Goal("object", "unicorn"), 0.0)
    results, _ = closed_loop(agent, cfg, flat_scene(), START, 999, max_steps=1)
    return results[0].trace["eval"]


def test_judge_answer_enters_the_blend_and_the_trace():
    judge = ScriptedJudge()
    ev = _first_eval(make_cfg("go1"), judge)
    assert ev["scoring"] == "vlm" and ev["gate"] == 0.9
    fr = ev["frontiers"]
    assert fr[-1]["p_vlm"] == 1.0 and all(f["p_vlm"] == 0.0 for f in fr[:-1])
    for f in fr:
        assert f["s"] == pytest.approx(0.5 * f["p_vlm"] + 0.5 * f["ucb_norm"])
        assert f["ucb"] == pytest.approx(f["mu"] + 1.7 * math.sqrt(f["var"]))
    assert judge.requests[0].goal == Goal("object", "unicorn")


def test_stale_judge_answer_is_never_applied():
    ev = _first_eval(make_cfg("go1"), ScriptedJudge(stale=True))
    assert ev["scoring"] == "ucb_only:stale"
    assert all(f["p_vlm"] == 0.0 for f in ev["frontiers"])


def test_without_a_judge_the_trace_says_ucb_only():
    ev = _first_eval(make_cfg("go1"))
    assert ev["scoring"] == "ucb_only:no_judge"
    assert ev["reason"] == "no previous target"


def test_nearest_frontier_baseline_takes_the_closest():
    ev = _first_eval(make_cfg("go1", **{"decision.policy": "nearest_frontier"}))
    dists = [f["dist"] for f in ev["frontiers"]]
    assert ev["policy"] == "nearest_frontier" and ev["choice"] == int(np.argmin(dists))


def test_decide_before_a_goal_is_an_error():
    cfg = level_cfg()
    agent = Agent(cfg)
    depth, _ = shoot(cfg, [Box(2.0, -1, 0, 2.1, 1, 2)])
    with pytest.raises(RuntimeError, match="before start_goal"):
        agent.step(Observation(depth, Pose2D(0.0, 0.0, 0.0), 0.0))


@pytest.mark.parametrize(
    ("yaw", "bearing", "expected"),
    [
        (0.0, 0.0, Action.FORWARD),
        (0.0, math.radians(14), Action.FORWARD),
        (0.0, math.radians(16), Action.TURN_LEFT),
        (0.0, math.radians(-16), Action.TURN_RIGHT),
        (math.pi, -math.pi + 0.1, Action.FORWARD),
    ],
)
def test_turn_until_within_half_a_turn(yaw, bearing, expected):
    assert action_towards(yaw, bearing, math.radians(30)) == expected


def test_look_around_turns_in_place_first_and_yields_to_a_goal_in_view():
    """``decision.look_around_steps`` K: the first K actions of a goal are TURN_LEFT in place while
    nothing is there to drive to; a goal that comes into view during the turn ends it early."""
    cfg = make_cfg("sim_goat", **{"decision.look_around_steps": 11})
    agent = Agent(cfg)
    agent.start_goal(Goal("object", "unicorn"), 0.0)  # never detected: the whole turn
    results, poses = closed_loop(agent, cfg, flat_scene(), START, goal_id=999, max_steps=14)
    assert [r.trace.get("look_around") for r in results[:12]] == [*range(1, 12), None]
    assert all(r.action == Action.TURN_LEFT for r in results[:11])
    assert {(p.x, p.y) for p in poses[:12]} == {(START.x, START.y)}  # in place
    assert results[11].trace["mode"] == "explore"

    behind = Pose2D(1.5, -1.45, math.pi)  # the chair 1.5 m behind the camera
    steps = {}
    for k in (11, 0):
        c = make_cfg("sim_goat", **{"decision.look_around_steps": k})
        agent = Agent(c)
        agent.start_goal(CHAIR, 0.0)
        results, poses = closed_loop(agent, c, flat_scene(), behind, GOAL_ID, max_steps=150)
        assert results[-1].action == Action.STOP and _chair_distance(poses[-1]) <= c.nav.stop_distance_m + 0.1
        steps[k] = len(results)
        if k:
            turned = [r.trace["look_around"] for r in results if "look_around" in r.trace]
            assert turned == list(range(1, len(turned) + 1)) and 0 < len(turned) < 11  # cut short
            assert results[len(turned)].trace["mode"] == "goal"
    assert steps[11] < steps[0]  # 11 against 49 steps: it turned to the chair instead of exploring away

    off = make_cfg("sim_goat")
    agent = Agent(off)
    agent.start_goal(Goal("object", "unicorn"), 0.0)
    results, _ = closed_loop(agent, off, flat_scene(), START, goal_id=999, max_steps=3)
    assert not any("look_around" in r.trace for r in results)  # 0 (the default): the paper's start


def test_a_candidate_only_a_peer_sees_is_not_the_agents_own():
    """``_own_candidate``: what ``verify.peer_views`` keys on. The agent that saw the chair owns its
    candidate on any shared map; a peer that saw nothing finds it on the shared map only."""
    cfg = make_cfg("sim_goat")
    seer, blind = Agent(cfg), Agent(cfg)
    for a in (seer, blind):
        a.start_goal(CHAIR, 0.0)
    closed_loop(seer, cfg, flat_scene(), Pose2D(1.5, -1.45, 0.0), GOAL_ID, max_steps=3)
    assert seer.mapper.candidate_cells()[0].size and not blind.mapper.candidate_cells()[0].size
    near = SharedMap.from_mappers([seer.mapper]).nearest_candidate(1.5, -1.45)
    assert seer._own_candidate(near, SharedMap.from_mappers([seer.mapper, blind.mapper]))
    assert not blind._own_candidate(near, SharedMap.from_mappers([blind.mapper, seer.mapper]))
    assert blind._own_candidate(near, SharedMap.from_mappers([blind.mapper]))  # alone: every candidate
