"""GOAT-Bench metric definitions on hand-worked cases: SPL, SoftSPL (only at a STOP), the d = 0
branches, one denominator with unreachable and unmeasured subtasks, DTG at STOP vs at budget end,
and the team rules (the designated agent's numbers, a false stop while a peer is at the goal)."""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from types import SimpleNamespace

import numpy as np
import pytest

from edge.config.schema import EdgeConfig
from edge.decision.actions import Action
from edge.decision.agent import StepResult
from edge.geometry.transforms import Pose2D
from edge.perception.interface import PerceptionOutput
from sim_harness.backend import BuiltinBackend
from sim_harness.habitat_backend import semantic_footprints
from sim_harness.metrics import (
    CSV_FIELDS,
    SPL,
    SoftSPL,
    SubtaskOutcome,
    aggregate,
    outcome_from_row,
    outcome_kind,
    subtask_row,
)
from sim_harness.renderer import Frame
from sim_harness.runner import EpisodeSim, RunOptions
from tests.sim_helpers import box, episode, instance, room_scene, small_cfg, write_scene


def _o(success, stopped, d, p, dtg, **kw):
    base = dict(
        episode_id="0",
        scene_id="s",
        index=0,
        modality="object",
        category="bed",
        stopped=stopped,
        success=success,
        start_distance_m=d,
        path_length_m=p,
        end_distance_m=dtg,
        steps=10,
        agent=0,
    )
    return SubtaskOutcome(**{**base, **kw})


def test_spl_and_soft_spl_by_hand():
    ok = _o(True, True, 4.0, 5.0, 0.5)
    assert SPL.value(ok) == pytest.approx(4 / 5)
    assert SoftSPL.value(ok) == pytest.approx((1 - 0.5 / 4) * 4 / 5)  # 0.7: DTG is not 0 on a success
    false_stop = _o(False, True, 4.0, 2.0, 1.0)
    assert SPL.value(false_stop) == 0.0
    assert SoftSPL.value(false_stop) == pytest.approx(0.75)  # GOAT-Bench credits progress at a STOP
    exhausted = _o(False, False, 4.0, 2.0, 1.0)
    assert SoftSPL.value(exhausted) == 0.0  # no subtask_stop: GOAT-Bench adds nothing
    errored = _o(False, False, 4.0, 2.0, 1.0, error="RuntimeError: boom")
    assert SoftSPL.value(errored) == 0.0 and outcome_kind(errored) == "error"
    assert [outcome_kind(o) for o in (ok, false_stop, exhausted)] == [
        "success",
        "false_stop",
        "budget_exhausted",
    ]


def test_zero_start_distance_branches():
    # Started on a view point: d / max(d, p) is 0 / p once the agent drives, 0 / 0 read as 1.
    assert SPL.value(_o(True, True, 0.0, 0.0, 0.0)) == 1.0
    assert SoftSPL.value(_o(True, True, 0.0, 0.0, 0.0)) == 1.0
    assert SPL.value(_o(True, True, 0.0, 0.5, 0.0)) == 0.0
    assert SoftSPL.value(_o(True, True, 0.0, 0.5, 0.0)) == 0.0
    # A failed subtask scores 0 even when d <= 0 (it used to score SoftSPL 1).
    for dtg in (0.0, 2.0):
        assert SoftSPL.value(_o(False, True, 0.0, 0.0, dtg)) == 0.0
        assert SPL.value(_o(False, True, 0.0, 0.0, dtg)) == 0.0
    assert math.isnan(SPL.value(_o(True, True, math.inf, 1.0, 0.0)))


