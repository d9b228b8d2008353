"""No success through a wall: the line-of-sight half of the paper rule, by hand and in a scene."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from edge.decision.actions import Action
from edge.decision.agent import StepResult
from sim_harness import sight
from sim_harness.backend import BuiltinBackend
from sim_harness.perception_models import PRESETS
from sim_harness.runner import EpisodeSim, RunOptions
from sim_harness.scene import Prism, scene_from_dict
from tests.sim_helpers import box, episode, instance, room_scene, small_cfg, write_scene

UNIT = Prism(0.0, 0.0, 1.0, 0.5, 0.0, 0.0, 1.0, 5, (0, 0, 0))  # 2 x 1 m footprint, 1 m tall


def test_segment_blocked_by_hand():
    a = np.array([-3.0, 0.0, 0.5])
    assert sight.segment_blocked(a, np.array([3.0, 0.0, 0.5]), UNIT)  # straight through
    # over the top: z goes 0.5 -> 1.5 over x -3 -> 3, so at x = -1 (entry) z = 0.833 < 1: blocked
    assert sight.segment_blocked(a, np.array([3.0, 0.0, 1.5]), UNIT)
    # a segment from z 1.2 to 1.8 passes over it everywhere
    assert not sight.segment_blocked(np.array([-3.0, 0.0, 1.2]), np.array([3.0, 0.0, 1.8]), UNIT)
    assert not sight.segment_blocked(np.array([-3.0, 0.6, 0.5]), np.array([3.0, 0.6, 0.5]), UNIT)  # beside
    assert not sight.segment_blocked(a, np.array([-1.5, 0.0, 0.5]), UNIT)  # stops short of it
    rotated = Prism(0.0, 0.0, 1.0, 0.5, math.pi / 2, 0.0, 1.0, 5, (0, 0, 0))  # now 1 x 2 m
    assert sight.segment_blocked(np.array([-3.0, 0.9, 0.5]), np.array([3.0, 0.9, 0.5]), rotated)
    assert not sight.segment_blocked(np.array([-3.0, 0.9, 0.5]), np.array([3.0, 0.9, 0.5]), UNIT)


@settings(max_examples=200, deadline=None)
@given(
    st.floats(-4, 4), st.floats(-4, 4), st.floats(0, 2), st.floats(-4, 4), st.floats(-4, 4), st.floats(0, 2)
)
def test_segment_blocked_agrees_with_dense_sampling(x0, y0, z0, x1, y1, z1):
    a, b = np.array([x0, y0, z0]), np.array([x1, y1, z1])
    t = np.linspace(0.0, 1.0, 4001)[:, None]
    pts = a + t * (b - a)
    inside = (np.abs(pts[:, 0]) < 1.0 - 1e-3) & (np.abs(pts[:, 1]) < 0.5 - 1e-3)
    inside &= (pts[:, 2] > 1e-3) & (pts[:, 2] < 1.0 - 1e-3)
    if inside.any():  # a sample well inside: the exact test must agree
        assert sight.segment_blocked(a, b, UNIT)
    outside = (np.abs(pts[:, 0]) > 1.0 + 1e-3) | (np.abs(pts[:, 1]) > 0.5 + 1e-3)
    outside |= (pts[:, 2] < -1e-3) | (pts[:, 2] > 1.0 + 1e-3)
    if outside.all() and np.linalg.norm(b - a) > 0.01:
        assert not sight.segment_blocked(a, b, UNIT)


# Two rooms with a wall at x = 3 and a door at its top end (y in 1.2 .. 2); a bed against the wall's
# far side, 0.6 m from it.
TWO_ROOMS = room_scene(
    [("kitchen", (-1.0, -2.0, 3.0, 2.0)), ("bedroom", (3.0, -2.0, 7.0, 2.0))],
    [box(1, "bed", 4.0, -1.0, 0.8, 1.6, 0.55)],
    walls=[((3.0, -2.0), (3.0, 1.2))],
)


def test_visible_through_the_door_not_through_the_wall():
    scene = scene_from_dict(TWO_ROOMS)
    assert not sight.visible(scene, (2.5, -1.0, 0.8), 1)  # 0.9 m from the bed, the wall between
    assert sight.visible(scene, (3.5, -1.0, 0.8), 1)
    assert sight.visible(scene, (2.6, 1.8, 0.8), 1)  # through the door, at an angle


class _Blind:
    name = "blind"

    def begin_subtask(self, subtask, scene):
        pass

    def prepare_goal(self, goal):
        return goal

    def perceive(self, frame, goal, detect):
        from edge.perception.interface import PerceptionOutput

        return PerceptionOutput(None, (), None)


@pytest.mark.parametrize(
    "start,paper,kind", [((2.7, -1.0, 0.0), False, "through_wall"), ((3.4, -1.0, 0.0), True, "")]
)
def test_a_stop_by_the_goal_behind_a_wall_is_a_false_stop(tmp_path, start, paper, kind):
    cfg = small_cfg()
    ep = episode([("bed", "object", None, [instance(1, "bed", 4.0, -1.0)])], start=start)
    backend = BuiltinBackend(cfg, str(write_scene(tmp_path, TWO_ROOMS)))
    sim = EpisodeSim(ep, backend, cfg, RunOptions(perception=PRESETS["sam3_like"]), perception=_Blind())
    sim.begin(ep.subtasks[0])
    assert backend.distance_to_instance(start[0], start[1], ep.subtasks[0].instances[0]) <= 1.0
    assert sim.apply([StepResult(Action.STOP, "running", None)])
    o = sim.end()
    assert (o.success, o.success_paper, o.false_stop_kind) == (paper, paper, kind)
    assert o.success_goat_code is paper  # view points need a line of sight too


def test_the_simulated_judge_confirms_only_a_goal_in_sight(tmp_path):
    # The stop confirmation's truth: a candidate on the bed counts only when the bed is in plain
    # sight from the pose the prompt names, as it would be in a real VLM's image.
    from edge.geometry.transforms import Pose2D
    from sim_harness.decision_log import instance_in_sight

    backend = BuiltinBackend(small_cfg(), str(write_scene(tmp_path, TWO_ROOMS)))
    bed = instance(1, "bed", 4.0, -1.0)
    backend.load(episode([("bed", "object", None, [bed])]), 1)
    in_sight = instance_in_sight(backend, (bed,))
    assert not in_sight(Pose2D(2.7, -1.0, 0.0), 4.0, -1.0)  # 0.5 m away, the wall between
    assert in_sight(Pose2D(3.4, -1.0, math.pi), 4.0, -1.0)  # in the bed's room, facing away
    assert in_sight(Pose2D(3.4, -1.0, 0.0), 4.3, -0.6)  # a candidate on the footprint's edge
    assert not in_sight(Pose2D(3.4, -1.0, 0.0), 2.0, -1.0)  # nowhere near an instance
