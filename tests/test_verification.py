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
        "rivals": 0,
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
    assert s.refused == [] and s.places[0].refusals == []  # new evidence: it may be proposed again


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


# --- look-alikes: what the detector calls the place otherwise (verify.rival_ratio) --------------

RIVAL = dataclasses.replace(CFG, rival_ratio=1.0)


def _box(x0: float, y0: float, x1: float, y1: float) -> tuple[np.ndarray, np.ndarray]:
    """The lattice cells of a box, as a projection gives them."""
    r0, c0 = (int(v) for v in GRID.world_to_lattice(x0, y0))
    r1, c1 = (int(v) for v in GRID.world_to_lattice(x1, y1))
    rr, cc = np.meshgrid(np.arange(r0, r1), np.arange(c0, c1), indexing="ij")
    return rr.ravel(), cc.ravel()


def test_a_place_the_detector_mostly_calls_something_else_is_a_look_alike():
    """An armchair seen once as the goal's 'chair' and twice as 'armchair': refuted, and only
    when rivals outnumber hits by more than the ratio (1 of each is not enough)."""
    v, s = Verification(RIVAL, GRID), _state()
    seat = _box(2.0, 0.0, 2.4, 0.4)  # the seat's cells, in 0.10 m blocks
    pose = Pose2D(1.0, 0.0, 0.0)
    v.observe(s, pose, [(2.2, 0.2)], True, None, [seat], [])
    v.observe(s, pose, [], True, None, [], [seat])
    verdict = v.verdict(s, 2.2, 0.2)
    assert verdict.reason == "more_views" and verdict.place.rivals == 1  # 1 rival is not > 1.0 x 1 hit
    v.observe(s, pose, [], True, None, [], [seat])
    verdict = v.verdict(s, 2.2, 0.2)
    assert (verdict.ok, verdict.reason, verdict.record(RIVAL)["rivals"]) == (False, "look_alike", 2)
    assert s.refused[0].until_step == NEVER  # held off like any refuted place
    # with the ratio off, the same evidence is only short of a view (and no rivals are kept)
    v0, s0 = Verification(CFG, GRID), _state()
    v0.observe(s0, pose, [(2.2, 0.2)], True, None, [seat], [])
    for _ in range(2):
        v0.observe(s0, pose, [], True, None, [], [seat])
    assert v0.verdict(s0, 2.2, 0.2).reason == "more_views" and s0.rival_frames == []


def test_what_it_was_called_on_the_way_counts_and_only_the_last_frames_are_kept():
    """Seen twice as an armchair while approaching, then once as the chair: a look-alike at once.
    With room for one frame only, one rival is kept, and it is not one too many."""
    seat, pose = _box(2.0, 0.0, 2.4, 0.4), Pose2D(1.0, 0.0, 0.0)
    for frames, reason in ((400, "look_alike"), (1, "more_views")):
        v, s = Verification(dataclasses.replace(RIVAL, rival_frames=frames), GRID), _state()
        v.observe(s, pose, [], True, None, [], [seat])
        v.observe(s, pose, [], True, None, [], [seat])
        v.observe(s, pose, [(2.2, 0.2)], True, None, [seat], [])
        assert v.verdict(s, 2.2, 0.2).reason == reason and len(s.rival_frames) == min(2, frames)


def test_rivals_count_only_when_they_cover_the_place_like_a_goal_detection():
    v, s = Verification(RIVAL, GRID), _state()
    pose = Pose2D(1.0, 0.0, 0.0)
    v.observe(s, pose, [(2.2, 0.2)], True, None, [_box(2.0, 0.0, 2.4, 0.4)], [])  # 16 blocks
    v.observe(s, pose, [], True, None, [], [_box(2.0, 0.0, 2.1, 0.1)])  # a small thing on it: 1 block
    v.observe(s, pose, [], True, None, [], [_box(2.3, 0.0, 3.5, 0.4)])  # a large one touching it
    v.observe(s, pose, [], True, None, [], [_box(3.0, 0.0, 3.4, 0.4)])  # the table beside it
    assert v.verdict(s, 2.2, 0.2).place.rivals == 0
    # the same object under another label twice in one frame is one rival (one per frame)
    seat = _box(2.0, 0.1, 2.4, 0.4)  # 12 of its 16 blocks, all of them its own
    v.observe(s, pose, [], True, None, [], [seat, seat])
    assert v.verdict(s, 2.2, 0.2).place.rivals == 1