def test_aggregate_one_denominator_by_hand():
    outs = [
        _o(True, True, 4.0, 5.0, 0.5, episode_id="0"),
        _o(
            False,
            True,
            4.0,
            2.0,
            1.0,
            episode_id="0",
            index=1,
            modality="image",
            false_stop_kind="wrong_instance",
            peer_at_goal=True,
        ),
        _o(False, False, 3.0, 9.0, 2.0, episode_id="1", steps=500),
        _o(True, True, math.inf, 1.0, 0.3, episode_id="1", index=1),  # unreachable start
        _o(False, False, 2.0, 0.0, 2.0, episode_id="2", error="RuntimeError: boom"),
        _o(
            False,
            False,
            math.nan,
            0.0,
            math.nan,
            episode_id="2",
            index=1,
            modality="description",
            error="RuntimeError: boom",
        ),
    ]
    m = aggregate(outs)
    assert (m["n_subtasks"], m["n_measured"], m["n_unreachable"], m["n_unmeasured"]) == (6, 4, 1, 1)
    # every rate over all six: the unreachable success and both errors are failures, SPL 0
    assert m["subtask_sr"] == pytest.approx(1 / 6)
    assert m["spl"] == pytest.approx(0.8 / 6)
    assert m["soft_spl"] == pytest.approx((0.7 + 0.75) / 6)
    assert m["dtg"] == pytest.approx((0.5 + 1 + 2 + 0.3 + 2) / 5)  # the five finite distances
    assert m["dtg_at_stop"] == pytest.approx((0.5 + 1.0) / 2) and m["n_stopped"] == 2
    assert m["dtg_at_end"] == pytest.approx(2.0) and m["n_budget_exhausted"] == 1
    assert m["false_stop_share"] == m["budget_exhausted_share"] == pytest.approx(1 / 5)
    assert m["unreachable_share"] == pytest.approx(1 / 5)
    assert m["error_share"] == pytest.approx(2 / 5)
    assert [outcome_kind(o) for o in outs] == [
        "success",
        "false_stop",
        "budget_exhausted",
        "unreachable",
        "error",
        "error",
    ]
    assert m["false_stops"] == {
        "wrong_instance": 1,
        "through_wall": 0,
        "near_miss": 0,
        "other_object": 0,
        "no_object": 0,
        "with_peer_at_goal": 1,
    }
    assert m["per_modality"] == {"object": pytest.approx(1 / 4), "image": 0.0, "description": 0.0}
    assert (m["n_episodes"], m["n_errored_episodes"], m["episode_sr"]) == (3, 1, 0.0)
    assert m["steps"]["histogram_100"] == [5, 0, 0, 0, 0, 1]


def test_both_rules_are_reported_with_their_spl():
    outs = [
        _o(True, True, 4.0, 5.0, 0.1, success_paper=True, success_goat_code=True),
        _o(True, True, 2.0, 2.0, 0.6, success_paper=True, success_goat_code=False, index=1),
        # through a wall: on a view point by the code, out of sight by the paper rule
        _o(False, True, 3.0, 6.0, 0.2, success_paper=False, success_goat_code=True, index=2),
        _o(False, True, math.inf, 6.0, 0.2, success_paper=True, success_goat_code=True, index=3),
    ]
    m = aggregate(outs)
    assert m["subtask_sr_paper"] == pytest.approx(2 / 4) and m["subtask_sr_goat_code"] == pytest.approx(2 / 4)
    assert m["spl_paper"] == pytest.approx((0.8 + 1.0) / 4)
    assert m["spl_goat_code"] == pytest.approx((0.8 + 0.5) / 4)
    assert m["subtask_sr"] == pytest.approx(2 / 4)  # the run's own rule (here: what `success` says)


def test_csv_rows_read_back_exactly():
    outs = [
        _o(True, True, 4.123456789012345, 5.0, 0.1, team_path_m=9.5, agent=1),
        _o(False, True, math.inf, 2.0, math.nan, false_stop_kind="no_object", peer_at_goal=True),
        _o(False, False, 1.0, 0.0, 1.0, error="ValueError: bad, with a comma"),
    ]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS)
    w.writeheader()
    for o in outs:
        w.writerow(subtask_row(o))
    back = [outcome_from_row(r) for r in csv.DictReader(io.StringIO(buf.getvalue()))]
    for a, b in zip(outs, back, strict=True):
        assert repr(dataclasses.astuple(a)) == repr(dataclasses.astuple(b))


class LineWorld:
    """A world on the x axis: the goal's view point at x = 10, its footprint 0.5 m beyond it, and a
    look-alike of the same category at x = 0. FORWARD moves +1 m."""

    scene = None

    def __init__(self, starts):
        self.starts = starts

    def load(self, episode, n):
        self.poses = [Pose2D(x, 0.0, 0.0) for x in self.starts[:n]]
        return list(self.poses)

    def render(self, i):
        return Frame(np.zeros((4, 4, 3), np.uint8), np.ones((4, 4), np.float32), np.zeros((4, 4), np.int32))

    def act(self, i, action, forward_m=None, turn_rad=None):
        if action == Action.FORWARD:
            p = self.poses[i]
            self.poses[i] = Pose2D(p.x + 1.0, p.y, p.yaw)
        return self.poses[i]

    def pose(self, i):
        return self.poses[i]

    def distance_to_instance(self, x, y, inst):
        return abs(x - 10.5)

    def sees_instance(self, i, inst):
        return True  # an open line: nothing hides anything

    def view_point_field(self, instances):
        return "view points"

    def geodesic(self, field, x, y):
        return abs(x - 10.0)

    def objects_near(self, x, y, r):
        return [(2, "bed")] if abs(x) <= r else ([(1, "bed")] if abs(x - 10.5) <= r else [])


class Blind:
    name = "blind"

    def describe(self):
        return {"name": "blind", "short": "blind"}

    def prepare_goal(self, goal):
        return goal

    def perceive(self, frame, goal, detect):
        return PerceptionOutput(None)


