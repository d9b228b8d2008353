"""The interface between the decision layer and a frontier judge (the remote VLM, later).

A judge may answer a decision with per-frontier probabilities and an is-worth gate score, or
not at all. It must return at once (the control loop never waits); an answer that belongs to an
earlier decision must not be returned for a later one. A judge may also offer
``late_answer(now)``: an answer that missed its decision's budget, delivered (once) at the first
step after it arrived, for the agent to apply if the frontiers it judged still exist
(``vlm.late_answers: apply``). A request with ``purpose`` "confirm" asks instead whether the goal
candidate about to be stopped at is the goal (the answer's ``gate``; never answered late).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from edge.decision.frontiers import Frontier
from edge.decision.goals import Goal
from edge.geometry.grid import GridSpec
from edge.geometry.intrinsics import Intrinsics
from edge.geometry.transforms import CameraMount, Pose2D


@dataclass(frozen=True)
class JudgeRequest:
    decision_id: int
    agent: int
    step: int
    goal: Goal
    pose: Pose2D
    frontiers: tuple[Frontier, ...]
    frontier_xy: tuple[tuple[float, float], ...]
    rgb: np.ndarray | None
    goal_index: int = 0  # subtask index within the mission (the paper's GOAT header)
    steps_left: int = 0
    occupancy: np.ndarray | None = None  # int8 trinary map (-1 unknown, 0 free, 1 obstacle)
    grid: GridSpec | None = None
    camera: tuple[Intrinsics, CameraMount] | None = None
    detections: tuple[str, ...] = ()  # labels the detector reported in this view
    stamp: float = 0.0  # the observation's stamp (the simulated clock of a lockstep run)
    # "explore": judge the frontiers. "confirm": is the goal candidate at frontier_xy[0] (no
    # frontiers) the goal? The answer's gate is P(Yes), its p_vlm empty (``vlm.confirm_stops``).
    purpose: str = "explore"


@dataclass(frozen=True)
class JudgeAnswer:
    decision_id: int
    p_vlm: tuple[float, ...]  # aligned with the request's frontiers; unmarked frontiers get 0
    gate: float | None  # Perception_PR in [0, 1]; None: the judge did not run the gate
    source: str = "vlm"
    # The frontier (index into the request's) whose direction the gate judged: the marked one
    # nearest the heading. None: no gate, or a judge that does not say (then a closed gate vetoes
    # the whole answer, the paper's rule).
    judged: int | None = None

    def __post_init__(self) -> None:
        for p in self.p_vlm:
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"JudgeAnswer.p_vlm values must be in [0, 1], got {p!r}")
        if self.gate is not None and not 0.0 <= self.gate <= 1.0:
            raise ValueError(f"JudgeAnswer.gate must be in [0, 1] or None, got {self.gate!r}")
        if self.judged is not None and not 0 <= self.judged < len(self.p_vlm):
            raise ValueError(
                f"JudgeAnswer.judged must index one of its {len(self.p_vlm)} frontiers or be None,"
                f" got {self.judged!r}"
            )


def answer_to_json(answer: JudgeAnswer) -> dict:
    """The answer's fields as JSON (without its decision id, which each record keeps its own way):
    the one encoding both recorders (the harness's JSONL and the runtime's MCAP) write."""
    return {
        "p_vlm": list(answer.p_vlm),
        "gate": answer.gate,
        "source": answer.source,
        "judged": answer.judged,
    }


def answer_from_json(decision_id: int, a: dict) -> JudgeAnswer:
    """The inverse of ``answer_to_json``; recordings made before ``judged`` existed read as None."""
    return JudgeAnswer(decision_id, tuple(a["p_vlm"]), a["gate"], a["source"], a.get("judged"))


@dataclass(frozen=True)
class LateAnswer:
    """The outcome of a decision that went unanswered within its budget: the answer when it arrived
    (``status`` "arrived"), or None and why it never will ("expired", "failed:<kind>")."""

    decision_id: int
    answer: JudgeAnswer | None
    status: str
    detail: dict | None = None


class FrontierJudge(Protocol):
    """``last_status`` says why the last decision got no answer ("late", "breaker_open", ...)."""

    last_status: str

    def judge(self, request: JudgeRequest) -> JudgeAnswer | None: ...


class NoJudge:
    """No VLM: every decision is scored on the normalised UCB alone."""

    name = "none"
    last_status = "no_judge"

    def judge(self, request: JudgeRequest) -> JudgeAnswer | None:
        return None
