"""Stop confirmation (``vlm.confirm_stops``): the judge is asked before a STOP; a No holds that spot
off and the robot goes on to the real goal; no answer stops as without the check."""

from __future__ import annotations

import math
from itertools import pairwise

import numpy as np
import pytest
from helpers import make_cfg
from hypothesis import given, settings
from hypothesis import strategies as hs

from edge.decision.actions import Action
from edge.decision.agent import Agent, Observation
from edge.decision.confirm import Refusal, away_from, held_spots
from edge.decision.goals import Goal
from edge.decision.judge import JudgeAnswer
from edge.decision.stop_evidence import Sighting, features, posterior
from edge.demo.box_loop import drive
from edge.demo.boxworld import Box
from edge.demo.flat_demo import GOAL_ID, box_distance, flat_scene
from edge.geometry.transforms import Pose2D

START = Pose2D(-3.0, -0.5, 0.0)
LOOKALIKE = Box(-1.8, -1.4, 0.0, -1.3, -0.9, 0.9, id=9, label="chair")  # in the first room, in view at once


def _chair():
    return next(b for b in flat_scene() if b.id == GOAL_ID)


class ConfirmJudge:
    """Answers stop confirmations from the box world's truth (Yes within 0.5 m of the chair), or
    with ``fixed``; frontier decisions get no answer (UCB alone)."""

    def __init__(self, fixed=None):
        self.fixed, self.asked = fixed, []
        self.last_status = "idle"

    def judge(self, request):
        if request.purpose != "confirm":
            self.last_status = "late"
            return None
        self.asked.append(request)
        x, y = request.frontier_xy[0]
        on = box_distance(_chair(), x, y) <= 0.5
        if self.fixed == "none":
            self.last_status = "late"
            return None
        p = self.fixed if self.fixed is not None else (0.9 if on else 0.1)
        self.last_status = "ok"
        return JudgeAnswer(request.decision_id, (), p)


def _run(judge, confirm=True, steps=400, **extra):
    """P(Yes) alone decides (no detector prior, threshold 0.5) unless ``extra`` says otherwise."""
    plain = {"vlm.confirm_prior": [0.0] * 5, "vlm.confirm_threshold": 0.5}
    cfg = make_cfg("sim_goat", **{"vlm.confirm_stops": confirm, **plain, **extra})
    agent = Agent(cfg, judge=judge)
    agent.start_goal(Goal("object", "chair"), 0.0)
    rec = drive(agent, cfg, [*flat_scene(), LOOKALIKE], START, (GOAL_ID, LOOKALIKE.id), steps, label="chair")
    return agent, rec


def test_a_refused_look_alike_is_left_for_the_real_goal():
    judge = ConfirmJudge()
    agent, rec = _run(judge)
    last, pose = rec.results[-1], rec.poses[-1]
    assert last.action == Action.STOP
    assert box_distance(_chair(), pose.x, pose.y) <= 1.0  # at the real chair
    confirms = [r.trace["confirm"] for r in rec.results if "confirm" in r.trace]
    # Refused at the look-alike (again each time its hold of 50 steps ran out and it was still the
    # nearest candidate), confirmed at the chair.
    outcomes = [c["outcome"] for c in confirms]
    assert outcomes[-1] == "confirmed" and set(outcomes[:-1]) == {"refused"} and len(outcomes) >= 2
    for c in confirms[:-1]:
        assert box_distance(LOOKALIKE, *c["xy"]) <= 0.3 and c["p_yes"] == 0.1
    steps = [r.trace["step"] for r in rec.results if "confirm" in r.trace]
    assert all(b - a > 50 for a, b in pairwise(steps[:-1]))  # refusals: once a hold ends
    assert (
        last.trace["confirm"]["p_yes"] == 0.9 and box_distance(_chair(), *last.trace["confirm"]["xy"]) <= 0.3
    )
    assert dict(agent.confirm_counts) == {"refused": len(outcomes) - 1, "confirmed": 1}
    # The step of a refusal neither stops nor keeps driving to the look-alike's cells.
    k = next(i for i, r in enumerate(rec.results) if "confirm" in r.trace)
    assert rec.results[k].trace["mode"] != "goal" and rec.results[k].action != Action.STOP


def test_without_the_check_it_stops_at_the_look_alike():
    judge = ConfirmJudge()
    _, rec = _run(judge, confirm=False)
    pose = rec.poses[-1]
    assert rec.results[-1].action == Action.STOP and box_distance(LOOKALIKE, pose.x, pose.y) <= 1.0
    assert judge.asked == [] and all("confirm" not in r.trace for r in rec.results)


