"""Exploration (``edge/decision/exploration.py``) on hand-drawn maps, without an Agent: when an
evaluation is due, the frontiers found and filtered, the target chosen and followed, what a
reached, unreachable or blocked target leaves behind, nothing left to explore, and the question
put to the judge."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import hand_map, make_cfg

from edge.decision.actions import Action
from edge.decision.exploration import Exploration
from edge.decision.goals import Goal, GoalSession
from edge.decision.judge import JudgeAnswer, NoJudge
from edge.decision.late import LateAnswers
from edge.decision.motion import Motion
from edge.decision.questions import Questions
from edge.decision.state import GoalState, Observation, Target, bool_store, point
from edge.geometry.transforms import Pose2D
from edge.mapping.frame import intrinsics_from_config

RES = 0.05
ROOM = (-20, 20, -20, 40)  # rows (y) -1 .. 1 m, cols (x) -1 .. 2 m, all explored
WALLS = [(-20, -17, -20, 40), (17, 20, -20, 40), (-20, 20, -20, -17), (-20, 20, 36, 40)]
GAP = (-8, 8, 36, 40)  # a 0.8 m gap in the east wall: the one frontier, at col 39 (unknown beyond)
BOX = [(-6, -4, -6, 7), (5, 7, -6, 7), (-6, 7, -6, -4), (-6, 7, 5, 7)]  # walls around (0, 0)


def _at(row, col, yaw=0.0):
    return Pose2D((col + 0.5) * RES, (row + 0.5) * RES, yaw)


def _setup(gap=True, judge=None, walls=(), **extra):
    """go1 (FORWARD 0.25 m, stop threshold 3 cells, re-identification within 30 cells) in ROOM."""
    cfg = make_cfg("go1", **extra)
    obstacle = np.zeros((ROOM[1] - ROOM[0], ROOM[3] - ROOM[2]), bool)
    for r0, r1, c0, c1 in [*WALLS, *walls]:
        obstacle[r0 - ROOM[0] : r1 - ROOM[0], c0 - ROOM[2] : c1 - ROOM[2]] = True
    if gap:
        r0, r1, c0, c1 = GAP
        obstacle[r0 - ROOM[0] : r1 - ROOM[0], c0 - ROOM[2] : c1 - ROOM[2]] = False
    mapper, shared = hand_map(cfg, ROOM, obstacle)
    motion = Motion(cfg, mapper.grid, mapper.geometry)
    questions = Questions(judge or NoJudge(), 0, intrinsics_from_config(cfg), cfg.camera)
    late = LateAnswers(questions.judge, False, cfg.vlm.late_match_px)
    exploration = Exploration(cfg, mapper.grid, motion, questions, late)
    st = GoalState(GoalSession(Goal("object", "unicorn"), 0.0, 500, None), seen=bool_store(mapper.geometry))
    return exploration, st, shared


def _obs(pose):
    return Observation(np.zeros((4, 4), np.float32), pose, 3.0)


def test_when_an_evaluation_is_due():
    ex, st, shared = _setup()
    assert ex.eval_due(st, shared) == "no target"
    st.target = Target((0, 37), "goal")
    assert ex.eval_due(st, shared) == "no target"  # goal targets are pursuit's
    st.target = Target((0, 37), "frontier")
    assert ex.eval_due(st, shared) == "interval"  # never evaluated
    st.last_eval, st.session.steps = 0, 24
    assert ex.eval_due(st, shared) is None  # the gap is within 30 cells of it: still a frontier
    st.session.steps = 25
    assert ex.eval_due(st, shared) == "interval"  # allocator.reeval_interval_steps
    st.session.steps = 10
    st.target = Target((0, 0), "frontier")  # 36 cells from the gap: nothing there any more
    assert ex.eval_due(st, shared) == "target vanished"
    st.force_eval = "target reached"
    assert ex.eval_due(st, shared) == "target reached"


def test_the_one_frontier_is_chosen_and_followed():
    ex, st, shared = _setup()
    trace: dict = {}
    pose = _at(0, 0)
    assert ex.explore(st, _obs(pose), (0, 0), shared, [], trace, blocked=False) == Action.FORWARD
    ev = trace["eval"]
    assert trace["mode"] == "explore" and ev["due"] == "no target" and ev["kind"] == "frontier"
    assert ev["n_frontiers"] == 1 and ev["choice"] == 0 and ev["scoring"] == "ucb_only:no_judge"
    (f,) = ev["frontiers"]
    assert f["anchor"][1] == 39 and -8 <= f["anchor"][0] < 8  # on the gap's unknown side
    assert st.target == Target(tuple(f["anchor"]), "frontier", pytest.approx(f["s_alloc"]))
    assert st.last_eval == 0 and st.force_eval is None and ev["peers"] == []
    assert trace["plan"]["stg"] == [0, 5] and "vlm" not in ev  # no judge: nothing asked
    again: dict = {}  # not due: the target is followed without a new evaluation
    ex.explore(st, _obs(_at(0, 5)), (0, 5), shared, [], again, blocked=False)
    assert "eval" not in again and again["plan"]["stg"] == [0, 10]


def test_a_blocked_forward_next_to_the_target_blacklists_it():
    ex, st, shared = _setup()
    st.target, st.last_eval = Target((0, 37), "frontier"), 0
    trace: dict = {}
    # 4 cells (0.2 m) from it, the last FORWARD blocked: the plan would not change, given up; the
    # gap's frontier lies within 30 cells of the blacklisted cell, so nothing is left.
    assert ex.explore(st, _obs(_at(0, 33)), (0, 33), shared, [], trace, blocked=True) is None
    assert st.blacklist == [(0, 37)] and st.target is None
    assert trace["eval"]["due"] == "target blocked" and trace["eval"]["n_frontiers"] == 0
    assert trace["eval"]["kind"] == "revisit" and trace["nothing_to_explore"] is True
    st.blacklist, st.target = [], Target((0, 37), "frontier")
    free: dict = {}
    assert ex.explore(st, _obs(_at(0, 33)), (0, 33), shared, [], free, blocked=False) == Action.FORWARD
    assert "eval" not in free


def test_a_reached_frontier_is_exhausted_and_an_unreachable_one_blacklisted():
    ex, st, shared = _setup()
    st.target, st.last_eval = Target((0, 38), "frontier"), 0
    trace: dict = {}
    # One cell from it (within the stop threshold): reached, and not chosen again for this goal;
    # the re-evaluation finds only it (the gap's frontier), so nothing is left.
    assert ex.explore(st, _obs(_at(0, 37)), (0, 37), shared, [], trace, blocked=False) is None
    assert st.exhausted == [(0, 38)] and trace["eval"]["due"] == "target reached"
    ex, st, shared = _setup(walls=BOX)
    st.target, st.last_eval = Target((0, 38), "frontier"), 0
    trace = {}
    assert ex.explore(st, _obs(_at(0, 0)), (0, 0), shared, [], trace, blocked=False) is None
    assert st.blacklist == [(0, 38)] and trace["eval"]["due"] == "target unreachable"
    assert trace["eval"]["n_frontiers"] == 0 and trace["nothing_to_explore"] is True


def test_a_sealed_room_leaves_nothing_to_explore():
    ex, st, shared = _setup(gap=False, **{"decision.revisit": False})
    trace: dict = {}
    assert ex.explore(st, _obs(_at(0, 0)), (0, 0), shared, [], trace, blocked=False) is None
    assert trace["nothing_to_explore"] is True and trace["eval"]["n_frontiers"] == 0
    assert trace["eval"]["kind"] == "frontier" and st.target is None


def test_the_nearest_frontier_policy_and_the_blacklist():
    ex, st, shared = _setup(**{"decision.policy": "nearest_frontier"})
    trace: dict = {}
    ex.explore(st, _obs(_at(0, 0)), (0, 0), shared, [], trace, blocked=False)
    ev = trace["eval"]
    assert ev["policy"] == "nearest_frontier" and ev["choice"] == 0
    assert st.target.score == -ev["frontiers"][0]["dist"]
    crop = shared.crop(ex.motion.region(shared, point((0, 0))))  # ROOM and 10 cells of unknown around
    reach = ex.motion.reach(crop, (0, 0), 1)
    (found,) = ex.frontiers(st, crop.free, crop.unknown, reach, crop, "frontier")
    r, c = found.anchor
    st.blacklist = [(r, c - 31)]  # 31 cells away: beyond the re-identification radius (30)
    assert ex.frontiers(st, crop.free, crop.unknown, reach, crop, "frontier") == [found]
    st.blacklist = [(r, c - 29)]  # within it: the same frontier, not chosen again
    assert ex.frontiers(st, crop.free, crop.unknown, reach, crop, "frontier") == []
    st.blacklist, st.exhausted = [], [(r, c - 29)]
    assert ex.frontiers(st, crop.free, crop.unknown, reach, crop, "frontier") == []
    assert ex.frontiers(st, crop.free, crop.unknown, reach, crop, "revisit") != []  # not for revisits


class Judge:
    def __init__(self, stale=False):
        self.stale, self.requests, self.last_status, self.last_detail = stale, [], "ok", {"marked": [0]}

    def judge(self, request):
        self.requests.append(request)
        return JudgeAnswer(request.decision_id - self.stale, (1.0,) * len(request.frontiers), 0.9)


def test_the_question_to_the_judge():
    judge = Judge()
    ex, st, shared = _setup(judge=judge)
    trace: dict = {}
    ex.explore(st, _obs(_at(0, 0)), (0, 0), shared, [], trace, blocked=False)
    (request,) = judge.requests
    assert request.decision_id == 1 and request.purpose == "explore" and len(request.frontiers) == 1
    r, c = request.frontiers[0].anchor  # lattice: the map frame's centre of the anchor cell
    assert c == 39 and request.frontier_xy[0] == pytest.approx(((c + 0.5) * RES, (r + 0.5) * RES))
    assert request.detections == ()
    occ = request.occupancy  # the crop the frontiers were found in: 1 obstacle, 0 free, -1 unknown
    assert occ.dtype == np.int8 and set(np.unique(occ).tolist()) == {-1, 0, 1}
    assert trace["eval"]["scoring"] == "vlm" and trace["eval"]["vlm"] == {"marked": [0]}
    stale = Judge(stale=True)
    ex, st, shared = _setup(judge=stale)
    crop = shared.crop(ex.motion.region(shared, point((0, 0))))
    frontiers = ex.frontiers(st, crop.free, crop.unknown, ex.motion.reach(crop, (0, 0), 1), crop, "frontier")
    assert ex.ask_judge(st, _obs(_at(0, 0)), frontiers, crop, None) == (None, "stale")
    assert ex.questions.decisions == 1
    ex, st, shared = _setup()
    assert ex.ask_judge(st, _obs(_at(0, 0)), frontiers, crop, None) == (None, "no_judge")
    assert ex.questions.decisions == 0
