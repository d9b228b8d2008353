"""Stopping (``edge/decision/stopping.py``) without an Agent or a map: DistGate on a proposed STOP
(distance, projection, match score of the sightings near the agent), the judge's confirmation and
what a No leaves in the goal state, and the stop when nothing is left to explore."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import make_cfg

from edge.decision.actions import Action
from edge.decision.confirm import Refusal
from edge.decision.goals import Goal, GoalSession
from edge.decision.judge import JudgeAnswer, NoJudge
from edge.decision.questions import Questions
from edge.decision.state import GoalState, Observation, Target, bool_store
from edge.decision.stop_evidence import Sighting
from edge.decision.stopping import Stopping
from edge.geometry.transforms import Pose2D
from edge.mapping.frame import MapGeometry, intrinsics_from_config

HERE = Pose2D(0.025, 0.025, 0.0)
OBS = Observation(np.zeros((4, 4), np.float32), HERE, 7.0)


class Judge:
    """Answers every confirmation with P(Yes) ``p`` (None: no answer; ``stale``: an earlier id)."""

    def __init__(self, p=0.8, stale=False):
        self.p, self.stale, self.asked = p, stale, []
        self.last_status = "late"

    def judge(self, request):
        self.asked.append(request)
        if self.p is None:
            return None
        return JudgeAnswer(request.decision_id - self.stale, (), self.p)


def _setup(judge=None, **extra):
    """go1: DistGate 3 m, match threshold 0.5; confirmation on, P(Yes) >= 0.5 alone (no prior),
    a No holds for 50 steps, asked with at least 30 % of the budget (500 steps) left."""
    cfg = make_cfg("go1", **extra)
    geometry = MapGeometry.from_config(cfg.map)
    questions = Questions(judge or NoJudge(), 0, intrinsics_from_config(cfg), cfg.camera)
    replans = []
    stopping = Stopping(cfg, geometry.lattice, questions, lambda: replans.append(1))
    st = GoalState(GoalSession(Goal("object", "chair"), 0.0, 500, None), seen=bool_store(geometry))
    return stopping, st, replans


@pytest.mark.parametrize(
    ("proj", "sightings", "action", "reason"),
    [
        (None, [], Action.TURN_LEFT, "no_projection"),
        (1.0, [], Action.STOP, "ok"),
        (3.5, [], Action.TURN_LEFT, "too_far"),
        # A match score 0.4 (< 0.5) within 3 m of the agent: a wrong instance.
        (1.0, [Sighting(1.0, 0.0, 0.9, 0.4)], Action.TURN_LEFT, "low_match"),
        # The same 4 m away does not count; the best match near is what counts.
        (1.0, [Sighting(4.0, 0.0, 0.9, 0.4)], Action.STOP, "ok"),
        (1.0, [Sighting(1.0, 0.0, 0.9, 0.4), Sighting(0.5, 0.0, 0.9, 0.6)], Action.STOP, "ok"),
    ],
)
def test_distgate_on_a_proposed_stop(proj, sightings, action, reason):
    stopping, st, _ = _setup()
    st.sightings = sightings
    trace: dict = {}
    assert stopping.propose(st, HERE, trace, proj) == action
    assert trace["stop_gate"] == {"allowed": action == Action.STOP, "reason": reason}


def test_the_papers_distgate_ignores_the_match():
    """stop_gate.reject_low_match off (sim_goat_paper): the look-alike of the low_match case above stops."""
    stopping, st, _ = _setup(**{"stop_gate.reject_low_match": False})
    st.sightings = [Sighting(1.0, 0.0, 0.9, 0.4)]
    trace: dict = {}
    assert stopping.propose(st, HERE, trace, 1.0) == Action.STOP
    assert trace["stop_gate"] == {"allowed": True, "reason": "ok"}
    assert stopping.propose(st, HERE, {}, 3.5) == Action.TURN_LEFT  # distance still counts


def test_match_near_and_the_rejected_action():
    stopping, st, _ = _setup()
    st.sightings = [Sighting(1.0, 0.0, 0.9, 0.4), Sighting(2.0, 0.0, 0.9, None), Sighting(5.0, 0.0, 0.9, 0.9)]
    assert stopping.match_near(st, HERE) == 0.4
    assert stopping.match_near(st, None) is None  # nothing mapped yet
    assert stopping.match_near(st, Pose2D(8.0, 0.0, 0.0)) == 0.9  # 3 m from the third: within
    assert stopping.match_near(st, Pose2D(9.0, 0.0, 0.0)) is None  # none within 3 m
    forward, _, _ = _setup(**{"stop_gate.rejected_action": "forward"})
    assert forward.propose(st, None, {}, None) == Action.FORWARD


def test_a_no_holds_the_spot_off_and_replans():
    judge = Judge(p=0.2)
    stopping, st, replans = _setup(judge)
    st.session.steps, st.target = 12, Target((20, 0), "goal")
    st.sightings = [Sighting(1.0, 0.0, 0.7, None)] * 2
    trace: dict = {}
    assert stopping.confirm(st, OBS, (1.0, 0.0, 0.97), trace) == "no"
    assert trace["confirm"] == {
        "decision": 1,
        "xy": [1.0, 0.0],
        "p_yes": 0.2,
        "evidence": [1.0, 0.0, 0.0, pytest.approx(math.log(3.0)), 0.7],  # 2 sightings, no match
        "outcome": "refused",
    }
    assert st.refused == [Refusal(1.0, 0.0, 12 + 1 + 50)]
    assert st.target is None and st.force_eval == "stop refused" and replans == [1]
    assert dict(stopping.counts) == {"refused": 1}
    (request,) = judge.asked
    assert request.purpose == "confirm" and request.frontiers == () and request.frontier_xy == ((1.0, 0.0),)
    assert request.step == 12 and request.steps_left == 488 and request.stamp == 7.0


def test_a_yes_no_judge_no_answer_and_a_short_budget_all_stop():
    stopping, st, replans = _setup(Judge(p=0.8))
    trace: dict = {}
    assert stopping.confirm(st, OBS, (1.0, 0.0, 0.97), trace) == "yes"
    assert trace["confirm"]["outcome"] == "confirmed" and st.refused == [] and replans == []
    for judge, status in ((Judge(p=None), "late"), (Judge(stale=True), "stale"), (Judge(p=0.8), None)):
        stopping, st, _ = _setup(judge)
        if status is None:  # answered, but without a gate score
            judge.p = None
            judge.judge = lambda r: JudgeAnswer(r.decision_id, (), None)
            status = "no_gate"
        t: dict = {}
        assert stopping.confirm(st, OBS, (1.0, 0.0, 0.97), t) == "yes"
        assert t["confirm"] == {"decision": 1, "xy": [1.0, 0.0], "status": status, "outcome": "unanswered"}
    stopping, st, _ = _setup(Judge(p=0.1))
    st.session.steps = 400  # 100 of 500 left: less than 30 %
    t = {}
    assert stopping.confirm(st, OBS, (1.0, 0.0, 0.97), t) == "yes"
    assert t["confirm"] == {"xy": [1.0, 0.0], "outcome": "skipped", "steps_left": 100}
    assert dict(stopping.counts) == {"skipped": 1} and stopping.questions.decisions == 0
    none, st, _ = _setup()  # no judge: nothing asked, nothing traced
    t = {}
    assert none.confirm(st, OBS, (1.0, 0.0, 0.97), t) == "yes" and t == {}
    off, st, _ = _setup(Judge(p=0.1), **{"vlm.confirm_stops": False})
    assert off.confirm(st, OBS, (1.0, 0.0, 0.97), t) == "yes" and t == {}


def test_at_goal_a_refused_stop_is_no_action():
    stopping, st, _ = _setup(Judge(p=0.2))
    trace: dict = {"proj_dist": 0.97}
    assert stopping.at_goal(st, OBS, HERE, (1.0, 0.0, 0.97), trace) is None
    assert trace["stop_gate"]["allowed"] and trace["confirm"]["outcome"] == "refused"
    stopping, st, _ = _setup(Judge(p=0.9))
    assert stopping.at_goal(st, OBS, HERE, (1.0, 0.0, 0.97), {"proj_dist": 0.97}) == Action.STOP
    stopping, st, _ = _setup(Judge(p=0.9))
    st.sightings = [Sighting(1.0, 0.0, 0.9, 0.3)]  # DistGate refuses: the judge is not asked
    trace = {"proj_dist": 0.97}
    assert stopping.at_goal(st, OBS, HERE, (1.0, 0.0, 0.97), trace) == Action.TURN_LEFT
    assert "confirm" not in trace and stopping.questions.decisions == 0


def test_a_second_look_after_the_first_no():
    """vlm.confirm_second_look: the first No at a spot closes in and asks again (nothing held off);
    the second No there, or within confirm_radius_m (1 m) of it, holds it off as before."""
    from edge.decision.stopping import Closer

    judge = Judge(p=0.2)
    stopping, st, replans = _setup(judge, **{"vlm.confirm_second_look": True})
    trace: dict = {"proj_dist": 0.97}
    assert stopping.at_goal(st, OBS, HERE, (1.0, 0.0, 0.97), trace) == Closer((1.0, 0.0, 0.97))
    assert trace["confirm"]["outcome"] == "asked_again" and st.asked_again == [(1.0, 0.0)]
    assert st.refused == [] and replans == []
    trace = {"proj_dist": 0.6}
    assert stopping.at_goal(st, OBS, HERE, (1.5, 0.4, 0.6), trace) is None  # 0.64 m away: the same spot
    assert trace["confirm"]["outcome"] == "refused" and st.refused == [Refusal(1.5, 0.4, 51)]
    assert replans == [1] and dict(stopping.counts) == {"asked_again": 1, "refused": 1}
    # Another spot gets its own second look; a Yes on the second question stops.
    judge.p = 0.9
    assert stopping.confirm(st, OBS, (3.0, 0.0, 0.5), {}) == "yes"
    judge.p = 0.2
    assert stopping.confirm(st, OBS, (3.0, 0.0, 0.5), {}) == "again"
    judge.p = 0.9
    assert stopping.confirm(st, OBS, (3.0, 0.2, 0.5), {}) == "yes"
    # Where nothing is left to explore, the first No is a rejected stop (turn, then ask again).
    stopping, st, _ = _setup(Judge(p=0.2), **{"vlm.confirm_second_look": True})
    cands = (np.array([0]), np.array([20]))
    assert stopping.nothing_left(st, OBS, HERE, cands, {}) == Action.TURN_LEFT and st.refused == []
    assert stopping.nothing_left(st, OBS, HERE, cands, {}) == Action.TURN_LEFT and len(st.refused) == 1


def test_nothing_left_without_candidates_is_a_rejected_stop():
    stopping, st, _ = _setup(Judge(p=0.9))
    trace: dict = {}
    empty = (np.zeros(0, int), np.zeros(0, int))
    assert stopping.nothing_left(st, OBS, HERE, empty, trace) == Action.TURN_LEFT
    assert trace == {"proj_dist": None, "stop_gate": {"allowed": False, "reason": "no_projection"}}
    # A candidate at lattice (0, 20), centre (1.025, 0.025): 1.0 m away, confirmed.
    trace = {}
    cands = (np.array([0]), np.array([20]))
    assert stopping.nothing_left(st, OBS, HERE, cands, trace) == Action.STOP
    assert trace["proj_dist"] == pytest.approx(1.0) and trace["confirm"]["xy"] == pytest.approx(
        [1.025, 0.025]
    )