def _sim(starts, rule="paper"):
    ep = episode([("bed", "object", None, [instance(1, "bed", 10.5, 0.0)])])
    opts = RunOptions(agents=len(starts), rule=rule)
    return EpisodeSim(ep, LineWorld(starts), EdgeConfig(), opts, perception=Blind())


def _step(*actions):
    return [StepResult(a, "running", None) for a in actions]


def test_team_reports_the_designated_agent_at_budget_end():
    sim = _sim([2.0, 8.0])
    sim.begin(sim.episode.subtasks[0])
    sim.apply(_step(Action.FORWARD, Action.FORWARD))  # agent 0 at 3, agent 1 at 9 (1 m from the goal)
    assert sim.apply(_step(None, None))
    o = sim.end()
    # Agent 0, not the closer agent 1: d 8, path 1, DTG 7; the team drove 2 m.
    assert (o.agent, o.start_distance_m, o.path_length_m, o.end_distance_m) == (0, 8.0, 1.0, 7.0)
    assert o.team_path_m == 2.0 and not o.stopped and outcome_kind(o) == "budget_exhausted"


def test_team_false_stop_while_a_peer_is_at_the_goal():
    sim = _sim([0.3, 10.0])
    sim.begin(sim.episode.subtasks[0])
    assert sim.apply(_step(Action.STOP, Action.FORWARD))
    o = sim.end()
    assert (o.agent, o.stopped, o.success) == (0, True, False)
    assert o.peer_at_goal and o.false_stop_kind == "wrong_instance"
    assert o.end_distance_m == pytest.approx(9.7) and o.start_distance_m == pytest.approx(9.7)


def test_goat_code_rule_needs_the_view_points():
    sim = _sim([9.0], rule="goat_code")
    sim.begin(sim.episode.subtasks[0])
    sim.apply(_step(Action.FORWARD))  # at 10: on the view point
    sim.apply(_step(Action.STOP))
    assert sim.end().success
    sim = _sim([9.5], rule="goat_code")
    sim.begin(sim.episode.subtasks[0])
    sim.apply(_step(Action.STOP))  # 0.5 m from the view point, 1.0 m from the footprint
    o = sim.end()
    assert not o.success and o.false_stop_kind == "near_miss"
    sim = _sim([5.0], rule="paper")
    sim.begin(sim.episode.subtasks[0])
    sim.apply(_step(Action.STOP))  # nothing within 1 m, the goal 5.5 m away
    assert sim.end().false_stop_kind == "no_object"
    sim = _sim([9.5], rule="paper")
    sim.begin(sim.episode.subtasks[0])
    sim.apply(_step(Action.STOP))
    assert sim.end().success  # within 1 m of the footprint: the paper rule


def test_habitat_footprints_from_semantic_boxes():
    obj = SimpleNamespace(id="12", aabb=SimpleNamespace(center=[1.0, 0.5, -2.0], sizes=[0.8, 1.0, 2.0]))
    stuff = SimpleNamespace(id="wall", aabb=SimpleNamespace(center=[0, 0, 0], sizes=[1, 1, 1]))
    boxes = semantic_footprints([obj, stuff])
    # Habitat (x, z) = (1, -2) is map (2, -1); the z extent lies along map x.
    assert boxes == {12: (2.0, -1.0, 1.0, 0.4, 0.0)}


def test_an_unreachable_goal_is_counted_not_dropped(tmp_path):
    """The goal sits in a room without a door: d_k is infinite; the subtask is a failure with
    outcome ``unreachable`` in every rate's denominator (as GOAT-Bench counts), and in n_unreachable."""
    doc = room_scene(
        [("kitchen", (-1.0, -2.0, 3.0, 2.0)), ("bedroom", (3.0, -2.0, 7.0, 2.0))],
        [box(1, "bed", 5.5, 0.0, 2.0, 1.6, 0.55)],
        walls=[((3.0, -2.0), (3.0, 2.0))],
    )
    cfg = small_cfg()
    ep = episode([("bed", "object", None, [instance(1, "bed", 5.5, 0.0)])])
    sim = EpisodeSim(
        ep, BuiltinBackend(cfg, str(write_scene(tmp_path, doc))), cfg, RunOptions(), perception=Blind()
    )
    sim.begin(ep.subtasks[0])
    sim.apply(_step(Action.TURN_LEFT))
    assert sim.apply(_step(None))
    o = sim.end()
    assert math.isinf(o.start_distance_m) and math.isinf(o.end_distance_m) and not o.measured
    ok = _o(True, True, 2.0, 2.0, 0.1, episode_id="1")
    m = aggregate([o, ok])
    assert (m["n_subtasks"], m["n_measured"], m["n_unreachable"]) == (2, 1, 1)
    assert outcome_kind(o) == "unreachable" and m["unreachable_share"] == 1.0
    assert m["subtask_sr"] == 0.5 and m["spl"] == pytest.approx(0.5) and m["dtg"] == pytest.approx(0.1)
