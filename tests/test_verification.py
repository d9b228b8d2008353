"""Multi-view stop verification: distinct views by hand, misses only where the place is in view,
the verdict's states, and a refuted place that comes back only on new evidence."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from edge.config.schema import VerifyConfig
from edge.decision.goals import Goal, GoalSession
from edge.decision.places import distinct_views
from edge.decision.state import GoalState
from edge.decision.verification import NEVER, Verification
from edge.geometry.grid import GridSpec
from edge.geometry.transforms import Pose2D

GRID = GridSpec.lattice(0.05)
CFG = VerifyConfig(enabled=True, min_hit_share=0.5)
PEER = dataclasses.replace(CFG, peer_views=True)


def _state() -> GoalState:
    return GoalState(GoalSession(Goal("object", "sofa"), 0.0, 500, None), seen=None)


def _frame(x0: float, y0: float, x1: float, y1: float, visible: bool = True):
    """A frame whose visibility window covers the box (x0, y0)-(x1, y1), all in view (or none)."""
    r0, c0 = (int(v) for v in GRID.world_to_lattice(x0, y0))
    r1, c1 = (int(v) + 1 for v in GRID.world_to_lattice(x1, y1))
    return SimpleNamespace(window=(r0, r1, c0, c1), visible=np.full((r1 - r0, c1 - c0), visible))


def test_distinct_views_by_hand():
    assert distinct_views([], 0.25, 25.0) == 0
    same = [(0.0, 0.0, 0.0), (0.1, 0.0, 0.1), (0.0, 0.2, -0.2)]  # within 0.25 m and 25 degrees of the first
    assert distinct_views(same, 0.25, 25.0) == 1
    assert distinct_views([(0.0, 0.0, 0.0), (0.3, 0.0, 0.0)], 0.25, 25.0) == 2  # moved one step
    assert distinct_views([(0.0, 0.0, 0.0), (0.0, 0.0, math.radians(30))], 0.25, 25.0) == 2  # turned
    # headings wrap: 350 and 10 degrees are 20 apart
    assert distinct_views([(0.0, 0.0, math.radians(350)), (0.0, 0.0, math.radians(10))], 0.25, 25.0) == 1
    # a third pose close to the second (not the first) is still the second's view
    assert distinct_views([(0.0, 0.0, 0.0), (0.3, 0.0, 0.0), (0.35, 0.05, 0.0)], 0.25, 25.0) == 2


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-4, 4)), max_size=12))
def test_distinct_views_is_between_one_and_all(views):
    n = distinct_views(views, 0.25, 25.0)
    assert (n == 0) == (not views) and n <= len(views)
    assert distinct_views(views, 0.0, 0.0) == len(views)  # nothing is the same view at zero tolerance


def test_hits_file_under_places_and_misses_count_only_in_view_and_in_range():
    v, s = Verification(CFG, GRID), _state()
    v.observe(s, Pose2D(0.0, 0.0, 0.0), [(2.0, 0.0), (2.3, 0.1)], True, None)  # one place (0.6 m radius)
    v.observe(s, Pose2D(0.0, 0.0, 0.0), [(5.0, 0.0)], True, None)  # a second place, 5 m away
    assert [p.hits for p in s.places] == [2, 1]
    assert s.places[0].x == pytest.approx(2.15) and s.places[0].y == pytest.approx(0.05)
    view = _frame(0.0, -1.0, 6.0, 1.0)
    v.observe(s, Pose2D(0.0, 0.0, 0.0), [], True, view)  # in view, not detected: a miss, within range only
    assert [p.misses for p in s.places] == [1, 0]  # the 5 m place is beyond verify.range_m (3 m)
    v.observe(s, Pose2D(0.0, 0.0, 0.0), [], False, view)  # the detector did not run: no evidence
    v.observe(s, Pose2D(0.0, 0.0, 0.0), [], True, _frame(0.0, -1.0, 6.0, 1.0, visible=False))
    v.observe(s, Pose2D(0.0, 0.0, 0.0), [], True, _frame(3.0, -1.0, 6.0, 1.0))  # window elsewhere
    v.observe(s, Pose2D(0.0, 0.0, 0.0), [(2.1, 0.0)], True, view)  # detected this frame: a hit
    assert [(p.hits, p.misses) for p in s.places] == [(3, 1), (1, 0)]


def test_verdict_wants_a_second_view_then_verifies():
    v, s = Verification(CFG, GRID), _state()
    v.observe(s, Pose2D(1.0, 0.0, 0.0), [(2.0, 0.0)], True, None)
    verdict = v.verdict(s, 2.0, 0.0)
    assert (verdict.ok, verdict.reason, verdict.place.tries) == (False, "more_views", 1)
    v.observe(s, Pose2D(1.3, 0.0, 0.0), [(2.05, 0.0)], True, None)  # one step closer: a second view
    verdict = v.verdict(s, 2.0, 0.0)
    assert (verdict.ok, verdict.reason) == (True, "verified")
    assert verdict.record(CFG) == {
        "ok": True,
        "reason": "verified",
        "xy": [2.025, 0.0],
        "hits": 2,
        "misses": 0,
        "views": 2,
        "tries": 1,
    }


def test_a_peers_candidate_needs_own_views_and_is_refuted_when_seen_without_a_detection():
    """A candidate only a peer's evidence backs: no own place yet. It is neither stopped at on the
    peer's word (the team's second robot used to) nor held up for good."""
    # the default: peer_views off
    assert Verification(CFG, GRID).verdict(_state(), 9.0, 9.0, own=False).reason == "no_own_sighting"
    # on the agent's own evidence, with no place near (a large object's far cell): not held up either
    assert Verification(PEER, GRID).verdict(_state(), 9.0, 9.0, own=True).reason == "no_own_sighting"
    v, s = Verification(PEER, GRID), _state()
    verdict = v.verdict(s, 9.0, 9.0, own=False)
    got = (verdict.ok, verdict.reason, verdict.place.hits, verdict.place.tries)
    assert got == (False, "more_views", 0, 1)
    assert len(s.places) == 1 and (s.places[0].x, s.places[0].y) == (9.0, 9.0)
    assert v.verdict(s, 9.1, 9.0, own=False).place is s.places[0]  # the same place, not a second one
    # closing in, in view twice and not detected: share 0 of 2, refuted and held off
    pose, view = Pose2D(8.0, 9.0, 0.0), _frame(7.0, 8.0, 10.0, 10.0)
    v.observe(s, pose, [], True, view)
    v.observe(s, pose, [], True, view)
    verdict = v.verdict(s, 9.0, 9.0, own=False)
    assert (verdict.ok, verdict.reason, verdict.place.misses) == (False, "refuted", 2)
    assert (s.refused[0].x, s.refused[0].y, s.refused[0].until_step) == (9.0, 9.0, NEVER)


def test_a_peers_candidate_that_the_robot_detects_itself_is_verified():
    v, s = Verification(PEER, GRID), _state()
    assert v.verdict(s, 2.0, 0.0, own=False).reason == "more_views"
    v.observe(s, Pose2D(1.0, 0.0, 0.0), [(2.0, 0.0)], True, None)
    assert v.verdict(s, 2.0, 0.0).reason == "more_views"  # one own view of the two
    v.observe(s, Pose2D(1.3, 0.0, 0.0), [(2.0, 0.0)], True, None)
    verdict = v.verdict(s, 2.0, 0.0)
    assert (verdict.ok, verdict.reason, verdict.place.hits) == (True, "verified", 2)


def test_a_peers_candidate_never_in_view_is_stopped_at_once_the_tries_are_spent():
    cfg = VerifyConfig(enabled=True, max_tries=2, peer_views=True)
    v, s = Verification(cfg, GRID), _state()
    reasons = [v.verdict(s, 2.0, 0.0, own=False).reason for _ in range(3)]
    assert reasons == ["more_views", "more_views", "tries_spent"]


def test_tries_run_out_and_the_share_decides():
    cfg = VerifyConfig(enabled=True, max_tries=2)
    v, s = Verification(cfg, GRID), _state()
    v.observe(s, Pose2D(1.0, 0.0, 0.0), [(2.0, 0.0)], True, None)
    assert [v.verdict(s, 2.0, 0.0).reason for _ in range(3)] == ["more_views", "more_views", "tries_spent"]


def test_a_refuted_place_is_held_off_until_new_evidence():
    v, s = Verification(CFG, GRID), _state()
    pose, view = Pose2D(1.0, 0.0, 0.0), _frame(0.0, -1.0, 4.0, 1.0)
    v.observe(s, pose, [(2.0, 0.0)], True, None)
    v.observe(s, pose, [], True, view)
    v.observe(s, pose, [], True, view)  # 1 hit, 2 misses: share 1/3 < 0.5
    verdict = v.verdict(s, 2.0, 0.0)
    assert (verdict.ok, verdict.reason) == (False, "refuted")
    assert (
        len(s.refused) == 1
        and s.refused[0].until_step == NEVER
        and (s.refused[0].x, s.refused[0].y) == (2.0, 0.0)
    )
    v.verdict(s, 2.0, 0.0)
    assert len(s.refused) == 1  # refuted once, held once
    v.observe(s, pose, [(2.0, 0.1)], True, view)
    assert len(s.refused) == 1  # one new detection is not enough (verify.new_hits = 2)
    v.observe(s, Pose2D(1.5, 0.0, 0.0), [(2.0, 0.0)], True, view)
    assert s.refused == [] and s.places[0].refusal is None  # new evidence: it may be proposed again


def test_a_share_refutes_only_after_min_looks():
    """One hit and two misses (share 1/3 < 0.5) refutes at the default two looks; with
    ``min_looks`` 4 the place is still approached for views, and a third miss refutes it."""
    pose, view = Pose2D(1.0, 0.0, 0.0), _frame(0.0, -1.0, 4.0, 1.0)
    for looks, reasons in ((2, ["refuted"]), (4, ["more_views", "refuted"])):
        v, s = Verification(dataclasses.replace(CFG, min_looks=looks), GRID), _state()
        v.observe(s, pose, [(2.0, 0.0)], True, None)
        v.observe(s, pose, [], True, view)
        v.observe(s, pose, [], True, view)
        got = [v.verdict(s, 2.0, 0.0).reason]
        if looks == 4:
            v.observe(s, pose, [], True, view)
            got.append(v.verdict(s, 2.0, 0.0).reason)
        assert got == reasons