def test_no_answer_stops_as_without_the_check():
    judge = ConfirmJudge(fixed="none")
    agent, rec = _run(judge)
    pose, last = rec.poses[-1], rec.results[-1]
    assert last.action == Action.STOP and box_distance(LOOKALIKE, pose.x, pose.y) <= 1.0
    assert last.trace["confirm"] == {
        "decision": agent.decisions,
        "xy": last.trace["confirm"]["xy"],
        "status": "late",
        "outcome": "unanswered",
    }
    assert len(judge.asked) == 1 and judge.asked[0].frontiers == () and judge.asked[0].rgb is None


def test_the_threshold_decides_and_a_refusal_expires():
    # P(Yes) 0.4 everywhere: refused at 0.5, confirmed at 0.3.
    _, rec = _run(ConfirmJudge(fixed=0.4), **{"vlm.confirm_threshold": 0.3})
    assert rec.results[-1].trace["confirm"]["outcome"] == "confirmed"
    # Refused everywhere with a short hold: the look-alike is asked about again once the hold ends.
    judge = ConfirmJudge(fixed=0.4)
    agent, rec = _run(judge, steps=200, **{"vlm.confirm_hold_steps": 10})
    steps = [r.trace["step"] for r in rec.results if "confirm" in r.trace]
    near_lookalike = [box_distance(LOOKALIKE, *r.frontier_xy[0]) <= 0.3 for r in judge.asked]
    assert sum(near_lookalike) >= 2 and all(b - a > 10 for a, b in pairwise(steps))
    assert rec.results[-1].action != Action.STOP and agent.confirm_counts["refused"] == len(steps)


def test_with_few_steps_left_it_stops_without_asking():
    judge = ConfirmJudge()
    agent, rec = _run(judge, **{"vlm.confirm_min_budget_left": 1.0})
    last, pose = rec.results[-1], rec.poses[-1]
    assert last.action == Action.STOP and box_distance(LOOKALIKE, pose.x, pose.y) <= 1.0
    assert (
        last.trace["confirm"]["outcome"] == "skipped"
        and last.trace["confirm"]["steps_left"] == 500 - last.trace["step"]
    )
    assert judge.asked == [] and dict(agent.confirm_counts) == {"skipped": 1}


@settings(max_examples=200, deadline=None)
@given(
    hs.lists(hs.tuples(hs.floats(-5, 5), hs.floats(-5, 5), hs.integers(0, 100)), max_size=4),
    hs.integers(0, 100),
    hs.floats(0.0, 2.0),
    hs.floats(-6, 6),
    hs.floats(-6, 6),
)
def test_held_spots_and_away_from(refusals, step, radius, x, y):
    rs = [Refusal(a, b, u) for a, b, u in refusals]
    spots = held_spots(rs, step)
    assert spots == [(r.x, r.y) for r in rs if step < r.until_step]
    keep = bool(away_from(np.array([x]), np.array([y]), spots, radius)[0])
    assert keep == all(math.hypot(x - sx, y - sy) > radius for sx, sy in spots)


def test_away_from_by_hand():
    xs, ys = np.array([[0.0, 1.0], [2.0, 3.0]]), np.zeros((2, 2))
    np.testing.assert_array_equal(away_from(xs, ys, [(0.0, 0.0)], 1.0), [[False, False], [True, True]])
    np.testing.assert_array_equal(away_from(xs, ys, [], 1.0), np.ones((2, 2), bool))
    with pytest.raises(ValueError):
        away_from(np.zeros(2), np.zeros(3), [(0.0, 0.0)], 1.0)


@pytest.mark.parametrize(
    ("p_yes", "asked_before", "expected"),
    [(0.9, False, "STOP"), (0.1, False, "TURN_LEFT"), (0.9, True, "TURN_LEFT")],
)
def test_a_stop_with_nothing_left_to_explore_is_confirmed_too(p_yes, asked_before, expected):
    """The DistGate fallback when no frontier is left asks like any other stop, and never asks a
    second question in a step whose stop was just refused."""
    judge = ConfirmJudge(fixed=p_yes)
    cfg = make_cfg("sim_goat", **{"vlm.confirm_prior": [0.0] * 5, "vlm.confirm_threshold": 0.5})
    agent = Agent(cfg, judge=judge)
    agent.start_goal(Goal("object", "chair"), 0.0)
    pose = Pose2D(0.0, 0.0, 0.0)
    obs = Observation(np.zeros((4, 4), np.float32), pose, 0.0)
    cell = agent.grid.world_to_lattice(1.0, 0.0)
    cands = (np.atleast_1d(cell[0]), np.atleast_1d(cell[1]))
    trace = {"confirm": {"outcome": "refused"}} if asked_before else {}
    assert agent.stopping.nothing_left(agent.state, obs, None, cands, trace).name == expected
    assert trace["proj_dist"] == pytest.approx(1.0, abs=0.05) and trace["stop_gate"]["allowed"]
    assert len(judge.asked) == (0 if asked_before else 1)