@settings(max_examples=60, deadline=None)
@given(st.lists(st.sampled_from(["hit", "rival", "nothing"]), min_size=1, max_size=12))
def test_a_look_alike_is_exactly_more_rivals_than_ratio_times_hits(events):
    """Whatever the order of evidence, the verdict is look_alike iff rivals > 1.0 x hits (and
    at least min_looks of them), and a place with the ratio off is never a look-alike."""
    seat, pose = _box(2.0, 0.0, 2.4, 0.4), Pose2D(1.0, 0.0, 0.0)
    for cfg in (RIVAL, CFG):
        v, s = Verification(dataclasses.replace(cfg, max_tries=100), GRID), _state()
        v.observe(s, pose, [(2.2, 0.2)], True, None, [seat], [])
        for e in events:
            hit = e == "hit"
            v.observe(
                s,
                pose,
                [(2.2, 0.2)] if hit else [],
                True,
                None,
                [seat] if hit else [],
                [seat] if e == "rival" else [],
            )
        p = s.places[0]
        rivals = events.count("rival") if cfg.rival_ratio > 0 else 0
        expect = cfg.rival_ratio > 0 and rivals > p.hits and p.hits + rivals >= cfg.min_looks
        assert (v.verdict(s, 2.2, 0.2).reason == "look_alike") == expect
        assert p.rivals == rivals and p.hits == 1 + events.count("hit")


def test_a_candidate_beyond_the_radius_is_its_place_when_that_place_covered_it():
    """A sofa 2 m long seen from one end: its sighting's mean is 1.5 m from its far cell. Without
    ``by_cells`` that cell has no place and a STOP there is unverified; with it, the place that
    covered it needs its second view like any other."""
    sofa = _box(2.0, 0.0, 4.0, 0.4)
    for by_cells, reason in ((False, "no_own_sighting"), (True, "more_views")):
        v, s = Verification(dataclasses.replace(CFG, by_cells=by_cells), GRID), _state()
        v.observe(s, Pose2D(1.0, 0.0, 0.0), [(2.4, 0.2)], True, None, [sofa], [])
        assert v.verdict(s, 3.9, 0.2).reason == reason
    # a cell beside none of its blocks is still no place's
    v, s = Verification(dataclasses.replace(CFG, by_cells=True), GRID), _state()
    v.observe(s, Pose2D(1.0, 0.0, 0.0), [(2.4, 0.2)], True, None, [sofa], [])
    assert v.verdict(s, 4.25, 0.2).reason == "no_own_sighting"  # 3 blocks past its last one
    assert v.verdict(s, 4.05, 0.2).reason == "more_views"  # the block beside its last one


def test_a_refuted_place_holds_off_the_far_cell_it_was_refuted_at():
    """Refuted at its far cell (1.5 m from its mean, beyond the 1.0 m the pursuit holds candidates
    off around a spot), the place holds that cell too; judged again there, nothing new is held;
    new detections lift both holds. Before, the far cell stayed a candidate: driven to and refuted
    again, step after step."""
    sofa, pose = _box(2.0, 0.0, 4.0, 0.4), Pose2D(1.0, 0.0, 0.0)
    v, s = Verification(dataclasses.replace(CFG, by_cells=True), GRID, hold_radius_m=1.0), _state()
    v.observe(s, pose, [(2.4, 0.2)], True, None, [sofa], [])
    view = _frame(0.0, -1.0, 4.5, 1.0)
    v.observe(s, pose, [], True, view)
    v.observe(s, pose, [], True, view)  # 1 hit, 2 misses: share 1/3 < 0.5
    verdict = v.verdict(s, 3.9, 0.2)
    assert (verdict.reason, verdict.new_hold, verdict.record(CFG)["new_hold"]) == ("refuted", True, True)
    assert [(r.x, r.y, r.until_step) for r in s.refused] == [(2.4, 0.2, NEVER), (3.9, 0.2, NEVER)]
    again = v.verdict(s, 3.8, 0.2)  # within 1.0 m of the far hold: nothing new
    assert (again.reason, again.new_hold, "new_hold" in again.record(CFG)) == ("refuted", False, False)
    assert len(s.refused) == 2
    v.observe(s, pose, [(2.4, 0.2)], True, None, [sofa], [])
    v.observe(s, Pose2D(1.5, 0.0, 0.0), [(2.4, 0.2)], True, None, [sofa], [])
    assert s.refused == [] and s.places[0].refusals == []  # new evidence lifts both
