"""The agent's questions to its judge (``edge/decision/questions.py``): one decision id counter
for every question, and what each question carries."""

from __future__ import annotations

import numpy as np
from helpers import make_cfg

from edge.decision.goals import Goal, GoalSession
from edge.decision.judge import NoJudge
from edge.decision.questions import Questions
from edge.decision.state import GoalState, Observation, bool_store
from edge.geometry.transforms import CameraMount, Pose2D
from edge.mapping.frame import MapGeometry, intrinsics_from_config


def test_every_question_goes_out_under_the_next_id_with_what_it_carries():
    cfg = make_cfg("go1")
    intr = intrinsics_from_config(cfg)

    class Judge:
        last_status, last_detail = "late", {"marked": [1]}

        def judge(self, request):
            return None

    q = Questions(Judge(), 3, intr, cfg.camera)
    assert not q.none and q.decisions == 0
    goal = Goal("object", "chair")
    st = GoalState(GoalSession(goal, 0.0, 300, None), seen=bool_store(MapGeometry.from_config(cfg.map)))
    st.session.steps, st.goal_index = 40, 2
    rgb = np.zeros((2, 2, 3), np.uint8)
    obs = Observation(np.zeros((2, 2), np.float32), Pose2D(1.0, 2.0, 0.5), 9.5, rgb=rgb)
    first = q.request(st, obs, (), [(1.0, 0.0)], purpose="confirm")
    second = q.request(st, obs, [], iter([(2.0, 3.0)]), detections=("sofa",))
    assert (first.decision_id, second.decision_id, q.decisions) == (1, 2, 2)
    assert first.purpose == "confirm" and second.purpose == "explore" and second.detections == ("sofa",)
    assert second.frontier_xy == ((2.0, 3.0),) and second.frontiers == ()
    assert second.agent == 3 and second.step == 40 and second.steps_left == 260 and second.goal_index == 2
    assert second.goal is goal and second.pose == obs.pose and second.rgb is rgb and second.stamp == 9.5
    assert second.camera == (intr, CameraMount.from_config(cfg.camera))
    assert q.ask(second) is None and q.status() == "late" and q.detail() == {"marked": [1]}


def test_no_judge():
    cfg = make_cfg("go1")
    q = Questions(NoJudge(), 0, intrinsics_from_config(cfg), cfg.camera)
    assert q.none and q.detail() is None