def test_stop_evidence_features_and_posterior_by_hand():
    s = [Sighting(1.0, 0.0, 0.7, 0.8), Sighting(1.2, 0.0, 0.9, None), Sighting(3.0, 0.0, 0.95, 0.99)]
    # Within 1 m of (1, 0): the first two; one match (0.8), two sightings, best confidence 0.9.
    assert features(s, 1.0, 0.0, 1.0) == pytest.approx((1.0, 1.0, 0.8, math.log(3.0), 0.9))
    assert features(s, 1.2, 0.0, 0.1) == pytest.approx((1.0, 0.0, 0.0, math.log(2.0), 0.9))  # no match
    assert features(s, -5.0, 0.0, 1.0) == (1.0, 0.0, 0.0, 0.0, 0.0)  # nobody saw it: the bias only
    # logit(0.6) = 0.405; + (-1.5) + 1 * log(7) = 0.851 -> 0.701.
    f = (1.0, 0.0, 0.0, math.log(7.0), 0.0)
    assert posterior(0.6, f, (-1.5, 0.0, 0.0, 1.0, 0.0)) == pytest.approx(
        1 / (1 + math.exp(-0.8514)), abs=1e-4
    )
    assert posterior(0.6, f, (0.0,) * 5) == pytest.approx(0.6)
    assert 0.0 < posterior(0.0, f, (0.0,) * 5) < 1e-5 and posterior(1.0, f, (0.0,) * 5) > 1 - 1e-5
    with pytest.raises(ValueError, match="non-finite logit"):  # never a silent confident Yes
        posterior(0.6, f, (math.nan, 0.0, 0.0, 0.0, 0.0))


@settings(max_examples=200, deadline=None)
@given(hs.floats(0.001, 0.999), hs.lists(hs.floats(-3, 3), min_size=5, max_size=5), hs.floats(0, 1))
def test_more_evidence_never_lowers_the_posterior(p, w, extra):
    """The posterior is monotone in P(Yes), and in each feature in the direction of its weight."""
    f = (1.0, 1.0, 0.7, 1.0, 0.8)
    base = posterior(p, f, tuple(w))
    assert posterior(min(p + 0.0005, 0.9995), f, tuple(w)) >= base
    k = 3  # log(1 + sightings)
    more = tuple(v + extra if i == k else v for i, v in enumerate(f))
    assert (posterior(p, more, tuple(w)) >= base) == (w[k] * extra >= 0) or abs(w[k] * extra) < 1e-9


@pytest.mark.parametrize(
    ("prior", "outcomes"),
    [
        ((0.0,) * 5, ("confirmed", "confirmed")),  # P(Yes) 0.6 alone passes 0.5 at both
        ((-1.5, 0.0, 0.0, 1.0, 0.0), ("confirmed", "refused")),  # seen 6 times: 0.70; seen once: 0.40
    ],
)
def test_the_detectors_evidence_weighs_the_yes(prior, outcomes):
    judge = ConfirmJudge(fixed=0.6)
    cfg = make_cfg("sim_goat", **{"vlm.confirm_prior": list(prior), "vlm.confirm_threshold": 0.5})
    agent = Agent(cfg, judge=judge)
    agent.start_goal(Goal("object", "chair"), 0.0)
    obs = Observation(np.zeros((4, 4), np.float32), Pose2D(0.0, 0.0, 0.0), 0.0)
    agent.state.sightings = [Sighting(1.0, 0.0, 0.8)] * 6 + [Sighting(3.0, 0.0, 0.8)]
    for (x, y), expected in zip([(1.0, 0.0), (3.0, 0.0)], outcomes, strict=True):
        trace = {}
        assert (agent.stopping.confirm(agent.state, obs, (x, y, 0.5), trace) == "yes") == (
            expected == "confirmed"
        )
        rec = trace["confirm"]
        n = 6 if x == 1.0 else 1
        assert rec["outcome"] == expected
        assert rec["evidence"] == pytest.approx([1.0, 0.0, 0.0, math.log1p(n), 0.8])
        if any(prior):
            z = math.log(0.6 / 0.4) - 1.5 + math.log1p(n)
            assert rec["posterior"] == pytest.approx(1 / (1 + math.exp(-z)))
        else:
            assert "posterior" not in rec


def test_sightings_are_this_goals_accepted_detections():
    judge = ConfirmJudge()
    agent, _ = _run(judge, steps=12)
    s = agent.state.sightings
    # The box world reports the chair and the look-alike as one detection of confidence 0.8 every
    # detector step; each accepted one is a sighting at its cells' mean, without a match (an object goal).
    assert s and all(x.confidence == 0.8 and x.match is None for x in s)
    assert all(min(box_distance(_chair(), x.x, x.y), box_distance(LOOKALIKE, x.x, x.y)) < 1.5 for x in s)
    agent.start_goal(Goal("object", "chair"), 0.0)
    assert agent.state.sightings == []  # a new goal starts with none
