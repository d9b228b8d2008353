"""The agent's questions to its judge: every question (a frontier decision or a stop confirmation)
goes out under the next decision id, with what every question carries (the goal, the pose, the
image, the budget left, the camera). The one counter is shared by exploration and stopping, so ids
stay unique and in order across both."""

from __future__ import annotations

from edge.decision.judge import FrontierJudge, JudgeAnswer, JudgeRequest, NoJudge
from edge.decision.state import GoalState, Observation
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import CameraMount


class Questions:
    def __init__(self, judge: FrontierJudge, agent_id: int, intrinsics: Intrinsics, camera_cfg):
        self.judge = judge
        self.agent = agent_id
        self._intrinsics = intrinsics
        self._camera_cfg = camera_cfg
        self.decisions = 0  # the last decision id given out

    @property
    def none(self) -> bool:
        """No judge at all: nothing is ever asked."""
        return isinstance(self.judge, NoJudge)

    def request(self, st: GoalState, obs: Observation, frontiers, frontier_xy, **extra) -> JudgeRequest:
        """A question under the next decision id, with what every question carries."""
        self.decisions += 1
        return JudgeRequest(
            decision_id=self.decisions,
            agent=self.agent,
            step=st.session.steps,
            goal=st.session.goal,
            pose=obs.pose,
            frontiers=tuple(frontiers),
            frontier_xy=tuple(frontier_xy),
            rgb=obs.rgb,
            goal_index=st.goal_index,
            steps_left=st.session.max_steps - st.session.steps,
            camera=(self._intrinsics, CameraMount.from_config(self._camera_cfg)),
            stamp=obs.stamp,
            **extra,
        )

    def ask(self, request: JudgeRequest) -> JudgeAnswer | None:
        """The judge's answer (it returns within its own budget), or None."""
        return self.judge.judge(request)

    def status(self) -> str:
        """Why the last question got no answer, as the judge says."""
        return getattr(self.judge, "last_status", "no_answer")

    def detail(self):
        """What the judge reported about its last answer (logged with the decision), or None."""
        return getattr(self.judge, "last_detail", None)
